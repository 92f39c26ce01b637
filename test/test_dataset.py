"""`workpiece-grasp sim-dataset`: files in DESIGN.md's scene format, consistent with each other."""
import json

import cv2
import numpy as np
import yaml

from workpiece_grasp.cli import main


def test_sim_dataset_writes_three_consistent_scenes(tmp_path, capsys):
    out = tmp_path / 'ds'
    assert main(['sim-dataset', '--out', str(out), '--count', '3', '--seed', '4',
                 '--width', '320', '--height', '256']) == 0
    printed = capsys.readouterr().out
    assert '[3/3]' in printed  # progress is shown
    cal = yaml.safe_load((out / 'calibration_truth.yaml').read_text())
    assert len(cal['camera']['K']) == 9 and len(cal['hand_eye']['T_tool0_camera']) == 16
    assert len(cal['projector']['light_planes']) == 9
    names = sorted(p.name[:-len('_scene.json')] for p in out.glob('*_scene.json'))
    assert len(names) == 3
    for name in names:
        image = cv2.imread(str(out / f'{name}.png'))
        stripes = cv2.imread(str(out / f'{name}_stripes.png'))
        mask = cv2.imread(str(out / f'{name}_mask.png'), cv2.IMREAD_UNCHANGED)
        depth = np.load(out / f'{name}_depth.npy')
        assert image.shape == stripes.shape == (256, 320, 3)
        assert mask.shape == depth.shape == (256, 320) and depth.dtype == np.float32
        assert set(np.unique(mask)) <= {0, 128, 255} and (mask == 255).sum() > 100
        polygon = np.asarray(json.loads((out / f'{name}.json').read_text())['polygon'])
        assert polygon.shape[0] >= 3 and polygon.shape[1] == 2
        # The polygon encloses the whole target.
        inside = np.zeros_like(mask)
        cv2.fillPoly(inside, [np.round(polygon).astype(np.int32)], 1)
        assert inside[mask == 255].all()
        scene = json.loads((out / f'{name}_scene.json').read_text())
        T_cam = np.asarray(scene['T_world_camera']).reshape(4, 4)
        T_tool = np.asarray(scene['T_world_tool0']).reshape(4, 4)
        T_tc = np.asarray(cal['hand_eye']['T_tool0_camera']).reshape(4, 4)
        assert np.allclose(T_tool @ T_tc, T_cam, atol=1e-9)
        assert len(scene['joint_positions']) == 6
        target = scene['target']
        assert target['planes'] and target['mass'] > 0 and len(target['com']) == 3
        # The target's depth puts its pixels on one of its true planes (or its edge walls).
        K = np.asarray(cal['camera']['K']).reshape(3, 3)
        D = np.asarray(cal['camera']['D'])
        vs, us = np.nonzero(cv2.erode((mask == 255).astype(np.uint8), np.ones((3, 3))))
        xy = cv2.undistortPoints(np.column_stack([us, vs]).astype(np.float64)[:, None], K, D,
                                 None, None, None,
                                 (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
        rays = np.column_stack([xy.reshape(-1, 2), np.ones(len(us))])
        pts = rays * depth[vs, us][:, None] @ T_cam[:3, :3].T + T_cam[:3, 3]
        dist = np.min([np.abs(pts @ np.asarray(p['normal']) - p['offset'])
                       for p in target['planes']], axis=0)
        assert np.percentile(dist, 95) < 1e-4
