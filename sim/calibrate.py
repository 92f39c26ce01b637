"""`workpiece-grasp calibrate`: camera, light planes and hand-eye of the sensor head, in the sim.

The carry arm visits ``--views`` poses looking at a checkerboard (``board.py``) lying on the
table; at each it takes an ambient frame (projector off) and a stripe frame (projector on).

1. **Camera**: inner corners found in every ambient frame (cv2.findChessboardCorners on a
   half-size copy, cv2.cornerSubPix at full size), then cv2.calibrateCamera (k3 fixed at 0).
2. **Light planes** (METHOD.md eq. 12, 13): in each stripe frame the stripes on the board
   (``core.stripes.extract_stripes`` inside the board's outline, projected with its pose) are
   intersected with the board's plane; each segment is given the light plane of the
   projector's design model (``nominal_light_planes``) that its points lie closest to; every
   plane is then fitted by least squares over all of its points from all views, dropping
   points beyond 3 RMS and refitting once **(ours)**.
3. **Hand-eye**: the arm's FK (Pinocchio) of the joints read at each view and the board poses
   from step 1 go to every method of cv2.calibrateHandEye; the one whose board poses in the
   arm's base agree best is taken (``core.calibration.calibrate_hand_eye``).

It writes the calibration file of DESIGN.md, with an ``errors`` block against the sim's true
calibration (``dataset.truth_calibration``), which it also prints.

Calibration light **(ours)**: the shop lamp and ceiling glare are switched off for the run
and the cell is lit evenly (a diffuse calibration light), because a cast shadow's edge across
a corner pulls cv2.cornerSubPix off by pixels. View planning uses the carry arm's CAD
mount of the camera (``NOMINAL_T_TOOL0_CAMERA``), never the sim's true one.
"""
from dataclasses import dataclass
import sys
import time

import cv2
import numpy as np

from workpiece_grasp.core.calibration import (
    Calibration, CalibrationError, calibrate_camera, calibrate_hand_eye, fit_light_plane,
    hand_eye_errors, nominal_light_planes, plane_errors, save_calibration,
    stripe_points_on_board)
from workpiece_grasp.core.geometry import look_at_rotation, make_transform, transform_points
from workpiece_grasp.core.kinematics import IKError
from workpiece_grasp.core.stripes import StripeOptions, extract_stripes

from .board import BOARD_MATERIAL, Board, face_up, order_corners

__all__ = ['add_arguments', 'run', 'CalibrationRun', 'calibrate_in_sim', 'detect_corners',
           'NOMINAL_T_TOOL0_CAMERA']

# The camera mount of the carry arm's drawing: 5 cm behind tool0, 11 cm along it, looking
# along tool0's z. Only used to plan the views; calibration finds the true one.
NOMINAL_T_TOOL0_CAMERA = make_transform(np.eye(3), [-0.05, 0.0, 0.11])
# Where the board lies: its first inner corner on the table in the carry arm's reach.
BOARD_POSITION = (0.40, 0.36)
BOARD_YAW = 0.35
# View poses: camera distance to the board's centre (m), tilt from the vertical (deg), roll
# about the optical axis (deg).
DISTANCE_RANGE = (0.33, 0.50)
MAX_TILT_DEG = 32.0
MAX_ROLL_DEG = 50.0
# Largest shift of the aim point from the board's centre along the image rows (m).
AIM_OFFSET_M = 0.035
# Edge angles that alias badly (see _edges_dither), degrees.
EDGE_AXIS_DEG = 9.0
EDGE_SLOPE_DEG = 2.5
# A plane's stripe point is an outlier beyond this many RMS of its first fit.
OUTLIER_RMS = 3.0
# A segment belongs to the nominal plane nearest its points if within this distance (m).
IDENTIFY_M = 0.006
# Stripe search keeps this far inside the board's outline (m): its edges cut the stripes.
EDGE_INSET_M = 0.006
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-5)


def add_arguments(parser) -> None:
    """Command-line options of `workpiece-grasp calibrate`."""
    parser.add_argument('--out', required=True, help='calibration file to write (YAML)')
    parser.add_argument('--views', type=int, default=30,
                        help='carry-arm poses looking at the board (default 30)')
    parser.add_argument('--seed', type=int, default=0, help='seed of view poses and noise')
    parser.add_argument('--width', type=int, default=None, help='image width (default 1280)')
    parser.add_argument('--height', type=int, default=None, help='image height (default 1024)')


