"""The optimal suction grasp on a workpiece's largest plane (METHOD.md section 4, Algorithm 1),
with a seal check and a wrench check beyond the paper, and two baselines.

Algorithm 1 as implemented here:

1. the plane with the most points;
2. the **plane image**: the plane's points in plane coordinates (u, v), rasterised at
   ``pixel`` metres, then closed so that the image is the plane's *support* *(ours)*:

   * stripe clouds: u runs along the stripes; a closing with a line element across the
     stripes, ``gap_fill`` (1.25) times the widest regular stripe spacing long, fills the
     strip between two neighbouring stripe lines where both are present. Where a hole (or
     the outline) cuts one of them, the closing leaves a notch reaching most of the way to
     both neighbours, and nothing is filled beyond the outermost stripes or across a missing
     stripe (a gap over 1.6 times the median spacing): the support is the part of the face
     the stripes prove, never more;
   * unorganised clouds: a closing with a disc of twice the median point spacing.

   The boundary I_B is every support pixel with a non-support 4-neighbour (the outline and
   every hole); the distance of a point to I_B is read from a Euclidean distance transform
   of the support (minus half a pixel, so that it is measured to the support's edge).
3. c_0 is the plane point nearest to the image's centre pixel;
4. *(ours)* the plane points c_i are the centres of the support pixels (measured on the
   stripes, interpolated between them: a stripe cloud's own points all lie on a few lines);
   every c_i gets ``P = log(delta_1 / u) / log(max((delta_2 + lambda) / u, e))``
   with ``lambda = alpha * delta_1(c_0)``. **Units and guards (ours)**: distances enter
   the logs in ``score_unit`` (1 mm), and P is computed only for admissible points
   (delta_1 > inner radius > score_unit, so the numerator is positive and finite); the
   denominator's argument is floored at e, so it is at least 1 (no division by zero, no
   sign change, no infinite score near c_0 when c_0 lies on the boundary and lambda is 0).
   Admissible (the paper's criteria): delta_1 > the cup's inner radius and delta_2 <=
   ``max_shift``;
5. the five points with the largest P are the candidates; *(ours)* they are taken in order
   of P at least ``candidate_spacing`` apart (a stripe line carries hundreds of points
   0.3 mm apart, which would otherwise be five copies of one point), and a candidate that
   fails the seal or wrench check is skipped (with its reason) for the next one;
6. the grasp is the candidate with the largest delta_1.

Seal check *(ours)*: ``rim_samples`` points on the rim circle (the lip's centre line, radius
(inner + outer) / 2) must all lie on the support, and every cloud point within the cup's
footprint (outer radius) that S1 kept must be within ``seal_tolerance`` of the plane.
Wrench check *(ours)*: the part is a uniform sheet of
``areal_density`` over the supports of all its planes (mass and centre of mass); the vacuum
force ``vacuum_pressure * pi * r_inner^2`` must carry ``safety_factor`` times the pull along
the normal plus the tipping moment over r_inner, and friction (``friction`` times the force
left after the pull) the shear plus the twisting moment over r_inner.

The grasp pose: position on the plane, +z the outward normal (the cup approaches along -z),
x along the plane's longest extent (principal axis), quaternion [x, y, z, w]. Metres, SI.
"""
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from workpiece_grasp.core.geometry import make_transform, quat_from_matrix
from workpiece_grasp.core.planes import PlaneSegmentation

__all__ = ['GraspParams', 'PlaneImage', 'CameraView', 'WrenchCheck', 'Candidate', 'GraspResult',
           'plane_image', 'view_support', 'score', 'seal_check', 'wrench_check', 'sheet_mass',
           'grasp_frame', 'plan_grasp']

GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s^2 in world (z up)


