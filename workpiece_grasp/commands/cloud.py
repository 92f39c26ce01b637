"""`workpiece-grasp cloud SCENE --calibration CAL.yaml --mask MASK.png --out OUT.ply`.

``SCENE`` is a path prefix ``DIR/NAME`` of files in the scene format (DESIGN.md):
``NAME_stripes.png`` (projector on), ``NAME.png`` or ``NAME.jpg`` (ambient, projector off)
and ``NAME_scene.json`` (``T_world_camera``); optionally an exposure bracket's short pair,
``NAME_stripes_short.png`` and ``NAME_ambient_short.png`` (both or neither), merged where the
normal exposure saturates. Runs the same stripe extraction, identification and
triangulation as cloud_node and writes the target's cloud in `world` as PLY with float x,
y, z and an int ``stripe`` property. Exit status 1 when an input is unusable or no stripe
is found (nothing is written then).
"""
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from workpiece_grasp.core.calibration import CalibrationError, load_calibration
from workpiece_grasp.core.ply import write_ply
from workpiece_grasp.core.stripes import StripeOptions, stripe_cloud

__all__ = ['add_arguments', 'run', 'read_scene', 'read_short_pair']


def add_arguments(parser):
    """Arguments of the sub-command."""
    parser.add_argument('scene', metavar='SCENE', help='scene path prefix DIR/NAME')
    parser.add_argument('--calibration', required=True, metavar='CAL.yaml',
                        help='calibration file (DESIGN.md format)')
    parser.add_argument('--mask', required=True, metavar='MASK.png',
                        help='target mask (pixels > 127 are the target)')
    parser.add_argument('--out', required=True, metavar='OUT.ply', help='cloud to write')
    parser.add_argument('--config', metavar='YAML',
                        help="tuning in cloud_node's format (config/cloud.yaml)")
    parser.add_argument('--working-distance', type=float, metavar='M',
                        help='expected depth of the target, m (overrides --config)')


def _read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f'cannot read image {path}')
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_scene(prefix):
    """``(stripes RGB, ambient RGB, T_world_camera 4 x 4)`` of a scene prefix DIR/NAME.
    Raises ValueError naming the file that is missing or malformed."""
    prefix = Path(prefix)
    stripes = _read_rgb(prefix.with_name(prefix.name + '_stripes.png'))
    ambient_path = next((prefix.with_name(prefix.name + ext) for ext in ('.png', '.jpg')
                         if prefix.with_name(prefix.name + ext).exists()), None)
    if ambient_path is None:
        raise ValueError(f'no ambient image {prefix}.png or {prefix}.jpg')
    scene_path = prefix.with_name(prefix.name + '_scene.json')
    try:
        T = np.asarray(json.loads(scene_path.read_text())['T_world_camera'], dtype=float)
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f'{scene_path}: no T_world_camera ({exc})') from exc
    if T.size != 16:
        raise ValueError(f'{scene_path}: T_world_camera must have 16 numbers')
    return stripes, _read_rgb(ambient_path), T.reshape(4, 4)


def read_short_pair(prefix):
    """``(stripes_short RGB, ambient_short RGB)`` of a scene prefix DIR/NAME, or None when it
    has no short pair. Raises ValueError when only one of the two files is there or one
    cannot be read."""
    prefix = Path(prefix)
    paths = [prefix.with_name(prefix.name + f'_{kind}_short.png') for kind in ('stripes',
                                                                               'ambient')]
    present = [p.exists() for p in paths]
    if not any(present):
        return None
    if not all(present):
        raise ValueError(f'{paths[present.index(False)]} is missing: a short exposure needs '
                         'both its stripe and its ambient frame')
    return tuple(_read_rgb(p) for p in paths)


def _options(args) -> StripeOptions:
    values = {}
    if args.config:
        data = yaml.safe_load(Path(args.config).read_text()) or {}
        values = data.get('cloud_node', {}).get('ros__parameters', data)
    if args.working_distance is not None:
        values['working_distance'] = args.working_distance
    return StripeOptions.from_mapping(values)


def run(args) -> int:
    """Run the sub-command; 0 on success."""
    try:
        cal = load_calibration(args.calibration)
        stripes, ambient, T_world_camera = read_scene(args.scene)
        short = read_short_pair(args.scene)
        mask = cv2.imread(args.mask, cv2.IMREAD_GRAYSCALE)
        if mask is None:
            raise ValueError(f'cannot read mask {args.mask}')
        if stripes.shape[:2] != (cal.height, cal.width):
            raise ValueError(f'image of {stripes.shape[1]} x {stripes.shape[0]} but calibration '
                             f'of {cal.width} x {cal.height}')
        options = _options(args)
        t0 = time.perf_counter()
        result = stripe_cloud(stripes, ambient, mask > 127, cal.K, cal.D, cal.light_planes,
                              T_world_camera, options, short)
        seconds = time.perf_counter() - t0
    except (CalibrationError, ValueError, OSError) as exc:
        print(f'cloud: {exc}', file=sys.stderr)
        return 1
    line = (f'cloud: {result.mask_pixels} px -> {result.stripe.size} pts, {result.stripes} '
            f'stripes, {result.segments} segments, reference depth '
            f'{result.reference_depth:.3f} m, {seconds * 1e3:.0f} ms')
    if short is not None:
        line += f', {result.short_samples} mask samples from the short exposure'

    if result.stripe.size == 0:
        print(line + ': no stripes found, nothing written', file=sys.stderr)
        return 1
    write_ply(args.out, result.points_world, result.stripe)
    print(line + f' -> {args.out}')
    return 0
