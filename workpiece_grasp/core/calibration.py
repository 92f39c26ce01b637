"""The calibration file and the calibration math: camera, light planes and hand-eye.

The file (YAML, DESIGN.md)::

    camera:   {width: W, height: H, K: [9 numbers, row-major], D: [k1, k2, p1, p2, k3]}
    projector:
      light_planes: [[a, b, c, d], ...]   # camera optical frame, metres, |(a, b, c)| = 1
    hand_eye: {T_tool0_camera: [16 numbers, row-major]}

Light planes (METHOD.md eq. 12, 13): the paper takes the normal as the cross product of two
in-plane vectors and ``d`` from one point; with many stripe points on a board at several poses
and heights the least-squares generalisation is the total-least-squares plane (the normal is
the singular vector of the centred points with the smallest singular value) **(ours)**. Planes
are stored with the sign that makes ``d >= 0`` (the camera centre on the negative side).

Camera intrinsics and board poses wrap ``cv2.calibrateCamera`` and ``cv2.solvePnP``; hand-eye
wraps ``cv2.calibrateHandEye`` with all five of its methods and picks the one whose board
poses in the arm's base agree best (no ground truth is needed to choose) **(ours)**.
"""
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from workpiece_grasp.core.geometry import rotation_angle_deg, transform_points
from workpiece_grasp.core.triangulation import intersect_rays_with_planes, undistort_pixels

__all__ = ['CalibrationError', 'Calibration', 'load_calibration', 'save_calibration',
           'nominal_light_planes', 'canonical_plane', 'plane_errors', 'PlaneFit',
           'fit_light_plane', 'plane_of_board', 'stripe_points_on_board', 'board_points',
           'CameraCalibration', 'calibrate_camera', 'estimate_board_pose',
           'HAND_EYE_METHODS', 'HandEyeResult', 'calibrate_hand_eye', 'hand_eye_errors']

# A unit normal read from a file may carry rounding; anything further off is a broken file.
_UNIT_TOLERANCE = 1e-6
_RIGID_TOLERANCE = 1e-6


class CalibrationError(ValueError):
    """A calibration file or calibration input that cannot be used: the text says why."""


def _rigid(T, name) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape == (16,):
        T = T.reshape(4, 4)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise CalibrationError(f'{name} must be 16 finite numbers (4 x 4 row-major)')
    R = T[:3, :3]
    if (np.abs(R @ R.T - np.eye(3)).max() > _RIGID_TOLERANCE
            or abs(np.linalg.det(R) - 1.0) > _RIGID_TOLERANCE
            or np.abs(T[3] - [0, 0, 0, 1]).max() > _RIGID_TOLERANCE):
        raise CalibrationError(f'{name} is not a rigid transform (rotation not orthonormal '
                               'or last row not 0 0 0 1)')
    return T


@dataclass
class Calibration:
    """Everything the cloud needs about the sensor head; validated on construction.

    width, height: image size in pixels. K: 3 x 3 float64 intrinsics (pixels).
    D: (5,) float64 plumb_bob distortion [k1, k2, p1, p2, k3].
    light_planes: P x 4 float64 ``[a, b, c, d]`` in the camera optical frame (metres, unit
        normals), in stripe-index order (left to right in the image).
    T_tool0_camera: 4 x 4 float64, the camera optical frame in the carry arm's tool0.
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    light_planes: np.ndarray
    T_tool0_camera: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        self.width, self.height = int(self.width), int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(f'image size {self.width} x {self.height} is not positive')
        K = np.asarray(self.K, dtype=float)
        K = K.reshape(3, 3) if K.size == 9 else K
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError('camera K must be 9 finite numbers with fx, fy > 0')
        D = np.asarray(self.D, dtype=float).ravel()
        if D.size != 5 or not np.all(np.isfinite(D)):
            raise CalibrationError(f'camera D must be 5 finite numbers, got {D.size}')
        planes = np.asarray(self.light_planes, dtype=float)
        if planes.ndim != 2 or planes.shape[1] != 4 or planes.shape[0] == 0:
            raise CalibrationError(f'light_planes must be a non-empty list of [a, b, c, d], '
                                   f'got shape {planes.shape}')
        if not np.all(np.isfinite(planes)):
            raise CalibrationError('light_planes contain non-finite numbers')
        norms = np.linalg.norm(planes[:, :3], axis=1)
        bad = np.flatnonzero(np.abs(norms - 1.0) > _UNIT_TOLERANCE)
        if bad.size:
            raise CalibrationError(f'light plane(s) {bad.tolist()} have no unit normal '
                                   f'(|(a, b, c)| = {norms[bad].round(6).tolist()})')
        self.K, self.D = K, D
        self.light_planes = np.column_stack([planes[:, :3] / norms[:, None], planes[:, 3]])
        self.T_tool0_camera = _rigid(self.T_tool0_camera, 'hand_eye.T_tool0_camera')


def load_calibration(path) -> Calibration:
    """Read and validate a calibration file (YAML, DESIGN.md). Raises CalibrationError."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise CalibrationError(f'cannot read calibration file {path}: {exc}') from exc
    except yaml.YAMLError as exc:
        raise CalibrationError(f'calibration file {path} is not YAML: {exc}') from exc
    try:
        camera, projector = data['camera'], data['projector']
        return Calibration(width=camera['width'], height=camera['height'], K=camera['K'],
                           D=camera['D'], light_planes=projector['light_planes'],
                           T_tool0_camera=data['hand_eye']['T_tool0_camera'])
    except (KeyError, TypeError) as exc:
        raise CalibrationError(f'calibration file {path} lacks {exc} (DESIGN.md format: '
                               'camera, projector.light_planes, hand_eye)') from exc


