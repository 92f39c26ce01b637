"""segmentation_node: the target's mask from the ambient image and the operator's polygon.

Subscribes ``capture/ambient`` (sensor_msgs/Image, rgb8, bgr8 or mono8) and ``workpiece/roi``
(geometry_msgs/PolygonStamped, pixels, x right, y down). Publishes ``segmentation/mask``
(mono8, 255 target, 0 elsewhere, the image's header) and ``segmentation/overlay`` (rgb8: the
image with the polygon in yellow and the mask's boundary in red, as the paper's Fig. 3 (d)).

Pairing rule: an image is segmented with the latest polygon that arrived before it; a
polygon that arrives after an image is used for that image only when both carry the same
stamp. Until a usable polygon has arrived, the latest image waits (a throttled warning).
Bad input (encoding, sizes, image too large, a polygon with fewer than 3 points, zero area,
or outside the image) is logged and nothing is published; a rejected polygon is dropped, so
the following images wait for the next one.
"""
import time

import cv2
import numpy as np
from geometry_msgs.msg import PolygonStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import Image

from workpiece_grasp.conversions import ConversionError, image_to_numpy, numpy_to_image
from workpiece_grasp.core.segmentation import (FEATURES, METHODS, SegmentationParams,
                                               check_polygon, load_kernels, mask_boundary,
                                               segment)
from workpiece_grasp.nodes.common import (RELIABLE_QOS, ThrottledLog, declare, run_node,
                                          since_stamp_ms, warm_up)