@dataclass(frozen=True)
class GraspParams:
    """Cup, criteria and checks (metres, pascals, kilograms, degrees)."""

    inner_radius: float = 0.015      # m: the criterion delta_1 > inner radius + margin
    clearance_margin: float = 0.002  # m: over the inner radius (plane image and cloud errors)
    outer_radius: float = 0.020      # m: with inner_radius, the lip of the seal check
    pixel: float = 0.001             # m: plane image resolution
    alpha: float = 0.5               # lambda = alpha * delta_1(c_0)
    score_unit: float = 0.001        # m: the length unit inside the logs of P
    max_shift: float = 0.06          # m: criterion delta_2 <= max_shift
    candidates: int = 5
    candidate_spacing: float = 0.005  # m: between two candidates
    max_checks: int = 200            # candidates examined before giving up
    gap_fill: float = 1.25           # stripe clouds: closing length / stripe spacing
    rim_samples: int = 48
    seal_tolerance: float = 0.001    # m: cloud points under the cup off the plane
    seal_height: float = 0.01        # m: points this far above/below count as under the cup
    hidden_hole_radius: float = 0.0  # m: smallest hole that must not hide under the cup; 0 off
    vacuum_pressure: float = 60000.0  # Pa below ambient
    areal_density: float = 15.7      # kg/m^2 (2 mm steel sheet)
    friction: float = 0.5
    safety_factor: float = 2.0

    def validate(self):
        """Raise ValueError for inconsistent values."""
        if not 0 < self.inner_radius < self.outer_radius:
            raise ValueError('GraspParams: need 0 < inner_radius < outer_radius')
        if not 0 < self.score_unit < self.inner_radius:
            raise ValueError('GraspParams: need 0 < score_unit < inner_radius (log guard)')
        for name in ('pixel', 'max_shift', 'candidate_spacing', 'seal_tolerance',
                     'seal_height', 'vacuum_pressure', 'areal_density', 'safety_factor'):
            if not getattr(self, name) > 0:
                raise ValueError(f'GraspParams.{name} must be > 0')
        if self.alpha < 0 or self.friction < 0 or self.clearance_margin < 0 or \
                self.hidden_hole_radius < 0:
            raise ValueError('GraspParams: alpha, friction, clearance_margin and '
                             'hidden_hole_radius must be >= 0')
        if not 1.0 <= self.gap_fill < 2.0:
            raise ValueError('GraspParams.gap_fill must be in [1, 2) (2 bridges a lost stripe)')
        if self.candidates < 1 or self.max_checks < 1 or self.rim_samples < 8:
            raise ValueError('GraspParams: candidates, max_checks >= 1, rim_samples >= 8')


@dataclass
class PlaneImage:
    """A plane's 2-D image: pixel (row, col) centre = origin + (lo + (col, row) * pixel) in
    the (u, v) axes."""

    origin: np.ndarray    # (3,) m, a point of the plane
    axes: np.ndarray      # (2, 3) unit u, v in the plane; u x v = normal
    normal: np.ndarray    # (3,) unit outward
    pixel: float          # m
    lo: np.ndarray        # (2,) m: (u, v) of pixel (0, 0)'s centre
    support: np.ndarray   # (H, W) bool
    distance: np.ndarray  # (H, W) float64 m: distance to the boundary (0 off the support)
    closing_px: int       # length (stripes) or diameter (unorganised) of the closing
    unseen: np.ndarray = None  # (H, W) float64 m: distance to the nearest measured point

    def uv(self, points):
        """(N, 2) plane coordinates (m) of points (N x 3)."""
        return (np.asarray(points, float) - self.origin) @ self.axes.T

    def pixels(self, uv):
        """(N, 2) int (row, col) of plane coordinates; may fall outside the image."""
        cr = np.rint((np.asarray(uv, float) - self.lo) / self.pixel).astype(np.int64)
        return cr[:, ::-1]

    def lookup(self, image, uv, outside=0):
        """Values of ``image`` (H x W) at plane coordinates (N x 2); ``outside`` off it."""
        rc = self.pixels(uv)
        h, w = image.shape
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        out = np.full(rc.shape[0], outside, dtype=image.dtype)
        out[inside] = image[rc[inside, 0], rc[inside, 1]]
        return out

    def to_world(self, uv):
        """(N, 3) points of the plane at plane coordinates (N x 2)."""
        return self.origin + np.asarray(uv, float) @ self.axes

    def boundary(self):
        """(H, W) bool: support pixels with a non-support 4-neighbour (outline and holes)."""
        pad = np.pad(self.support, 1)
        inner = pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
        return self.support & ~inner

    def area(self):
        """Support area, m^2."""
        return float(self.support.sum()) * self.pixel ** 2


