"""`workpiece-grasp grasp CLOUD.ply --out GRASP.json`: planes and the optimal grasp of a cloud.

Reads any PLY cloud (metres, ``world``; the ``stripe`` property is optional), segments its
planes (S1 to S9), runs Algorithm 1 with the seal and wrench checks, prints the planes like
the paper's Table II and the grasp, and writes GRASP.json in DESIGN.md's format (plus the
baselines, the initial point, lambda and the timings).
"""
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from workpiece_grasp.core.grasp import GraspParams, plan_grasp
from workpiece_grasp.core.planes import PlaneParams, format_planes_table, segment_planes
from workpiece_grasp.core.ply import read_ply

__all__ = ['add_arguments', 'run', 'params_from_mapping', 'result_to_dict']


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
    except (OSError, ValueError, yaml.YAMLError) as exc:
        print(f'grasp: {exc}', file=sys.stderr)
        return 2
    stripe = None if args.ignore_stripes else props.get('stripe')
    t0 = time.perf_counter()
    seg = segment_planes(points, stripe, plane_params, viewpoint=args.viewpoint, up=up)
    t1 = time.perf_counter()
    result = plan_grasp(points, seg, stripe, grasp_params)
    t2 = time.perf_counter()
    timings = {'planes': t1 - t0, 'grasp': t2 - t1}
    print(f'{points.shape[0]} points ({seg.mode}), {len(seg.planes)} planes, '
          f'T = {seg.directions} normal directions, {int(seg.dropped.sum())} dropped (S1)')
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
    Path(args.out).write_text(json.dumps(result_to_dict(seg, result, timings), indent=2))
    return 0 if result.grasp is not None else 1
