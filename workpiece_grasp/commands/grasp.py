"""`workpiece-grasp grasp CLOUD.ply --out GRASP.json`: planes and the optimal grasp of a cloud.

Reads any PLY cloud (metres, ``world``; the ``stripe`` property is optional), segments its
planes (S1 to S9), runs Algorithm 1 with the seal and wrench checks, prints the planes like
the paper's Table II and the grasp, and writes GRASP.json in DESIGN.md's format (plus the
baselines, the initial point, lambda and the timings).

With ``--mask MASK.png --calibration CAL.yaml --camera-pose POSE.json`` (all three) the
plane supports are cut to the camera view as grasp_node does (core.grasp.CameraView): the
mask (pixels > 128 the part), K and the plumb_bob D of the calibration, and the camera pose
(world <- optical frame) as a 4 x 4 row-major JSON list or a scene's ``NAME_scene.json``
(its ``T_world_camera``); normals then point towards the camera.
"""
import dataclasses
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from workpiece_grasp.core.calibration import CalibrationError, load_calibration
from workpiece_grasp.core.grasp import CameraView, GraspParams, plan_grasp, without_table
from workpiece_grasp.core.planes import PlaneParams, format_planes_table, segment_planes
from workpiece_grasp.core.ply import read_ply

__all__ = ['add_arguments', 'run', 'params_from_mapping', 'result_to_dict', 'read_view']


def add_arguments(parser):
    """Arguments of the sub-command."""
    parser.add_argument('cloud', metavar='CLOUD.ply', help='point cloud (metres, world)')
    parser.add_argument('--out', required=True, metavar='GRASP.json', help='result file')
    parser.add_argument('--config', metavar='YAML',
                        help="parameters in grasp_node's format (config/grasp.yaml)")
    parser.add_argument('--viewpoint', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                        help='camera position: normals point towards it (default: along +z)')
    parser.add_argument('--ignore-stripes', action='store_true',
                        help='treat the cloud as unorganised even if it has a stripe property')
    parser.add_argument('--mask', metavar='MASK.png',
                        help='camera view: the segmentation mask (with --calibration and '
                        '--camera-pose)')
    parser.add_argument('--calibration', metavar='CAL.yaml',
                        help='camera view: K and D of this calibration file')
    parser.add_argument('--camera-pose', metavar='POSE.json',
                        help='camera view: world <- camera optical frame, a 4 x 4 row-major '
                        "JSON list or a scene's NAME_scene.json (T_world_camera)")


def read_view(mask_path, calibration_path, pose_path) -> CameraView:
    """CameraView from a mask image, a calibration file and a camera pose file (module
    docstring). Raises ValueError naming the file that is missing or malformed."""
    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise ValueError(f'cannot read mask {mask_path}')
    try:
        cal = load_calibration(calibration_path)
    except CalibrationError as exc:
        raise ValueError(str(exc)) from exc
    if mask.shape != (cal.height, cal.width):
        raise ValueError(f'mask {mask_path} is {mask.shape[1]} x {mask.shape[0]}, the '
                         f'calibration {cal.width} x {cal.height}')
    try:
        doc = json.loads(Path(pose_path).read_text())
        T = np.asarray(doc['T_world_camera'] if isinstance(doc, dict) else doc, float)
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f'{pose_path}: no camera pose ({exc})') from exc
    if T.size != 16:
        raise ValueError(f'{pose_path}: the camera pose must have 16 numbers, has {T.size}')
    return CameraView(mask, cal.K, cal.D, T.reshape(4, 4))


def params_from_mapping(values):
    """(PlaneParams, GraspParams, up (3,)) from a flat mapping of parameter names (unknown
    names are ignored; missing ones keep their defaults)."""
    def pick(cls):
        defaults = cls()
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: type(getattr(defaults, k))(v) for k, v in values.items()
                      if k in names})
    up = np.asarray(values.get('up', (0.0, 0.0, 1.0)), dtype=float)
    if up.shape != (3,) or not np.linalg.norm(up) > 0:
        raise ValueError(f'up must be a non-zero 3-vector, got {values.get("up")}')
    return pick(PlaneParams), pick(GraspParams), up