@dataclass
class WrenchCheck:
    """Whether the cup holds the part at a grasp point (newtons)."""

    ok: bool
    force: float          # N, vacuum force
    normal_load: float    # N, pull along the normal + tipping moment / r_inner
    shear_load: float     # N, shear + twisting moment / r_inner
    reason: str = ''


@dataclass
class Candidate:
    """A grasp point with its pose, distances (m) and score."""

    position: np.ndarray       # (3,) m, on the plane
    normal: np.ndarray         # (3,) outward; the cup approaches along -normal
    orientation: np.ndarray    # (4,) quaternion [x, y, z, w]: +z = normal
    clearance: float           # m, delta_1
    shift: float               # m, delta_2 (distance to c_0)
    score: float               # P
    wrench: WrenchCheck = None

    def matrix(self):
        """4 x 4 pose of the grasp frame in the cloud's frame."""
        return make_transform(self.orientation, self.position)


@dataclass
class GraspResult:
    """Result of :func:`plan_grasp`; ``grasp`` None means no grasp, ``reason`` says why."""

    grasp: Candidate
    reason: str
    candidates: list = field(default_factory=list)   # passing candidates, best first
    rejected: list = field(default_factory=list)     # [(position (3,), reason)]
    plane: int = -1                                   # index of the largest plane
    initial: np.ndarray = None                        # (3,) c_0
    lam: float = 0.0                                  # m, lambda
    baselines: dict = field(default_factory=dict)     # name: (position (3,), clearance m)
    image: PlaneImage = None
    mass: float = 0.0                                 # kg
    com: np.ndarray = None                            # (3,) m


def grasp_frame(normal, x_hint) -> np.ndarray:
    """3 x 3 rotation with z = ``normal`` and x = ``x_hint`` made orthogonal to it.

    Raises ValueError when the hint is parallel to the normal."""
    z = np.asarray(normal, float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x_hint, float) - (np.asarray(x_hint, float) @ z) * z
    if np.linalg.norm(x) < 1e-9:
        raise ValueError('grasp_frame: x hint parallel to the normal')
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _in_plane_axes(normal, direction):
    u = direction - (direction @ normal) * normal
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u)])


