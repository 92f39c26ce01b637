"""`workpiece-grasp cloud` on a synthetic glaring scene, with and without the exposure
bracket's short pair beside it (NAME_stripes_short.png, NAME_ambient_short.png)."""
import json

import cv2
import numpy as np

from test_stripes import D, GLARE, K, PLANES, render_scene

from workpiece_grasp.cli import main
from workpiece_grasp.core.calibration import Calibration, save_calibration
from workpiece_grasp.core.ply import read_ply


def _write(folder, long_, short=None):
    folder.mkdir()
    name = folder / 'scene'
    for suffix, image in (('.png', long_.ambient), ('_stripes.png', long_.stripes)) + (
            (('_stripes_short.png', short.stripes), ('_ambient_short.png', short.ambient))
            if short is not None else ()):
        cv2.imwrite(f'{name}{suffix}', image[..., ::-1])
    cv2.imwrite(f'{name}_mask.png', long_.mask)
    (folder / 'scene_scene.json').write_text(json.dumps(
        {'T_world_camera': np.eye(4).ravel().tolist()}))
    return name


def test_cloud_command_with_and_without_the_short_pair(tmp_path, capsys):
    long_ = render_scene(seed=11, **GLARE)
    short = render_scene(seed=12, exposure=0.25, **GLARE)
    cal = tmp_path / 'cal.yaml'
    save_calibration(Calibration(640, 512, K, D, PLANES), cal)
    counts = {}
    for label, pair in (('alone', None), ('bracket', short)):
        name = _write(tmp_path / label, long_, pair)
        out = tmp_path / f'{label}.ply'
        assert main(['cloud', str(name), '--calibration', str(cal), '--mask',
                     f'{name}_mask.png', '--out', str(out)]) == 0
        printed = capsys.readouterr().out
        assert ('from the short exposure' in printed) == (pair is not None), printed
        points, props = read_ply(out)
        assert np.sqrt(np.mean((points[:, 2] - 0.40) ** 2)) < 0.3e-3
        counts[label] = len(points)
    assert counts['bracket'] > 1.4 * counts['alone']
    # One file of the pair alone is an error, not a silent half.
    (tmp_path / 'bracket' / 'scene_ambient_short.png').unlink()
    name = tmp_path / 'bracket' / 'scene'
    assert main(['cloud', str(name), '--calibration', str(cal), '--mask',
                 f'{name}_mask.png', '--out', str(tmp_path / 'x.ply')]) == 1
    assert 'scene_ambient_short.png is missing' in capsys.readouterr().err