def save_calibration(calibration: Calibration, path, extra=None) -> None:
    """Write ``calibration`` as YAML; ``extra`` (a dict) adds more top-level fields."""
    data = {
        'camera': {'width': calibration.width, 'height': calibration.height,
                   'K': [float(v) for v in calibration.K.ravel()],
                   'D': [float(v) for v in calibration.D.ravel()]},
        'projector': {'light_planes': [[float(v) for v in p] for p in calibration.light_planes]},
        'hand_eye': {'T_tool0_camera': [float(v) for v in calibration.T_tool0_camera.ravel()]},
    }
    data.update(extra or {})
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False))


def nominal_light_planes(baseline, converge_distance, count, spacing_rad) -> np.ndarray:
    """The light planes of the projector's design model, in the camera optical frame.

    The projector frame P sits at ``(baseline, 0, 0)`` in the camera frame C, turned about C's
    y axis by ``-atan(baseline / converge_distance)`` so that its z axis crosses C's z axis at
    ``converge_distance``; plane i (0..count-1, left to right) has the normal
    ``(cos t_i, 0, -sin t_i)`` in P with ``t_i = (i - (count - 1) / 2) * spacing_rad`` and
    passes through P's origin. Metres and radians in; count x 4 ``[a, b, c, d]`` out, the
    starting guess that identifies stripes before the planes are calibrated.
    """
    if baseline <= 0 or converge_distance <= 0 or count < 1 or spacing_rad <= 0:
        raise ValueError('baseline, converge_distance, spacing_rad must be > 0, count >= 1')
    yaw = -np.arctan2(baseline, converge_distance)
    R = np.array([[np.cos(yaw), 0.0, np.sin(yaw)], [0.0, 1.0, 0.0],
                  [-np.sin(yaw), 0.0, np.cos(yaw)]])
    t = (np.arange(count) - (count - 1) / 2.0) * spacing_rad
    normals = np.column_stack([np.cos(t), np.zeros(count), -np.sin(t)]) @ R.T
    planes = np.column_stack([normals, normals @ np.array([baseline, 0.0, 0.0])])
    return np.array([canonical_plane(p) for p in planes])


def canonical_plane(plane) -> np.ndarray:
    """``[a, b, c, d]`` scaled to a unit normal with the sign that makes ``d >= 0`` (ties:
    ``a >= 0``). Raises ValueError for a zero normal."""
    plane = np.asarray(plane, dtype=float).ravel()
    if plane.size != 4:
        raise ValueError(f'a plane is 4 numbers [a, b, c, d], got {plane.size}')
    n = np.linalg.norm(plane[:3])
    if n == 0 or not np.isfinite(n):
        raise ValueError('plane has a zero or non-finite normal')
    plane = plane / n
    flip = plane[3] < 0 or (plane[3] == 0 and plane[0] < 0)
    return -plane if flip else plane


def plane_errors(estimated, truth):
    """Angle between normals (degrees) and offset difference (metres) of two planes
    ``[a, b, c, d]``, both made canonical first. Returns ``(angle_deg, offset_m)``."""
    e, t = canonical_plane(estimated), canonical_plane(truth)
    angle = np.degrees(np.arccos(np.clip(abs(float(e[:3] @ t[:3])), -1.0, 1.0)))
    return float(angle), float(abs(e[3] - t[3]))