# name: (description with units, low, high); the defaults are SegmentationParams'.
PARAMETERS = {
    'method': (f'segmentation method: one of {", ".join(METHODS)}', None, None),
    'feature': (f'pixel feature: one of {", ".join(FEATURES)} (CIELAB distances)', None, None),
    'lightness_weight': ('CIELAB only: weight of L* against a*, b* (1)', 0.05, 4.0),
    'connectivity': ('pixel neighbourhood: 4 or 8', 4, 8),
    'sigma_psi': ('affinity width (eq. 5), in noise units (median neighbour difference)', 0.05,
                  20.0),
    'affinity_threshold': ('affinities below this (0 to 1) are set to 0', 0.0, 0.99),
    'data_weight': ('lambda of the data term (eq. 2)', 0.001, 1000.0),
    'k': ('Potts parameter K of the first cut (eq. 6)', 0.001, 1000.0),
    'k_ratio': ('factor between successive K of the stopping rule', 0.05, 0.95),
    'k_steps': ('most cuts per image (1: K fixed)', 1, 20),
    'k_tolerance': ('stop when the mask changes by at most this fraction of its area', 0.0,
                    0.5),
    'seed_core': ('object seeds: inner fraction of the polygon (distance to its edge)', 0.05,
                  0.95),
    'seed_spread': ('object seeds: within this many robust deviations of the median', 0.5,
                    20.0),
    'seed_rim_depth': ('rfc: no object seeds inside the convex hull of a rim piece that turns '
                       'through 180 deg with its median this deep inside the polygon (fraction '
                       'of its inner radius; a hole\'s or a bay\'s rim; 0: off)', 0.0, 0.95),
    'hole_level': ('rfc: inside pixels whose object connectedness is at most this (0 to 1) '
                   'become background seeds (holes), if in a small region or near the '
                   'polygon\'s edge', 0.0, 0.99),
    'hole_share': ('rfc: weakly connected regions smaller than this fraction of the polygon '
                   'are holes (larger: a face cut off by a bend or a shadow)', 0.001, 1.0),
    'hole_margin': ('rfc: weakly connected pixels within this many pixels of the polygon\'s '
                    'edge are table (background seeds)', 0.0, 500.0),
    'seed_share': ('object seeds: keep edge-free core regions of at least this fraction of the '
                   'largest one\'s area', 0.001, 1.0),
    'shading_scale': ('rfc: lightness less its Gaussian local mean of this width (pixels); 0 '
                      'turns it off', 0.0, 200.0),
    'enclosed_weight': ('rfc: labelling background costs at least this times 1 - the '
                        'background connectedness (0: plain relative FC)', 0.0, 1.0),
    'smoothing': ('rfc: bilateral range width in noise units (median neighbour difference); '
                  '0 turns it off', 0.0, 50.0),
    'scale': ('rfc: the first cut runs at 1 / scale resolution (1: full resolution only)', 1,
              8),
    'band_radius': ('rfc: full-resolution cut within this many pixels of the first cut\'s '
                    'boundary (0: none)', 0, 50),
    'rim_level': ('rfc: rim check, thin dark lines stronger than this many noise units cut '
                  'the mask into regions (0: no rim check)', 0.0, 100.0),
    'rim_width': ('rfc: rim check, widest dark line in pixels (odd)', 3, 31),
    'rim_share': ('rfc: rim check, keep regions of at least this fraction of the largest',
                  0.001, 1.0),
    'rim_gap': ('rfc: rim check, a straight rim piece carried on to another at most this many '
                'pixels on closes that gap before the lines part the mask (0: off)', 0.0,
                500.0),
    'hole_arc': ('rfc: rim check, a rim piece on a circle around at least this many degrees is '
                 "a round hole's rim and its disc is dropped (0: off)", 0.0, 360.0),
    'hole_cover': ('rfc: rim check, a rim piece along at least this share of its convex '
                   "hull's outline, with the mask all round, is a slot's rim and its hull is "
                   'dropped (0: off)', 0.0, 1.0),
    'hole_step': ('rfc: rim check, a region of the mask that lightness steps stronger than this '
                  'many noise units ring all round is a hole (0: off)', 0.0, 100.0),
    'hole_step_share': ('rfc: rim check, such a region is a hole if smaller than this share of '
                        'the mask', 0.001, 1.0),
    'hole_soft': ('rfc: rim check, a thick, convex region of the mask that soft edges (Canny '
                  'of L* at 2 px, thresholds this many median gradients) ring all round is a '
                  'hole (0: off)', 0.0, 100.0),
    'hole_soft_arc': ('rfc: rim check, a piece of those soft edges on a circle around at least '
                      "this many degrees is a round hole's edge, its disc dropped (0: off)",
                      0.0, 360.0),
    'face_level': ('rfc: a region off the mask that the outline (its straight lines carried '
                   'on over gaps) encloses is a face lost in shadow if no rim line stronger '
                   'than this many noise units parts it from the mask (0: off)', 0.0, 100.0),
    'face_hull': ("rfc: and if at most this share of it lies in the mask's convex hull (a bay "
                  'lies in it)', 0.0, 1.0),
    'face_contrast': ('rfc: or if its lightness differs by at least this many noise units '
                      'from what lies across its carried-on outline (a bay: the table either '
                      'side)', 0.0, 100.0),
    'bay_share': ('rfc: a rim line or soft edge curving through 150 deg with the part on its '
                  'convex side and its mouth no line: the mask from it to the mouth is a bay, '
                  'dropped if at most this share of the mask (0: off)', 0.0, 1.0),
    'patch_straight': ('rfc: a hole of the mask that no rim line borders, with at least this '
                       'share of its outline on straight pieces, is a patch of light or shadow '
                       'cast by straight edges and is added (0: off)', 0.0, 1.0),
    'patch_thin': ('rfc: and so is one at most this many pixels from its outline everywhere '
                   "and under 0.75 of its convex hull, a sliver along a shadow's edge (0: off)",
                   0.0, 100.0),
    'hole_tint': ('rfc: a convex region of the mask whose tint (a*, b*, half size, 1.5 px '
                  "blur) lies nearer the surroundings' than the mask's, by at least this many "
                  "of the mask's spreads more than the mask round it, is a hole and is dropped "
                  '(0: off)', 0.0, 100.0),
    'face_tint': ('rfc: a region off the mask that meets it, inside the polygon all round, '
                  "whose tint's position between the mask's (0) and the surroundings' (1) is "
                  'below this, is a face lost in shadow and is added (0: off)', 0.0, 0.99),
    'bend_width': ('rfc: a straight channel off the mask at most this many pixels wide that '
                   "crosses it from side to side is a bend's glare strip and is added (0: off)",
                   0, 200),
    'fallback_fill': ('rfc: a multi-scale mask that fills at least this share of the polygon '
                      'found no boundary: cut once more at full resolution (1: never)',
                      0.01, 1.0),
    'surround_overlap': ('rfc: when the colours of the object (seeds, pixels firmly connected '
                         'to them) and of the band round the polygon overlap less than this '
                         "(Bhattacharyya coefficient), inside pixels far likelier the band's "
                         'colours are background seeds, and faces of its hue along lines are '
                         'not taken back (0: off)', 0.0, 1.0),
    'histogram_bins': ('basic graph cut: histogram bins per feature channel', 2, 64),
    'grabcut_iterations': ('GrabCut iterations', 1, 50),
}
ENCODINGS = ('rgb8', 'bgr8', 'mono8')