@dataclass
class CalibrationRun:
    """What a calibration run found: the calibration, the truth it is judged against, the
    errors (a dict, see ``calibration_errors``), the hand-eye comparison (method -> spread m
    and errors), the views used and rejected, and the seconds it took."""

    calibration: Calibration
    truth: Calibration
    errors: dict
    hand_eye: dict
    best_method: str
    views: int
    rejected: int
    seconds: float


def _calibration_light(lighting):
    """The sim's lighting with the lamp and the glare fixtures off and an even ambient."""
    lighting.lamp_intensity = 0.0
    lighting.ambient = 0.6
    lighting.panels = np.zeros((0, 6))
    lighting.vignetting = 0.3
    return lighting


def detect_corners(image, board: Board, window=0.36):
    """Inner corners of ``board`` in an RGB image (H x W x 3 uint8), in the board frame's
    order: N x 2 float64 pixels, or None if the whole board is not found. ``window``: the
    half size of cv2.cornerSubPix's window as a share of the corner spacing in the image;
    long windows average the renderer's staircase edges, but they must not reach the next
    grid line (whose edges do not run through the corner)."""
    grey = cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2GRAY)
    scale = 2 if grey.shape[1] > 800 else 1
    small = cv2.resize(grey, None, fx=1 / scale, fy=1 / scale, interpolation=cv2.INTER_AREA)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(small, board.pattern_size, flags=flags)
    if not found:
        return None
    corners = ((corners + 0.5) * scale - 0.5).astype(np.float32)
    spacing = np.median(np.linalg.norm(np.diff(corners.reshape(-1, 2), axis=0), axis=1))
    half = max(3, int(window * spacing))
    corners = cv2.cornerSubPix(grey, corners, (half, half), (-1, -1), _SUBPIX_CRITERIA)
    return order_corners(corners, grey, board)


def _view_poses(sim, board: Board, T_world_board, count, rng):
    """Up to ``count`` carry-arm joint vectors (6,) from which all tiles are in view,
    planned with the nominal mount and the lens's nominal pinhole (its datasheet focal
    length, no distortion), each with the camera's distance to the board's centre (m)."""
    model = sim.camera_model
    kin = sim.cell.kinematics['carry_arm']
    seed_q = np.asarray(sim.cell.cfg['carry_arm']['home'], float)
    tiles = transform_points(T_world_board, board.outline(margin=0.0))
    centre = tiles.mean(axis=0)
    margin = 0.04 * model.width
    poses = []
    for _ in range(count * 60):
        if len(poses) == count:
            break
        dist = rng.uniform(*DISTANCE_RANGE)
        tilt, azimuth = np.radians(rng.uniform(0, MAX_TILT_DEG)), rng.uniform(-np.pi, np.pi)
        direction = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth),
                              -np.cos(tilt)])
        roll = np.radians(rng.uniform(-MAX_ROLL_DEG, MAX_ROLL_DEG))
        R = look_at_rotation(direction, [np.cos(roll), np.sin(roll), 0.0])
        # Off-centre aims (along the image rows) bring the outer light planes onto the board.
        aim = centre + R[:, 0] * rng.uniform(-AIM_OFFSET_M, AIM_OFFSET_M)
        T_world_camera = make_transform(R, aim - dist * direction)
        pc = transform_points(np.linalg.inv(T_world_camera), tiles)
        uv = pc[:, :2] / pc[:, 2:] * [model.fx, model.fy] + [model.cx, model.cy]
        inside = (uv > margin) & (uv < np.array([model.width, model.height]) - margin)
        if not inside.all() or not _edges_dither(uv):
            continue
        try:
            q = kin.ik(T_world_camera @ np.linalg.inv(NOMINAL_T_TOOL0_CAMERA), seed_q).q
        except IKError:
            continue
        poses.append((q, dist))
    return poses


def _edges_dither(uv) -> bool:
    """Whether the tiles' edges (from the image of the tile outline ``uv``, 4 x 2) run at
    angles that the renderer's aliased edges average well over: not within 9 degrees of the
    pixel axes or of 45 degrees, nor within 2.5 of the slopes 1/2 and 1/3 **(ours)**; there
    a staircase edge repeats with a short period and its sub-pixel position is lost."""
    for a, b in ((uv[0], uv[1]), (uv[1], uv[2])):
        angle = np.degrees(np.arctan2(b[1] - a[1], b[0] - a[0])) % 45.0
        folded = min(angle, 45.0 - angle)
        if folded < EDGE_AXIS_DEG or abs(folded - np.degrees(np.arctan(1 / 3))) < EDGE_SLOPE_DEG:
            return False
    return True


