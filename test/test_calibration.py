"""Calibration file and calibration math on synthetic data with known answers."""
import cv2
import numpy as np
import pytest

from workpiece_grasp.core.calibration import (
    HAND_EYE_METHODS, Calibration, CalibrationError, board_points, calibrate_camera,
    calibrate_hand_eye, canonical_plane, estimate_board_pose, fit_light_plane,
    hand_eye_errors, load_calibration, nominal_light_planes, plane_errors, plane_of_board,
    save_calibration, stripe_points_on_board)
from workpiece_grasp.core.geometry import look_at_rotation, make_transform

K = np.array([[1400.0, 0.0, 639.5], [0.0, 1400.0, 511.5], [0.0, 0.0, 1.0]])
D = np.array([0.035, -0.02, 0.0004, -0.0003, 0.0])
PLANES = nominal_light_planes(0.10, 0.40, 9, np.radians(4.6))
BOARD = board_points(9, 6, 0.02)


def _rotation(rng, max_deg):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return cv2.Rodrigues(axis * np.radians(rng.uniform(-max_deg, max_deg)))[0]


def _board_views(rng, count):
    """Board poses in front of the camera (0.35 to 0.45 m, tilted up to 30 degrees)."""
    views = []
    centre = BOARD.mean(axis=0)
    for _ in range(count):
        R = _rotation(rng, 30.0)
        t = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03),
                      rng.uniform(0.35, 0.45)]) - R @ centre
        views.append(make_transform(R, t))
    return views


def _project(T, points, D_=D):
    rvec = cv2.Rodrigues(T[:3, :3])[0]
    return cv2.projectPoints(np.asarray(points, float), rvec, T[:3, 3], K, D_)[0].reshape(-1, 2)


def test_nominal_planes_follow_the_projector_model():
    assert PLANES.shape == (9, 4)
    np.testing.assert_allclose(np.linalg.norm(PLANES[:, :3], axis=1), 1.0)
    origin = np.array([0.10, 0.0, 0.0])
    np.testing.assert_allclose(PLANES[:, :3] @ origin, PLANES[:, 3], atol=1e-15)
    # The middle plane holds the projector axis, which crosses the camera's at 0.4 m.
    assert PLANES[4, :3] @ [0.0, 0.0, 0.4] == pytest.approx(PLANES[4, 3], abs=1e-12)
    assert abs(PLANES[4, 1]) < 1e-15 and np.all(PLANES[:, 1] == 0)
    # Left to right in the image: where each plane crosses the row y = 0 at z = 0.4.
    x = (PLANES[:, 3] - PLANES[:, 2] * 0.4) / PLANES[:, 0]
    assert np.all(np.diff(x) > 0.02)
    angles = np.degrees(np.arccos(np.sum(PLANES[1:, :3] * PLANES[:-1, :3], axis=1)))
    np.testing.assert_allclose(angles, 4.6, rtol=1e-9)


def test_plane_fit_recovers_a_known_plane_from_noisy_points():
    rng = np.random.default_rng(4)
    truth = PLANES[6]
    # Stripe points from 8 board poses: short lines at different heights, 0.1 mm noise.
    points = []
    for z in np.linspace(0.33, 0.47, 8):
        y = rng.uniform(-0.08, 0.08, 300)
        zz = z + 0.1 * y + rng.uniform(-0.002, 0.002, 300)
        x = (truth[3] - truth[1] * y - truth[2] * zz) / truth[0]
        points.append(np.column_stack([x, y, zz]))
    points = np.concatenate(points)
    exact = fit_light_plane(points)
    angle, offset = plane_errors(exact.plane, truth)
    assert angle < 1e-9 and offset < 1e-12 and exact.rms < 1e-12
    noisy = fit_light_plane(points + rng.normal(0, 1e-4, points.shape))
    angle, offset = plane_errors(noisy.plane, truth)
    assert angle < 0.02 and offset < 0.02e-3
    assert noisy.rms == pytest.approx(1e-4, rel=0.1) and noisy.count == points.shape[0]
    np.testing.assert_allclose(np.linalg.norm(noisy.plane[:3]), 1.0)
    assert noisy.plane[3] >= 0


def test_plane_fit_refuses_degenerate_points():
    with pytest.raises(ValueError, match='at least 3'):
        fit_light_plane(np.zeros((2, 3)))
    with pytest.raises(ValueError, match='collinear'):
        fit_light_plane(np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match='N x 3'):
        fit_light_plane(np.zeros((5, 2)))


def test_canonical_plane_and_errors_ignore_sign():
    p = np.array([0.0, 0.0, -2.0, -0.8])
    np.testing.assert_allclose(canonical_plane(p), [0.0, 0.0, 1.0, 0.4])
    assert plane_errors(-PLANES[3], PLANES[3]) == pytest.approx((0.0, 0.0), abs=1e-6)
    with pytest.raises(ValueError):
        canonical_plane([0.0, 0.0, 0.0, 1.0])


def test_stripe_points_on_a_board_come_back_exactly():
    T = _board_views(np.random.default_rng(2), 1)[0]
    local = np.column_stack([np.random.default_rng(3).uniform(0, 0.16, (50, 2)), np.zeros(50)])
    pixels = _project(T, local)
    points = stripe_points_on_board(pixels, K, D, T)
    np.testing.assert_allclose(points, local @ T[:3, :3].T + T[:3, 3], atol=1e-9)
    plane = plane_of_board(T)
    np.testing.assert_allclose(points @ plane[:3], plane[3], atol=1e-12)