def plane_image(points, normal, offset, stripe=None, pixel=0.001, gap_fill=1.25, view=None):
    """The support image of a plane from its points (Algorithm 1 step 2, module docstring).

    ``points`` (N x 3, m, N >= 3) of one plane ``normal . x = offset``; ``stripe`` (N,) their
    stripe indices or None; ``view`` an optional CameraView: the support is then also cut to
    what the camera saw of the part (:func:`view_support`). Returns a PlaneImage whose u axis
    follows the stripes (stripe clouds) or the points' principal axis. Raises ValueError for
    fewer than 3 points.
    """
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 3:
        raise ValueError(f'plane_image needs N >= 3 points (N x 3), got {points.shape}')
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    centroid = points.mean(0)
    origin = centroid - (normal @ centroid - offset) * normal
    q = points - origin
    flat = q - np.outer(q @ normal, normal)
    _, v = np.linalg.eigh(flat.T @ flat)
    axes = _in_plane_axes(normal, v[:, -1])
    spacing = None
    if stripe is not None:
        stripe = np.asarray(stripe).ravel()
        direction, spacing = _stripe_geometry(flat, stripe, axes)
        if direction is not None:
            axes = _in_plane_axes(normal, direction)
    uv = flat @ axes.T
    pad = 2
    lo = uv.min(0) - pad * pixel
    w, h = (np.ceil((uv.max(0) - lo) / pixel).astype(int) + pad + 1)
    support = np.zeros((h, w), np.uint8)
    img = PlaneImage(origin, axes, normal, pixel, lo, support, None, 0)
    rc = img.pixels(uv)
    support[rc[:, 0], rc[:, 1]] = 1
    measured = support.copy()
    if spacing is not None:
        length = max(3, int(np.ceil(gap_fill * spacing / pixel)) | 1)
        support = cv2.dilate(support, np.ones((1, 3), np.uint8))  # along-stripe pinholes
        support = cv2.erode(support, np.ones((1, 3), np.uint8))
        support = _close(support, np.ones((length, 1), np.uint8))
    else:
        tree = cKDTree(uv)
        probe = uv[::max(1, uv.shape[0] // 500)]
        nn = tree.query(probe, k=2)[0][:, 1]
        length = max(3, int(np.ceil(4 * np.median(nn) / pixel)) | 1)
        support = _close(support, cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                            (length, length)))
    img.support = support.astype(bool)
    if view is not None:
        img.support &= view_support(img, view)
        support = img.support.astype(np.uint8)
    img.closing_px = length
    dt = cv2.distanceTransform(np.pad(support, 1), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    img.distance = np.where(img.support, np.maximum(dt - 0.5, 0.0) * pixel, 0.0)
    img.unseen = cv2.distanceTransform(1 - measured, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * pixel
    return img


@dataclass
class CameraView:
    """What the camera saw of the part: the segmentation ``mask`` (H x W bool, True on the
    part; its holes and outline are where the table shows), the intrinsics ``K`` (3 x 3,
    pixels), distortion ``D`` (plumb_bob k1, k2, p1, p2, k3; fewer are padded with zeros)
    and ``T_world_camera`` (4 x 4, world <- optical frame, m). A mask of another dtype (mono8)
    counts pixels above 128 as the part. Raises ValueError on malformed values."""

    mask: np.ndarray
    K: np.ndarray
    D: np.ndarray
    T_world_camera: np.ndarray

    def __post_init__(self):
        self.mask = np.asarray(self.mask)
        if self.mask.ndim != 2 or self.mask.size == 0:
            raise ValueError(f'CameraView: mask must be H x W, got shape {self.mask.shape}')
        if self.mask.dtype != bool:
            self.mask = self.mask > 128  # mono8 0/255; 128 (a ground truth's unsure band) off
        self.K = np.asarray(self.K, float).reshape(3, 3)
        if not (self.K[0, 0] > 0 and self.K[1, 1] > 0):
            raise ValueError('CameraView: K needs positive focal lengths')
        D = np.asarray(self.D, float).ravel()
        if D.size > 5:
            raise ValueError(f'CameraView: D must be plumb_bob (up to 5 numbers), got {D.size}')
        self.D = np.concatenate([D, np.zeros(5 - D.size)])
        self.T_world_camera = np.asarray(self.T_world_camera, float).reshape(4, 4)
        if not np.isfinite(self.T_world_camera).all() or \
                not np.allclose(self.T_world_camera[3], [0, 0, 0, 1]):
            raise ValueError('CameraView: T_world_camera must be a finite rigid 4 x 4 transform')


def view_support(image, view):
    """(H, W) bool over a PlaneImage: pixels whose centre, projected into the camera, falls
    on the mask. A hole between two stripe lines has no cloud point, but the camera sees the
    table through it: this is what keeps the support from being filled across it *(ours)*.
    Pixels behind the camera or outside the frame are False."""
    rows, cols = np.nonzero(image.support)  # only support pixels can stay support
    world = image.to_world(image.lo + np.column_stack([cols, rows]) * image.pixel)
    T = np.linalg.inv(np.asarray(view.T_world_camera, float))
    cam = world @ T[:3, :3].T + T[:3, 3]
    front = cam[:, 2] > 1e-6
    out = np.zeros(rows.size, bool)
    if front.any():
        px, _ = cv2.projectPoints(cam[front], np.zeros(3), np.zeros(3),
                                  np.asarray(view.K, float), np.asarray(view.D, float))
        xy = np.rint(px.reshape(-1, 2)).astype(np.int64)
        mh, mw = view.mask.shape
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < mw) & (xy[:, 1] >= 0) & (xy[:, 1] < mh)
        hit = np.zeros(xy.shape[0], bool)
        hit[inside] = view.mask[xy[inside, 1], xy[inside, 0]]
        out[np.flatnonzero(front)] = hit
    seen = np.zeros(image.support.shape, bool)
    seen[rows, cols] = out
    return seen


def _close(mask, kernel):
    """Morphological closing with a zero border (no filling from outside the image)."""
    ph, pw = kernel.shape[0], kernel.shape[1]
    padded = np.pad(mask, ((ph, ph), (pw, pw)))
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_CONSTANT,
                              borderValue=0)
    return closed[ph:-ph, pw:-pw]


def _stripe_geometry(flat, stripe, axes):
    """Mean in-plane stripe direction (3,) and the regular stripe spacing (m) of one plane's
    points; ``(None, None)`` when fewer than two stripes lie on it. Per-stripe principal
    axes from grouped sums (one pass, no loop over stripes)."""
    order = np.argsort(stripe, kind='stable')
    ids = stripe[order]
    starts = np.flatnonzero(np.diff(ids, prepend=ids[0] - 1))
    if starts.size < 2:
        return None, None
    q = flat[order] - flat.mean(0)  # centred: the sums keep their precision
    count = np.diff(np.append(starts, q.shape[0]))
    means = np.add.reduceat(q, starts, axis=0) / count[:, None]
    outer = np.add.reduceat(np.einsum('ni,nj->nij', q, q), starts, axis=0)
    cov = outer / count[:, None, None] - np.einsum('si,sj->sij', means, means)
    dirs = np.linalg.eigh(cov)[1][:, :, -1]
    dirs *= np.where(dirs @ axes[0] >= 0, 1.0, -1.0)[:, None] * count[:, None]
    direction = dirs.sum(0)
    direction /= np.linalg.norm(direction)
    across = np.cross(np.cross(axes[0], axes[1]), direction)
    gaps = np.abs(np.diff(means @ across))
    regular = gaps[gaps <= 1.6 * np.median(gaps)]
    return direction, float(regular.max())


def score(delta1, delta2, lam, unit=0.001):
    """Algorithm 1's score P (module docstring): arrays of delta_1, delta_2 (m), lambda (m).

    P = log(delta_1 / unit) / log(max((delta_2 + lam) / unit, e)). Meant for admissible
    points (delta_1 > unit); raises ValueError where delta_1 <= unit (P would be <= 0 or
    undefined) or lam < 0."""
    delta1 = np.asarray(delta1, float)
    delta2 = np.asarray(delta2, float)
    if lam < 0 or unit <= 0:
        raise ValueError('score: lambda >= 0 and unit > 0 needed')
    if np.any(~(delta1 > unit)) or np.any(~(delta2 >= 0)):
        raise ValueError('score: every delta_1 must exceed the unit and delta_2 be >= 0')
    return np.log(delta1 / unit) / np.log(np.maximum((delta2 + lam) / unit, np.e))


def seal_check(image, centre_uv, cloud_uvh, params):
    """Seal of the cup at plane coordinates ``centre_uv`` (2,) m.

    ``cloud_uvh`` (N x 3): every finite cloud point as (u, v, height above the plane), m.
    Returns '' when the rim circle (radius (inner + outer) / 2, ``rim_samples`` points) lies
    wholly on the support and no cloud point under the cup is more than ``seal_tolerance``
    off the plane;
    else the reason."""
    angles = np.linspace(0.0, 2 * np.pi, params.rim_samples, endpoint=False)
    radius = (params.inner_radius + params.outer_radius) / 2
    rim = np.asarray(centre_uv, float) + radius * np.column_stack(
        [np.cos(angles), np.sin(angles)])
    off = int((~image.lookup(image.support, rim, outside=False)).sum())
    if off:
        return (f'seal: {off} of {params.rim_samples} rim points off the support '
                f'(hole or edge under the rim)')
    near = ((cloud_uvh[:, :2] - centre_uv) ** 2).sum(1) <= params.outer_radius ** 2
    near &= np.abs(cloud_uvh[:, 2]) <= params.seal_height
    if near.any():
        worst = float(np.abs(cloud_uvh[near, 2]).max())
        if worst > params.seal_tolerance:
            return (f'seal: surface under the cup {worst * 1e3:.2f} mm off the plane '
                    f'(> {params.seal_tolerance * 1e3:.2f} mm)')
    return ''


def sheet_mass(images, areal_density):
    """Mass (kg) and centre of mass (3,) m of a uniform sheet over the supports of
    ``images`` (PlaneImage list); (0, None) when they have no support."""
    total, moment = 0.0, np.zeros(3)
    for img in images:
        rows, cols = np.nonzero(img.support)
        if rows.size == 0:
            continue
        uv = img.lo + np.column_stack([cols, rows]) * img.pixel
        area = rows.size * img.pixel ** 2
        total += area
        moment += area * img.to_world(uv.mean(0)[None])[0]
    if total == 0:
        return 0.0, None
    return areal_density * total, moment / total


def wrench_check(position, normal, mass, com, params, gravity=GRAVITY) -> WrenchCheck:
    """Whether the vacuum holds a part of ``mass`` (kg) with centre of mass ``com`` (3,) m
    from a cup at ``position`` (3,) m pressed along -``normal`` (module docstring)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    force = params.vacuum_pressure * np.pi * params.inner_radius ** 2
    weight = mass * np.asarray(gravity, float)
    pull = max(0.0, -float(weight @ n))
    shear = float(np.linalg.norm(weight - (weight @ n) * n))
    lever = (np.asarray(com, float) - position) if com is not None else np.zeros(3)
    moment = np.cross(lever, weight)
    twist = abs(float(moment @ n))
    tip = float(np.linalg.norm(moment - (moment @ n) * n))
    normal_load = pull + tip / params.inner_radius
    shear_load = shear + twist / params.inner_radius
    s = params.safety_factor
    if s * normal_load > force:
        return WrenchCheck(False, force, normal_load, shear_load,
                           f'wrench: {s:g} x normal load {normal_load:.1f} N (pull + tipping '
                           f'moment) > vacuum force {force:.1f} N')
    grip = params.friction * (force - pull)
    if s * shear_load > grip:
        return WrenchCheck(False, force, normal_load, shear_load,
                           f'wrench: {s:g} x shear load {shear_load:.1f} N > friction '
                           f'{grip:.1f} N')
    return WrenchCheck(True, force, normal_load, shear_load)


def _pose(img, uv, x_axis):
    """Position (3,) on the plane and quaternion (4,) of a grasp at plane coordinates uv."""
    R = grasp_frame(img.normal, x_axis)
    return img.to_world(np.asarray(uv, float)[None])[0], quat_from_matrix(R)


def plan_grasp(points, segmentation: PlaneSegmentation, stripe=None,
               params=GraspParams(), view=None) -> GraspResult:
    """Algorithm 1 on the largest plane, with the seal and wrench checks (module docstring).

    ``points`` (N x 3, m) and ``stripe`` (N,) or None: the cloud that ``segmentation`` came
    from; ``view`` (CameraView or None) what the camera saw, to cut the supports to it.
    Returns a GraspResult; without an admissible grasp its ``grasp`` is None and
    ``reason`` says why (never a grasp that breaks the criteria). Raises ValueError for
    inconsistent inputs or parameters.
    """
    params.validate()
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3 or \
            points.shape[0] != segmentation.labels.shape[0]:
        raise ValueError(f'points {points.shape} do not match the segmentation '
                         f'({segmentation.labels.shape[0]} labels)')
    if not segmentation.planes:
        return GraspResult(None, 'no plane in the cloud')
    stripe = None if stripe is None else np.asarray(stripe).ravel()
    images = [plane_image(points[p.indices], p.normal, p.offset,
                          None if stripe is None else stripe[p.indices], params.pixel,
                          params.gap_fill, view) for p in segmentation.planes]
    mass, com = sheet_mass(images, params.areal_density)
    plane, img = segmentation.planes[0], images[0]                     # step 1
    idx = plane.indices
    # The plane's points c_i are the support pixels' centres: measured on the stripes and
    # interpolated between them, so that a grasp between two stripe lines can be found.
    rows, cols = np.nonzero(img.support)
    uv = img.lo + np.column_stack([cols, rows]) * img.pixel
    delta1 = img.distance[rows, cols]                                  # step 2
    centre = img.lo + (np.array(img.support.shape[::-1]) - 1) / 2 * img.pixel
    i0 = int(np.argmin(((uv - centre) ** 2).sum(1)))                   # step 3
    delta2 = np.linalg.norm(uv - uv[i0], axis=1)
    lam = params.alpha * float(delta1[i0])
    flat = points[idx] - points[idx].mean(0)
    flat -= np.outer(flat @ img.normal, img.normal)
    x_axis = np.linalg.eigh(flat.T @ flat)[1][:, -1]                   # longest extent
    baselines = _baselines(img, img.uv(points[idx]).mean(0), x_axis)
    result = GraspResult(None, '', plane=0, initial=img.to_world(uv[i0][None])[0], lam=lam,
                         baselines=baselines, image=img, mass=mass, com=com)
    needed = params.inner_radius + params.clearance_margin
    admissible = (delta1 > needed) & (delta2 <= params.max_shift)
    if not admissible.any():
        reach = delta1[delta2 <= params.max_shift]
        result.reason = (f'no point with boundary clearance > {needed * 1e3:.1f} mm (inner '
                         f'radius + margin) within {params.max_shift * 1e3:.0f} mm of the '
                         f'initial point (best clearance {reach.max() * 1e3:.1f} mm there, '
                         f'{delta1.max() * 1e3:.1f} mm on the whole plane)')
        return result
    cand = np.flatnonzero(admissible)
    P = score(delta1[cand], delta2[cand], lam, params.score_unit)     # step 4
    order = cand[np.lexsort((cand, -P))]
    P_of = dict(zip(cand.tolist(), P.tolist()))
    finite = ~segmentation.dropped  # S1's wrong data and non-finite points left out
    cloud_uvh = np.column_stack([img.uv(points[finite]),
                                 (points[finite] - img.origin) @ img.normal])
    cloud_uvh = cloud_uvh[np.argsort(cloud_uvh[:, 0], kind='stable')]  # by u: a window each
    hidden = _hidden_hole_room(img, params)
    blocked = np.zeros(uv.shape[0], bool)
    checked = 0
    while len(result.candidates) < params.candidates and checked < params.max_checks:
        free = order[~blocked[order]]                                  # step 5
        if free.size == 0:
            break
        i = int(free[0])
        blocked |= ((uv - uv[i]) ** 2).sum(1) < params.candidate_spacing ** 2
        checked += 1
        position, quat = _pose(img, uv[i], x_axis)
        lo, hi = np.searchsorted(cloud_uvh[:, 0], uv[i, 0] + np.array(
            [-params.outer_radius, params.outer_radius]))
        reason = seal_check(img, uv[i], cloud_uvh[lo:hi], params)
        if not reason and hidden is not None:
            reason = _hidden_hole_reason(hidden[rows[i], cols[i]], params)
        wrench = None
        if not reason:
            wrench = wrench_check(position, img.normal, mass, com, params)
            reason = wrench.reason
        if reason:
            result.rejected.append((position, reason))
            continue
        result.candidates.append(Candidate(position, img.normal.copy(), quat,
                                           float(delta1[i]), float(delta2[i]), P_of[i],
                                           wrench))
    if not result.candidates:
        result.reason = (f'all {checked} candidates failed the checks: ' +
                         '; '.join(sorted({why.split(':')[0] for _, why in result.rejected})))
        return result
    result.candidates.sort(key=lambda c: (-c.clearance, -c.score))     # step 6
    result.grasp = result.candidates[0]
    return result


def _hidden_hole_room(img, params):
    """(H, W) float64 m: distance from each pixel to the nearest support pixel where a hole
    of ``hidden_hole_radius`` could lie unseen (no measured point within that radius: between
    two stripe lines, or in a sparse unorganised cloud); None when the check is off."""
    if params.hidden_hole_radius <= 0:
        return None
    room = (img.support & (img.unseen >= params.hidden_hole_radius)).astype(np.uint8)
    if not room.any():
        return np.full(img.support.shape, np.inf)
    return cv2.distanceTransform(1 - room, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * img.pixel


def _hidden_hole_reason(room, params):
    """'' when no hole of ``hidden_hole_radius`` could hide within the cup's outer radius
    (``room`` m from the grasp to the nearest place it could lie), else the reason."""
    if room >= params.outer_radius + params.hidden_hole_radius:
        return ''
    return (f'unseen: a hole of radius {params.hidden_hole_radius * 1e3:.1f} mm could lie '
            f'unmeasured under the cup ({room * 1e3:.1f} mm from its centre)')


def _baselines(img, centroid, x_axis):
    """The two baselines: the plane's centroid (plane coordinates (2,)) and the distance
    transform's maximum, each ``(position (3,), clearance m, quaternion (4,))``."""
    r, c = np.unravel_index(int(np.argmax(img.distance)), img.distance.shape)
    peak = img.lo + np.array([c, r]) * img.pixel
    out = {}
    for name, at in (('centroid', centroid), ('distance_max', peak)):
        position, quat = _pose(img, at, x_axis)
        clearance = float(img.lookup(img.distance, at[None], outside=0.0)[0])
        out[name] = (position, clearance, quat)
    return out
