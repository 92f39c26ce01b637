"""`workpiece-grasp calibrate`: the sim's board, corner detection and order, and a small
calibration run in the sim judged against the sim's truth (full scale: the benchmark)."""
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from workpiece_grasp.core.calibration import load_calibration
from workpiece_grasp.core.geometry import make_transform, transform_points
from workpiece_grasp_sim import calibrate
from workpiece_grasp_sim.board import Board, face_up, order_corners

K = np.array([[700.0, 0.0, 319.5], [0.0, 700.0, 255.5], [0.0, 0.0, 1.0]])


def _draw(board: Board, T_camera_board, size=(640, 512), supersample=8):
    """A synthetic, anti-aliased image of the board (pinhole K, no distortion): tiles drawn
    at ``supersample`` times the size and averaged down."""
    w, h = size
    img = np.full((h * supersample, w * supersample), 200, np.uint8)
    s = board.square
    for i in range(board.tiles_x):
        for j in range(board.tiles_y):
            if (i + j) % 2:
                continue
            quad = np.array([[i - 1, j - 1, 0], [i, j - 1, 0], [i, j, 0], [i - 1, j, 0]]) * s
            pc = transform_points(T_camera_board, quad)
            uv = pc[:, :2] / pc[:, 2:] * K[0, 0] + K[:2, 2]
            uv = (uv + 0.5) * supersample - 0.5
            cv2.fillPoly(img, [np.round(uv * 16).astype(np.int32)], 20, cv2.LINE_8, 4)
    small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return np.repeat(small[..., None], 3, axis=2)


def _truth(board, T_camera_board):
    pc = transform_points(T_camera_board, board.corners())
    return pc[:, :2] / pc[:, 2:] * K[0, 0] + K[:2, 2]


@pytest.mark.parametrize('yaw', [0.3, 0.3 + np.pi])
def test_corners_come_back_in_the_board_order(yaw):
    board = Board()
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centre = board.outline(margin=0.0).mean(axis=0)
    T = make_transform(R, [0.0, 0.0, 0.45] - R @ centre)
    found = calibrate.detect_corners(_draw(board, T), board)
    assert found is not None
    err = np.linalg.norm(found - _truth(board, T), axis=1)
    assert err.max() < 0.25


def test_mirrored_and_reversed_detections_are_reordered():
    board = Board()
    T = make_transform(np.eye(3), [-0.1, -0.07, 0.45])
    img = _draw(board, T)
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    truth = _truth(board, T)
    cols, rows = board.pattern_size
    grid = truth.reshape(rows, cols, 2)
    for scrambled in (grid[::-1, ::-1], grid[:, ::-1], grid[::-1, :]):
        ordered = order_corners(scrambled.reshape(-1, 2), grey, board)
        np.testing.assert_allclose(ordered, truth)


def test_board_geometry():
    board = Board()
    assert board.pattern_size == (11, 8)
    corners = board.corners()
    assert corners.shape == (88, 3) and np.all(corners[:, 2] == 0)
    outline = board.outline()
    assert outline[0, 0] == pytest.approx(-board.square - board.margin)
    # Face up: z into the plate is world -z, the board's first corner where asked.
    T = face_up([0.4, 0.3, 0.01], 0.2)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.4, 0.3, 0.01])
    with pytest.raises(ValueError, match='odd'):
        Board(tiles_x=10, tiles_y=8)
    with pytest.raises(ValueError, match='> 0'):
        Board(square=0.0)


def test_edges_along_the_pixel_axes_or_simple_slopes_are_avoided():
    def square(deg):
        a = np.radians(deg)
        d = np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) @ np.array(
            [[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]) * 100
        return d + 300
    assert not calibrate._edges_dither(square(0.0))
    assert not calibrate._edges_dither(square(44.0))
    assert not calibrate._edges_dither(square(26.5))
    assert calibrate._edges_dither(square(35.0))
    assert calibrate._edges_dither(square(11.0))


def test_small_calibration_in_the_sim_is_close_to_the_truth(tmp_path, capsys):
    out = tmp_path / 'cal.yaml'
    args = SimpleNamespace(out=str(out), views=16, seed=1, width=640, height=512)
    assert calibrate.run(args) == 0
    text = capsys.readouterr().out
    assert '[16/16]' in text and '<- best' in text and 'errors against the sim truth' in text
    cal = load_calibration(out)
    assert (cal.width, cal.height) == (640, 512) and cal.light_planes.shape == (9, 4)
    import yaml
    extra = yaml.safe_load(out.read_text())
    errors = extra['errors_against_sim_truth']
    # Half resolution and 16 views (measured: 0.155 px, 0.12 deg, 0.42 mm, 0.047 deg and
    # 1.3 mm) are far looser than the full-scale targets the benchmark checks; these bounds
    # catch a wrong stripe identification, corner order or hand-eye convention (degrees and
    # centimetres off) without flaking on the small run's noise.
    assert errors['rms_px'] < 0.25
    assert max(errors['plane_angle_deg']) < 0.3
    assert max(errors['plane_offset_mm']) < 1.0
    assert errors['hand_eye_deg'] < 0.2 and errors['hand_eye_mm'] < 3.0
    assert extra['hand_eye_method'] in extra['hand_eye_methods']
    assert extra['made_by'].startswith('workpiece-grasp calibrate')


def test_too_few_views_is_refused(capsys):
    args = SimpleNamespace(out='unused.yaml', views=2, seed=0, width=640, height=512)
    assert calibrate.run(args) == 2
    assert 'at least 5' in capsys.readouterr().err