def _vec(v):
    return [float(x) for x in np.asarray(v).ravel()]


def result_to_dict(segmentation, result, timings):
    """GRASP.json content (DESIGN.md) of a segmentation and a GraspResult."""
    def candidate(c):
        return {'position': _vec(c.position), 'normal': _vec(c.normal),
                'orientation': _vec(c.orientation), 'clearance': c.clearance,
                'shift': c.shift, 'score': c.score,
                'normal_load': c.wrench.normal_load if c.wrench else None,
                'shear_load': c.wrench.shear_load if c.wrench else None}
    return {
        'planes': [{'normal': _vec(p.normal), 'offset': p.offset, 'points': p.size,
                    'rms': p.rms, 'error': p.error, 'lines': p.lines}
                   for p in segmentation.planes],
        'grasp': candidate(result.grasp) if result.grasp is not None else None,
        'reason': result.reason,
        'candidates': [candidate(c) for c in result.candidates],
        'rejected': [{'position': _vec(p), 'reason': why} for p, why in result.rejected],
        'initial': _vec(result.initial) if result.initial is not None else None,
        'lambda': result.lam,
        'baselines': {name: {'position': _vec(p), 'clearance': c, 'orientation': _vec(q)}
                      for name, (p, c, q) in result.baselines.items()},
        'mass': result.mass,
        'com': _vec(result.com) if result.com is not None else None,
        'thickness': result.thickness,
        'mode': segmentation.mode,
        'seconds': timings,
    }


def run(args) -> int:
    """Run the sub-command; 0 with a grasp, 1 without one, 2 on unreadable input."""
    try:
        points, props = read_ply(args.cloud)
        values = {}
        if args.config:
            doc = yaml.safe_load(Path(args.config).read_text()) or {}
            values = doc.get('grasp_node', {}).get('ros__parameters', {})
        plane_params, grasp_params, up = params_from_mapping(values)
        given = [a is not None for a in (args.mask, args.calibration, args.camera_pose)]
        if any(given) and not all(given):
            raise ValueError('the camera view needs all of --mask, --calibration and '
                             '--camera-pose')
        view = read_view(args.mask, args.calibration, args.camera_pose) if all(given) \
            else None
    except (OSError, ValueError, yaml.YAMLError) as exc:
        print(f'grasp: {exc}', file=sys.stderr)
        return 2
    stripe = None if args.ignore_stripes else props.get('stripe')
    viewpoint = args.viewpoint
    if viewpoint is None and view is not None:
        viewpoint = view.T_world_camera[:3, 3]
    t0 = time.perf_counter()
    seg = segment_planes(points, stripe, plane_params, viewpoint=viewpoint, up=up)
    if grasp_params.table_known:
        seg = without_table(points, seg, grasp_params.table_height)
    t1 = time.perf_counter()
    result = plan_grasp(points, seg, stripe, grasp_params, view)
    t2 = time.perf_counter()
    timings = {'planes': t1 - t0, 'grasp': t2 - t1}
    print(f'{points.shape[0]} points ({seg.mode}), {len(seg.planes)} planes, '
          f'T = {seg.directions} normal directions, {int(seg.dropped.sum())} dropped (S1), '
          f'{"with" if view is not None else "without"} camera view')
    print(format_planes_table(seg.planes))
    if result.grasp is not None:
        g = result.grasp
        print(f'grasp at {np.round(g.position, 4).tolist()} m, normal '
              f'{np.round(g.normal, 4).tolist()}, clearance {g.clearance * 1e3:.1f} mm, '
              f'{len(result.candidates)} candidates, {len(result.rejected)} rejected')
    else:
        print(f'no grasp: {result.reason}')
    for name, (p, c, _) in result.baselines.items():
        print(f'baseline {name}: {np.round(p, 4).tolist()} m, clearance {c * 1e3:.1f} mm')
    print(f'planes {timings["planes"] * 1e3:.1f} ms, grasp {timings["grasp"] * 1e3:.1f} ms')
    doc = result_to_dict(seg, result, timings)
    doc['camera_view'] = view is not None
    Path(args.out).write_text(json.dumps(doc, indent=2))
    return 0 if result.grasp is not None else 1