def _board_mask(board: Board, T_camera_board, K, D, shape) -> np.ndarray:
    """H x W bool: the board's outline, ``EDGE_INSET_M`` inside its edges, in the image."""
    inset = np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]]) * EDGE_INSET_M
    outline = board.outline() + inset
    rvec = cv2.Rodrigues(T_camera_board[:3, :3])[0]
    uv = cv2.projectPoints(outline, rvec, T_camera_board[:3, 3], K, D)[0].reshape(-1, 2)
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(uv * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    return mask.astype(bool)


def _stripe_points(stripes, ambient, board, T_camera_board, K, D, nominal, options):
    """Stripe points on the board in one view, by plane: a list of P arrays (M x 3, m,
    camera frame)."""
    mask = _board_mask(board, T_camera_board, K, D, ambient.shape[:2])
    peaks = extract_stripes(stripes, ambient, mask, options)
    points = stripe_points_on_board(peaks.pixels, K, D, T_camera_board)
    by_plane = [[] for _ in nominal]
    for s in range(peaks.segment_count):
        seg = points[peaks.segment == s]
        seg = seg[np.all(np.isfinite(seg), axis=1)]
        if seg.shape[0] == 0:
            continue
        dist = np.median(np.abs(seg @ nominal[:, :3].T - nominal[:, 3]), axis=0)
        best = int(np.argmin(dist))
        if dist[best] <= IDENTIFY_M:
            by_plane[best].append(seg)
    return [np.concatenate(p) if p else np.empty((0, 3)) for p in by_plane]


def _fit_plane_robust(points):
    """Least-squares plane, refitted once without the points beyond OUTLIER_RMS RMS."""
    fit = fit_light_plane(points)
    residual = np.abs(points @ fit.plane[:3] - fit.plane[3])
    return fit_light_plane(points[residual <= OUTLIER_RMS * fit.rms])


def calibration_errors(calibration: Calibration, truth: Calibration, rms_px: float) -> dict:
    """Errors of a calibration against the truth: ``rms_px`` (reprojection RMS of
    calibrateCamera), ``K_abs_max`` (largest entry difference, px), ``plane_angle_deg`` and
    ``plane_offset_mm`` (per light plane), ``hand_eye_deg``, ``hand_eye_mm``."""
    planes = [plane_errors(e, t) for e, t in zip(calibration.light_planes, truth.light_planes)]
    deg, m = hand_eye_errors(calibration.T_tool0_camera, truth.T_tool0_camera)
    return {'rms_px': float(rms_px),
            'K_abs_max': float(np.abs(calibration.K - truth.K).max()),
            'D_abs_max': float(np.abs(calibration.D - truth.D).max()),
            'plane_angle_deg': [float(a) for a, _ in planes],
            'plane_offset_mm': [float(o) * 1e3 for _, o in planes],
            'hand_eye_deg': float(deg), 'hand_eye_mm': float(m) * 1e3}


def calibrate_in_sim(views=30, seed=0, width=None, height=None, log=print) -> CalibrationRun:
    """Run the whole calibration in a new SimCell (see the module docstring); ``log`` gets
    one line per view and per stage. Raises CalibrationError when too few views work."""
    from .dataset import truth_calibration
    from .scene import SimCell
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    sim = SimCell(seed=seed, width=width, height=height)
    try:
        _calibration_light(sim.lighting)
        board = Board()
        T_world_board = face_up([*BOARD_POSITION, board.thickness + board.tile_height],
                                BOARD_YAW)
        for body in board.spawn(sim.cell.client, T_world_board):
            sim.materials[body] = BOARD_MATERIAL
        kin = sim.cell.kinematics['carry_arm']
        poses = _view_poses(sim, board, T_world_board, views, rng)
        corners, arm, frames = [], [], []
        for k, (q, dist) in enumerate(poses):
            sim.cell.set_joints('carry_arm', q)
            ambient = sim.capture(rng, projector_on=False)
            stripes = sim.capture(rng, projector_on=True)
            found = detect_corners(ambient.image, board)
            status = 'board found' if found is not None else 'board NOT found, view dropped'
            log(f'[{k + 1}/{len(poses)}] view at {dist:.3f} m: {status} '
                f'({time.perf_counter() - t0:.0f} s)')
            if found is None:
                continue
            corners.append(found)
            arm.append(kin.fk(sim.cell.joints('carry_arm')))
            frames.append((stripes.image, ambient.image))
        if len(corners) < 5:
            raise CalibrationError(f'only {len(corners)} views saw the board (need >= 5)')
        model = sim.camera_model
        camera = calibrate_camera([board.corners()] * len(corners), corners,
                                  (model.width, model.height))
        log(f'camera: reprojection RMS {camera.rms:.4f} px over {len(corners)} views')
        proj = sim.cell.cfg['carry_arm']['projector']
        nominal = nominal_light_planes(proj['baseline'], proj['converge_distance'],
                                       proj['planes'], np.radians(proj['spacing_deg']))
        options = StripeOptions(colour=tuple(proj['colour']))
        per_plane = [[] for _ in nominal]
        for (stripe_img, ambient_img), T_cb in zip(frames, camera.T_camera_board):
            found = _stripe_points(stripe_img, ambient_img, board, T_cb, camera.K, camera.D,
                                   nominal, options)
            for i, pts in enumerate(found):
                per_plane[i].append(pts)
        planes = []
        for i, chunks in enumerate(per_plane):
            pts = np.concatenate(chunks)
            seen = sum(c.shape[0] > 0 for c in chunks)
            if seen < 2 or pts.shape[0] < 100:
                raise CalibrationError(f'light plane {i}: {pts.shape[0]} stripe points in '
                                       f'{seen} views (need >= 100 in >= 2; more --views)')
            fit = _fit_plane_robust(pts)
            depth = pts[:, 2]
            log(f'light plane {i}: {fit.count} points from '
                f'{seen} views, depth {depth.min():.3f} to '
                f'{depth.max():.3f} m, fit RMS {fit.rms * 1e6:.1f} um')
            planes.append(fit.plane)
        hand_eye = calibrate_hand_eye(arm, camera.T_camera_board)
        calibration = Calibration(model.width, model.height, camera.K, camera.D,
                                  np.array(planes), hand_eye.T_tool0_camera[hand_eye.best])
        truth = truth_calibration(sim)
        comparison = {}
        for name, X in hand_eye.T_tool0_camera.items():
            deg, m = hand_eye_errors(X, truth.T_tool0_camera)
            comparison[name] = {'spread_mm': hand_eye.spread_m[name] * 1e3, 'deg': deg,
                                'mm': m * 1e3}
        return CalibrationRun(calibration, truth,
                              calibration_errors(calibration, truth, camera.rms), comparison,
                              hand_eye.best, len(corners), len(poses) - len(corners),
                              time.perf_counter() - t0)
    finally:
        sim.close()


def run(args) -> int:
    """Calibrate in the sim, write ``--out`` and print the errors against the sim's truth."""
    if args.views < 5:
        print('calibrate: --views must be at least 5', file=sys.stderr)
        return 2
    try:
        result = calibrate_in_sim(args.views, args.seed, args.width, args.height,
                                  log=lambda line: print(line, flush=True))
    except CalibrationError as exc:
        print(f'calibrate: {exc}', file=sys.stderr)
        return 1
    print(f'{"hand-eye":10s} {"spread mm":>9s} {"deg":>7s} {"mm":>7s}')
    for name, row in result.hand_eye.items():
        mark = '  <- best' if name == result.best_method else ''
        print(f'{name:10s} {row["spread_mm"]:9.4f} {row["deg"]:7.4f} {row["mm"]:7.4f}{mark}')
    e = result.errors
    print(f'errors against the sim truth: reprojection RMS {e["rms_px"]:.4f} px; light planes '
          f'max {max(e["plane_angle_deg"]):.4f} deg, {max(e["plane_offset_mm"]):.4f} mm; '
          f'hand-eye ({result.best_method}) {e["hand_eye_deg"]:.4f} deg, '
          f'{e["hand_eye_mm"]:.4f} mm; K max {e["K_abs_max"]:.3f} px')
    made = (f'workpiece-grasp calibrate --views {args.views} --seed {args.seed}'
            + (f' --width {args.width}' if args.width else '')
            + (f' --height {args.height}' if args.height else ''))
    save_calibration(result.calibration, args.out, extra={
        'made_by': made, 'hand_eye_method': result.best_method, 'views': result.views,
        'errors_against_sim_truth': e, 'hand_eye_methods': result.hand_eye})
    print(f'wrote {args.out} ({result.views} views, {result.rejected} dropped, '
          f'{result.seconds:.0f} s)')
    return 0