def test_camera_calibration_and_board_pose_recover_the_truth():
    rng = np.random.default_rng(5)
    views = _board_views(rng, 12)
    pixels = [_project(T, BOARD) + rng.normal(0, 0.05, (len(BOARD), 2)) for T in views]
    cam = calibrate_camera([BOARD] * len(views), pixels, (1280, 1024))
    assert cam.rms < 0.08
    np.testing.assert_allclose(cam.K, K, atol=2.0)
    np.testing.assert_allclose(cam.D[:2], D[:2], atol=0.02)
    T, rms = estimate_board_pose(BOARD, _project(views[0], BOARD), K, D)
    np.testing.assert_allclose(T, views[0], atol=1e-8)
    assert rms < 1e-6
    with pytest.raises(CalibrationError, match='3 views'):
        calibrate_camera([BOARD], pixels[:1], (1280, 1024))


def _hand_eye_scene(rng, count, noise_deg=0.0, noise_m=0.0):
    X = make_transform(cv2.Rodrigues(np.array([0.012, -0.019, 0.007]))[0],
                       [-0.05, 0.0015, 0.11])
    T_base_board = make_transform(np.eye(3), [0.5, 0.1, 0.0])
    arms, boards = [], []
    for _ in range(count):
        eye = T_base_board[:3, 3] + [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                                     rng.uniform(0.35, 0.45)]
        R = look_at_rotation(T_base_board[:3, 3] - eye, [1.0, 0.0, 0.0]) @ _rotation(rng, 15)
        T_base_camera = make_transform(R, eye)
        arms.append(T_base_camera @ np.linalg.inv(X))
        B = np.linalg.inv(T_base_camera) @ T_base_board
        B = make_transform(_rotation(rng, noise_deg) @ B[:3, :3] if noise_deg else B[:3, :3],
                           B[:3, 3] + rng.normal(0, noise_m, 3))
        boards.append(B)
    return X, arms, boards


def test_hand_eye_every_method_and_the_best_one():
    X, arms, boards = _hand_eye_scene(np.random.default_rng(6), 15)
    result = calibrate_hand_eye(arms, boards)
    assert set(result.T_tool0_camera) == set(HAND_EYE_METHODS)
    for name, T in result.T_tool0_camera.items():
        deg, m = hand_eye_errors(T, X)
        assert deg < 1e-4 and m < 1e-6, name
    X, arms, boards = _hand_eye_scene(np.random.default_rng(7), 20, 0.02, 0.2e-3)
    noisy = calibrate_hand_eye(arms, boards)
    deg, m = hand_eye_errors(noisy.T_tool0_camera[noisy.best], X)
    assert deg < 0.1 and m < 2e-3
    assert noisy.spread_m[noisy.best] == min(noisy.spread_m.values()) > 0


def test_hand_eye_refuses_bad_input():
    X, arms, boards = _hand_eye_scene(np.random.default_rng(8), 5)
    with pytest.raises(CalibrationError, match='>= 3'):
        calibrate_hand_eye(arms[:2], boards[:2])
    with pytest.raises(CalibrationError, match='unknown'):
        calibrate_hand_eye(arms, boards, methods=['NOPE'])
    bad = [a.copy() for a in arms]
    bad[0][:3, :3] *= 2
    with pytest.raises(CalibrationError, match='rigid'):
        calibrate_hand_eye(bad, boards)


def _calibration():
    return Calibration(1280, 1024, K, D, PLANES, make_transform(np.eye(3), [0.0, 0.0, 0.1]))


def test_calibration_file_round_trip(tmp_path):
    path = tmp_path / 'cal.yaml'
    save_calibration(_calibration(), path, extra={'errors': {'rms_px': 0.05}})
    cal = load_calibration(path)
    assert (cal.width, cal.height) == (1280, 1024)
    np.testing.assert_array_equal(cal.K, K)
    np.testing.assert_array_equal(cal.D, D)
    np.testing.assert_allclose(cal.light_planes, PLANES, atol=1e-15)
    assert cal.T_tool0_camera[2, 3] == 0.1
    assert 'errors' in path.read_text()


@pytest.mark.parametrize('edit, match', [
    (lambda d: d['projector'].update(light_planes=[[0.5, 0.0, 0.0, 0.1]]), 'unit normal'),
    (lambda d: d['projector'].update(light_planes=[]), 'non-empty'),
    (lambda d: d['camera'].update(K=[0.0] * 9), 'fx, fy'),
    (lambda d: d['camera'].update(D=[0.1, 0.2]), '5 finite'),
    (lambda d: d['camera'].update(width=0), 'not positive'),
    (lambda d: d['hand_eye'].update(T_tool0_camera=[2.0] + [0.0] * 15), 'rigid'),
    (lambda d: d.pop('hand_eye'), 'lacks'),
])
def test_broken_calibration_files_are_refused(tmp_path, edit, match):
    import yaml
    path = tmp_path / 'cal.yaml'
    save_calibration(_calibration(), path)
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(CalibrationError, match=match):
        load_calibration(path)


def test_unreadable_calibration_files_are_refused(tmp_path):
    with pytest.raises(CalibrationError, match='cannot read'):
        load_calibration(tmp_path / 'missing.yaml')
    (tmp_path / 'bad.yaml').write_text('camera: [unclosed')
    with pytest.raises(CalibrationError, match='not YAML'):
        load_calibration(tmp_path / 'bad.yaml')
