"""`cloud_node`: the target's point cloud in `world` from one capture (METHOD.md section 2).

Subscribes ``capture/stripes`` and ``capture/ambient`` (rgb8 or bgr8: the colour feature is the
stripe image against the ambient one), ``segmentation/mask`` (mono8), ``capture/camera_info``
and ``capture/camera_pose`` (PoseStamped, `world` <- camera optical frame). Inputs are matched
by stamp in a small stamp-keyed cache (no message_filters on PyPI); once all five of a stamp
are in, the stripes are extracted, identified and triangulated and ``workpiece/points``
(PointCloud2: float32 x, y, z, int32 stripe; frame `world`, the capture's stamp) is published.

An exposure bracket (capture_node, glare) adds ``capture/stripes_short`` and
``capture/ambient_short`` of the same stamp, published before ``capture/stripes``; they are
merged where the normal exposure saturates (``core.stripes.merge_exposures``). They are
optional: a capture whose five inputs are in is processed at once, unless its short stripe
frame has come and its short ambient frame not yet: then it waits for that up to
``bracket_timeout`` and goes on with the normal exposure alone (a warning) if it never comes.
A short pair that cannot be merged (``ExposureError``) is a warning too, never a lost cloud.

Expected failures are one throttled warning each and nothing is published: inputs of a stamp
that never all arrive (``match_timeout``), a mask or camera_info of another size, an encoding
that does not fit, no stripes found. The node keeps running.
"""
import sys
import time
from dataclasses import asdict

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header

from workpiece_grasp.conversions import (camera_info_to_numpy, image_to_numpy, numpy_to_cloud,
                                         pose_to_matrix)
from workpiece_grasp.core.calibration import CalibrationError, load_calibration
from workpiece_grasp.core.stripes import (ExposureError, StripeOptions, extract_stripes,
                                          stripe_cloud)
from workpiece_grasp.nodes.common import (RELIABLE_QOS, StampCache, ThrottledLog, declare,
                                          run_node, since_stamp_ms, warm_up)

__all__ = ['CloudNode', 'main']

INPUTS = ('stripes', 'ambient', 'mask', 'camera_info', 'camera_pose')
SHORT_INPUTS = ('stripes_short', 'ambient_short')

# name: (description, low, high) of the StripeOptions fields that are node parameters.
_TUNING = {
    'gamma': ('camera encoding gamma (1.0: linear sensor)', 0.2, 5.0),
    'min_contrast': ('least stripe intensity of a peak, linear grey levels', 0.5, 255.0),
    'noise_factor': ('peak contrast in robust noise sigmas', 0.0, 50.0),
    'half_window': ('cross-profile window half-width h, px (window 2 h + 1)', 1, 20),
    'max_clip': ('saturated run the window may widen by either side, px', 0, 64),
    'min_sigma': ('least fitted stripe width (1 sigma), px', 0.1, 20.0),
    'max_sigma': ('largest fitted stripe width (1 sigma), px', 0.2, 50.0),
    'stripe_sigma': ('stripe width (1 sigma) taken as known where its top is clipped, px',
                     0.1, 50.0),
    'link_px': ('deviation of a centre from its segment prediction, px per row', 0.05, 10.0),
    'max_gap': ('rows a stripe segment may skip', 0, 50),
    'min_length': ('fewest rows of a kept stripe segment', 1, 10000),
    'trim': ('rows dropped at each segment end', 0, 100),
    'mask_dilation': ('pixels the segmentation mask grows by', 0, 100),
    'end_rows': ('rows at each segment end checked against the line of the rows inward',
                 2, 1000),
    'end_tolerance': ('largest distance of an end point from that line, m', 1e-5, 0.1),
    'working_distance': ('expected depth of the target, m', 0.05, 5.0),
    'depth_window': ('largest depth of a segment from the reference depth, m', 0.001, 1.0),
}


def _stamp_key(stamp):
    return (int(stamp.sec), int(stamp.nanosec))