@dataclass
class PlaneFit:
    """A least-squares plane: ``plane`` [a, b, c, d] (canonical, metres), ``rms`` and ``max``
    point-to-plane distance (metres), ``count`` points used."""

    plane: np.ndarray
    rms: float
    max: float
    count: int


def fit_light_plane(points) -> PlaneFit:
    """Total-least-squares plane through N x 3 points (metres, any frame), eq. 12 and 13.

    Needs at least 3 points that are not collinear (a light plane needs stripe points from
    at least two board poses that are not coplanar with each other in a line). Raises
    ValueError otherwise.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'points must be N x 3, got shape {points.shape}')
    points = points[np.all(np.isfinite(points), axis=1)]
    if points.shape[0] < 3:
        raise ValueError(f'a plane needs at least 3 finite points, got {points.shape[0]}')
    centre = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - centre, full_matrices=False)
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        raise ValueError('the points are collinear: the plane is undetermined')
    normal = vt[2]
    plane = canonical_plane(np.r_[normal, normal @ centre])
    dist = points @ plane[:3] - plane[3]
    return PlaneFit(plane=plane, rms=float(np.sqrt(np.mean(dist ** 2))),
                    max=float(np.abs(dist).max()), count=int(points.shape[0]))


def plane_of_board(T_camera_board) -> np.ndarray:
    """The board's plane (its z = 0 plane) in the camera frame: [a, b, c, d], canonical."""
    T = np.asarray(T_camera_board, dtype=float)
    normal = T[:3, 2]
    return canonical_plane(np.r_[normal, normal @ T[:3, 3]])


def stripe_points_on_board(pixels, K, D, T_camera_board) -> np.ndarray:
    """3-D points (N x 3, metres, camera frame) of stripe pixels (N x 2, distorted image)
    that lie on a board at pose ``T_camera_board`` (4 x 4): the input to fit_light_plane."""
    return intersect_rays_with_planes(undistort_pixels(pixels, K, D),
                                      plane_of_board(T_camera_board))


def board_points(columns, rows, square) -> np.ndarray:
    """Inner-corner positions of a checkerboard in its own frame: (rows * columns) x 3
    float32, metres, row by row, z = 0 (the order cv2.findChessboardCorners reports)."""
    if columns < 2 or rows < 2 or square <= 0:
        raise ValueError('a board needs at least 2 x 2 inner corners and a positive square')
    grid = np.mgrid[0:columns, 0:rows].T.reshape(-1, 2) * float(square)
    return np.column_stack([grid, np.zeros(len(grid))]).astype(np.float32)


@dataclass
class CameraCalibration:
    """cv2.calibrateCamera's answer: K 3 x 3, D (5,), rms reprojection error (pixels), and
    one 4 x 4 ``T_camera_board`` per view."""

    K: np.ndarray
    D: np.ndarray
    rms: float
    T_camera_board: list


def _to_transform(rvec, tvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, dtype=float).reshape(3)
    return T


def calibrate_camera(object_points, image_points, image_size, fix_k3=True) -> CameraCalibration:
    """Intrinsics and distortion from views of a planar board (cv2.calibrateCamera).

    object_points: list of M_i x 3 board points (metres, board frame), one per view.
    image_points: list of M_i x 2 detected pixels, same order. image_size: (width, height).
    fix_k3: keep k3 = 0 (a mild lens; freeing it trades bias for variance).
    Needs at least 3 views. Raises CalibrationError on unusable input.
    """
    if len(object_points) != len(image_points) or len(object_points) < 3:
        raise CalibrationError(f'calibrate_camera needs >= 3 views with matching point lists, '
                               f'got {len(object_points)} and {len(image_points)}')
    obj = [np.asarray(o, dtype=np.float32).reshape(-1, 3) for o in object_points]
    img = [np.asarray(i, dtype=np.float32).reshape(-1, 2) for i in image_points]
    if any(o.shape[0] != i.shape[0] or o.shape[0] < 4 for o, i in zip(obj, img)):
        raise CalibrationError('every view needs the same number (>= 4) of board and image '
                               'points')
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, K, D, rvecs, tvecs = cv2.calibrateCamera(obj, img, tuple(int(v) for v in image_size),
                                                  None, None, flags=flags, criteria=criteria)
    return CameraCalibration(K=np.asarray(K, dtype=float), D=np.asarray(D, float).ravel()[:5],
                             rms=float(rms),
                             T_camera_board=[_to_transform(r, t) for r, t in zip(rvecs, tvecs)])