class SegmentationNode(Node):
    """Pairs images with polygons, runs ``core.segmentation.segment``, publishes the mask."""

    def __init__(self):
        super().__init__('segmentation_node')
        defaults = SegmentationParams()
        values = {name: declare(self, name, getattr(defaults, name), text, low, high)
                  for name, (text, low, high) in PARAMETERS.items()}
        self.params = SegmentationParams.from_dict(values)
        self.max_pixels = declare(self, 'max_image_pixels', 16_000_000,
                                  'images with more pixels are refused', 1, 64_000_000,
                                  read_only=True)
        self.add_on_set_parameters_callback(self._on_parameters)
        self.warn = ThrottledLog(self.get_logger())
        warm_up(self, 'segmentation', self._warm_up)
        self.polygon = None          # (stamp, N x 2 float array)
        self.pending = None          # the latest image not yet segmented: (msg, rgb array)
        self.mask_pub = self.create_publisher(Image, 'segmentation/mask', RELIABLE_QOS)
        self.overlay_pub = self.create_publisher(Image, 'segmentation/overlay', RELIABLE_QOS)
        self.create_subscription(Image, 'capture/ambient', self._on_image, RELIABLE_QOS)
        self.create_subscription(PolygonStamped, 'workpiece/roi', self._on_polygon,
                                 RELIABLE_QOS)

    def _warm_up(self):
        load_kernels(self.params)

    def _on_parameters(self, params):
        changes = {p.name: p.value for p in params if p.name in PARAMETERS}
        try:
            new = self.params.with_(**changes)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        return SetParametersResult(successful=True)

    def _on_polygon(self, msg: PolygonStamped):
        points = np.array([[p.x, p.y] for p in msg.polygon.points], dtype=float).reshape(-1, 2)
        try:
            self.polygon = (_stamp(msg.header), check_polygon(points))
        except ValueError as exc:
            self.polygon = None  # images wait for a usable polygon
            self.warn.warn(str(exc)[:24], f'bad polygon on workpiece/roi: {exc}')
            return
        if self.pending is not None and _stamp(self.pending[0].header) == self.polygon[0]:
            self._process(*self.pending)

    def _on_image(self, msg: Image):
        if int(msg.width) * int(msg.height) > self.max_pixels:
            self.warn.warn('size', f'image of {msg.width} x {msg.height} is larger than '
                                   f'max_image_pixels = {self.max_pixels}: dropped')
            return
        try:
            image = image_to_numpy(msg, encodings=ENCODINGS)
        except ConversionError as exc:
            self.warn.warn(str(exc)[:24], f'bad image: {exc}')
            return
        if msg.encoding == 'bgr8':
            image = np.ascontiguousarray(image[:, :, ::-1])
        if self.polygon is None:
            self.pending = (msg, image)
            self.warn.warn('polygon', 'no polygon on workpiece/roi yet: image waits')
            return
        self._process(msg, image)

    def _process(self, msg, image):
        self.pending = None
        start = time.perf_counter()
        begun = since_stamp_ms(self, msg.header.stamp)
        try:
            result = segment(image, self.polygon[1], self.params)
        except ValueError as exc:
            # The polygon does not fit this image (outside it, or all of it): later images
            # wait for a new polygon rather than fail the same way.
            self.polygon = None
            self.warn.warn(str(exc)[:24], f'cannot segment: {exc}')
            return
        mask = result.mask.astype(np.uint8) * 255
        self.mask_pub.publish(numpy_to_image(mask, 'mono8', msg.header))
        out = since_stamp_ms(self, msg.header.stamp)
        self.overlay_pub.publish(numpy_to_image(overlay(image, self.polygon[1], result.mask),
                                                'rgb8', msg.header))
        k = 'K -' if result.k is None else f'K={result.k:g} ({len(result.ks)} cuts)'
        self.get_logger().info(
            f'segmentation: {msg.width} x {msg.height} {result.method}, '
            f'{int(result.mask.sum())} px, {k}, '
            f'{1e3 * result.timings["total"]:.0f} ms '
            f'({1e3 * (time.perf_counter() - start):.0f} ms with overlay); begun {begun:.0f} ms, '
            f'mask out {out:.0f} ms after the stamp')


def _stamp(header):
    return (int(header.stamp.sec), int(header.stamp.nanosec))


def overlay(image, polygon, mask) -> np.ndarray:
    """The image (H x W x 3 RGB or H x W grey uint8) with the polygon (yellow) and the mask's
    boundary (red, thickened to 3 pixels) drawn: H x W x 3 uint8 RGB."""
    out = np.repeat(image[:, :, None], 3, axis=2) if image.ndim == 2 else image.copy()
    pts = np.rint(np.asarray(polygon) * 16.0).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(out, [pts], True, (255, 220, 0), 2, cv2.LINE_AA, shift=4)
    edge = cv2.dilate(mask_boundary(mask).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    out[edge] = (255, 0, 0)
    return out


def main(args=None):
    """Console script ``segmentation_node``."""
    return run_node(SegmentationNode, args)


if __name__ == '__main__':
    main()