class CloudNode(Node):
    """Thin glue: five stamped inputs -> stripe_cloud -> PointCloud2 in `world`."""

    def __init__(self, **kwargs):
        super().__init__('cloud_node', **kwargs)
        path = declare(self, 'calibration_file', '', 'calibration YAML (DESIGN.md format)',
                       read_only=True)
        self._intrinsics = declare(self, 'intrinsics', 'calibration',
                                   "K and D from 'calibration' (the light planes were fitted "
                                   "with them) or 'camera_info'", read_only=True)
        timeout = declare(self, 'match_timeout', 2.0,
                          'seconds to wait for all inputs of one stamp', 0.1, 600.0)
        size = declare(self, 'cache_size', 8, 'stamps held while waiting for the rest', 1, 100)
        self._bracket_timeout = declare(self, 'bracket_timeout', 1.0,
                                        'seconds a capture whose short stripe frame came waits '
                                        'for its short ambient frame', 0.0, 60.0)
        defaults = asdict(StripeOptions())
        for name, (text, low, high) in _TUNING.items():
            declare(self, name, defaults[name], text, low, high)
        self._log = ThrottledLog(self.get_logger())
        warm_up(self, 'stripe extraction', self._warm_up)
        self._calibration, self._calibration_error = None, None
        try:
            self._calibration = load_calibration(path)
        except CalibrationError as exc:
            self._calibration_error = str(exc)
            self.get_logger().error(f'cloud: no usable calibration: {exc}')
        self._cache = StampCache(INPUTS, timeout, size)
        self._match_timeout = timeout
        self._short = {}   # stamp key -> (first arrival, {short input name: msg})
        self._held = {}    # stamp key -> (deadline, the five inputs): waiting for ambient_short
        self._pub = self.create_publisher(PointCloud2, 'workpiece/points', RELIABLE_QOS)
        for name in SHORT_INPUTS:
            self.create_subscription(Image, f'capture/{name}', self._short_receiver(name),
                                     RELIABLE_QOS)
        for name, topic, kind in (('stripes', 'capture/stripes', Image),
                                  ('ambient', 'capture/ambient', Image),
                                  ('mask', 'segmentation/mask', Image),
                                  ('camera_info', 'capture/camera_info', CameraInfo),
                                  ('camera_pose', 'capture/camera_pose', PoseStamped)):
            self.create_subscription(kind, topic, self._receiver(name), RELIABLE_QOS)
        self.create_timer(min(0.5, timeout / 2), self._expire)

    def _receiver(self, name):
        def receive(msg):
            key = _stamp_key(msg.header.stamp)
            complete = self._cache.add(key, name, msg)
            if complete is None:
                return
            short = self._short.get(key, (0.0, {}))[1]
            if 'stripes_short' in short and 'ambient_short' not in short:
                self._held[key] = (time.monotonic() + self._bracket_timeout, complete)
            else:
                self._process(complete)
        return receive

    def _short_receiver(self, name):
        def receive(msg):
            key = _stamp_key(msg.header.stamp)
            self._short.setdefault(key, (time.monotonic(), {}))[1][name] = msg
            if key in self._held and len(self._short[key][1]) == len(SHORT_INPUTS):
                self._process(self._held.pop(key)[1])
        return receive

    def _expire(self):
        for (sec, nsec), missing in self._cache.expire():
            self._log.warn('unmatched', f'cloud: inputs of stamp {sec}.{nsec:09d} never all '
                                        f'arrived (missing {", ".join(missing)}): dropped')
        now = time.monotonic()
        for key in [k for k, (deadline, _) in self._held.items() if now >= deadline]:
            self._log.warn('bracket', f'cloud: capture {key[0]}.{key[1]:09d}: no '
                                      f'capture/ambient_short within {self._bracket_timeout:g} s '
                                      'of the rest: the normal exposure alone')
            self._process(self._held.pop(key)[1])
        for key in [k for k, (first, _) in self._short.items()
                    if now - first > self._match_timeout and k not in self._held]:
            del self._short[key]

    def _warm_up(self):
        # A 96 x 96 frame with one red stripe, 2 px wide, down its middle.
        ambient = np.full((96, 96, 3), 60, np.uint8)
        stripes = ambient.copy()
        profile = np.exp(-0.5 * ((np.arange(96) - 47.3) / 1.5) ** 2)
        stripes[..., 0] = np.clip(60 + 150 * profile, 0, 255).astype(np.uint8)[None, :]
        extract_stripes(stripes, ambient, np.full((96, 96), 255, np.uint8), self._options())

    def _options(self) -> StripeOptions:
        return StripeOptions.from_mapping(
            {name: self.get_parameter(name).value for name in _TUNING})

    def _process(self, msgs):
        t0 = time.perf_counter()
        stamp = msgs['stripes'].header.stamp
        begun = since_stamp_ms(self, stamp)
        short = self._short.pop(_stamp_key(stamp), (0.0, {}))[1]
        if len(short) < len(SHORT_INPUTS):
            short = None
        try:
            try:
                result = self._cloud(msgs, short)
            except ExposureError as exc:
                self._log.warn('short', f'cloud: capture {stamp.sec}.{stamp.nanosec:09d}: '
                                        f'{exc}: the normal exposure alone')
                short = None
                result = self._cloud(msgs, None)
        except ValueError as exc:   # conversions, sizes, options, calibration
            self._log.warn('input', f'cloud: capture {stamp.sec}.{stamp.nanosec:09d} '
                                    f'skipped: {exc}')
            return
        ms = (time.perf_counter() - t0) * 1e3
        if result.stripe.size == 0:
            self._log.warn('empty', f'cloud: no stripes found in the mask ({result.mask_pixels} '
                                    f'px, {result.segments} segments): nothing published')
            return
        header = Header(stamp=stamp, frame_id='world')
        self._pub.publish(numpy_to_cloud(result.points_world, result.stripe, header))
        self.get_logger().info(
            f'cloud: {result.mask_pixels} px -> {result.stripe.size} pts, {result.stripes} '
            f'stripes, {result.segments} segments, {ms:.0f} ms (extract '
            f'{result.seconds["extract"] * 1e3:.0f} ms'
            + (f', {result.short_samples} mask samples from the short exposure'
               if short else '')
            + f'); inputs complete {begun:.0f} ms, cloud out '
            f'{since_stamp_ms(self, stamp):.0f} ms after the stamp')

    def _cloud(self, msgs, short):
        if self._calibration is None:
            raise ValueError(f'no usable calibration ({self._calibration_error})')
        cal = self._calibration
        stripes = _rgb(msgs['stripes'])
        ambient = _rgb(msgs['ambient'])
        mask = image_to_numpy(msgs['mask'], encodings=('mono8', '8UC1'))
        K, D, width, height = camera_info_to_numpy(msgs['camera_info'])
        h, w = stripes.shape[:2]
        if mask.shape != (h, w):
            raise ValueError(f'mask of {mask.shape[1]} x {mask.shape[0]} does not match the '
                             f'stripe image of {w} x {h}')
        if (width, height) != (w, h) or (cal.width, cal.height) != (w, h):
            raise ValueError(f'image of {w} x {h}, camera_info of {width} x {height}, '
                             f'calibration of {cal.width} x {cal.height}: sizes differ')
        if self._intrinsics == 'calibration':
            K, D = cal.K, cal.D
        elif self._intrinsics != 'camera_info':
            raise ValueError(f"intrinsics must be 'calibration' or 'camera_info', "
                             f'not {self._intrinsics!r}')
        T_world_camera = pose_to_matrix(msgs['camera_pose'].pose)
        pair = None
        if short is not None:
            try:
                pair = (_rgb(short['stripes_short']), _rgb(short['ambient_short']))
            except ValueError as exc:
                raise ExposureError(f'short exposure: {exc}') from exc
        return stripe_cloud(stripes, ambient, mask, K, D, cal.light_planes, T_world_camera,
                            self._options(), pair)


def _rgb(msg) -> np.ndarray:
    img = image_to_numpy(msg, encodings=('rgb8', 'bgr8'))
    return np.ascontiguousarray(img[..., ::-1]) if msg.encoding == 'bgr8' else img


def main(args=None):
    """Entry point of the `cloud_node` console script."""
    return run_node(CloudNode, args=args)


if __name__ == '__main__':
    sys.exit(main())