def estimate_board_pose(object_points, image_points, K, D):
    """Pose of a board from one view: ``(T_camera_board 4 x 4, rms reprojection px)``.

    object_points: M x 3 (metres, board frame); image_points: M x 2 pixels; M >= 4.
    solvePnP (iterative) refined by Levenberg-Marquardt.
    """
    obj = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(image_points, dtype=np.float64).reshape(-1, 2)
    if obj.shape[0] != img.shape[0] or obj.shape[0] < 4:
        raise CalibrationError('board pose needs >= 4 matching object and image points')
    K = np.asarray(K, dtype=float)
    D = np.asarray(D, dtype=float).ravel()
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, D, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError('solvePnP found no board pose')
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, D, rvec, tvec)
    projected = cv2.projectPoints(obj, rvec, tvec, K, D)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=1))))
    return _to_transform(rvec, tvec), rms


HAND_EYE_METHODS = {
    'TSAI': cv2.CALIB_HAND_EYE_TSAI, 'PARK': cv2.CALIB_HAND_EYE_PARK,
    'HORAUD': cv2.CALIB_HAND_EYE_HORAUD, 'ANDREFF': cv2.CALIB_HAND_EYE_ANDREFF,
    'DANIILIDIS': cv2.CALIB_HAND_EYE_DANIILIDIS,
}


@dataclass
class HandEyeResult:
    """Hand-eye calibration of every method.

    T_tool0_camera: dict method -> 4 x 4 (camera optical frame in tool0).
    spread_m: dict method -> RMS scatter (metres) of the board's probe points mapped into the
        arm's base through every pose (0 for perfect data): the self-consistency used to rank.
    best: the method with the smallest spread.
    """

    T_tool0_camera: dict
    spread_m: dict
    best: str


def _board_spread(T_base_tool0, T_camera_board, X, probe) -> float:
    mapped = np.array([transform_points(A @ X @ B, probe)
                       for A, B in zip(T_base_tool0, T_camera_board)])
    return float(np.sqrt(np.mean(np.sum((mapped - mapped.mean(axis=0)) ** 2, axis=2))))


def calibrate_hand_eye(T_base_tool0, T_camera_board, methods=None, probe=None) -> HandEyeResult:
    """Camera pose in tool0 from arm poses and board poses (cv2.calibrateHandEye).

    T_base_tool0: list of 4 x 4 arm poses (forward kinematics, base <- tool0).
    T_camera_board: list of 4 x 4 board poses seen at those arm poses (camera <- board).
    methods: names from HAND_EYE_METHODS (default all five).
    probe: K x 3 board-frame points (metres) whose scatter ranks the methods; default the
        board origin and points 0.1 m along its x and y axes.
    Needs >= 3 poses with rotations about non-parallel axes. Raises CalibrationError.
    """
    if len(T_base_tool0) != len(T_camera_board) or len(T_base_tool0) < 3:
        raise CalibrationError(f'hand-eye needs >= 3 matching poses, got {len(T_base_tool0)} '
                               f'arm and {len(T_camera_board)} board poses')
    A = [_rigid(T, 'T_base_tool0') for T in T_base_tool0]
    B = [_rigid(T, 'T_camera_board') for T in T_camera_board]
    names = list(HAND_EYE_METHODS) if methods is None else list(methods)
    unknown = [m for m in names if m not in HAND_EYE_METHODS]
    if unknown or not names:
        raise CalibrationError(f'unknown hand-eye methods {unknown}; '
                               f'known: {list(HAND_EYE_METHODS)}')
    probe = (np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]) if probe is None
             else np.asarray(probe, dtype=float).reshape(-1, 3))
    results, spread = {}, {}
    for name in names:
        R, t = cv2.calibrateHandEye([T[:3, :3] for T in A], [T[:3, 3] for T in A],
                                    [T[:3, :3] for T in B], [T[:3, 3] for T in B],
                                    method=HAND_EYE_METHODS[name])
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = R, np.asarray(t).ravel()
        if not np.all(np.isfinite(X)):
            continue
        results[name] = X
        spread[name] = _board_spread(A, B, X, probe)
    if not results:
        raise CalibrationError('every hand-eye method failed (degenerate motions?)')
    best = min(spread, key=spread.get)
    return HandEyeResult(T_tool0_camera=results, spread_m=spread, best=best)


def hand_eye_errors(estimated, truth):
    """Rotation (degrees) and translation (metres) difference of two 4 x 4 transforms."""
    E, T = np.asarray(estimated, dtype=float), np.asarray(truth, dtype=float)
    return rotation_angle_deg(E, T), float(np.linalg.norm(E[:3, 3] - T[:3, 3]))
