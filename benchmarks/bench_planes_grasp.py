"""Benchmark of the plane segmentation (S1 to S9), Algorithm 1 and the RANSAC baseline.

Synthetic stripe clouds of about 20 000 points (plates with holes, bent parts at 20 to 70
degrees, a part with a notched outline; noise 0.05 to 0.2 mm, 0.5 % wrong points), seeded.
Prints per kind: the normal error against the true faces, inlier precision and recall, both
planes of the bent parts found, the grasp's true boundary clearance against the cup's inner
radius, and the median times of planes, grasp and RANSAC. With ``--scenes DIR`` it also reads
``DIR/NAME.ply`` clouds (``workpiece-grasp cloud``) beside ``DIR/NAME_scene.json`` and
compares the planes with the scene's target planes.

    python benchmarks/bench_planes_grasp.py [--count 10] [--scenes DIR]
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from stripe_clouds import bent_part, plate, posed, stripe_cloud  # noqa: E402

from workpiece_grasp.core.grasp import GraspParams, plan_grasp  # noqa: E402
from workpiece_grasp.core.planes import ransac_planes, segment_planes  # noqa: E402
from workpiece_grasp.core.ply import read_ply  # noqa: E402


def _part(kind, rng):
    if kind == 'plate':
        r = rng.uniform(0.008, 0.015)
        return plate(size=(0.16, 0.12), holes=[(rng.uniform(0.04, 0.12), 0.06, r)])
    if kind == 'bent':
        return bent_part(base=(0.12, 0.12), flange=0.08, angle_deg=rng.uniform(20, 70),
                         holes=[(0.03, 0.06, 0.01)])
    return plate(size=(0.2, 0.15), notches=[(0.0, 0.05, 0.07, 0.1), (0.15, 0.0, 0.2, 0.04)],
                 holes=[(0.12, 0.09, 0.015)])


def _true_clearance(face, position):
    uv = np.array([(position - face.origin) @ face.U, (position - face.origin) @ face.V])
    ring = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 360, endpoint=False)),
                            np.sin(np.linspace(0, 2 * np.pi, 360, endpoint=False))])
    for r in np.arange(2.5e-4, 0.2, 2.5e-4):
        if not face.inside(uv + r * ring).all():
            return r
    return 0.2


def _timed(fn, repeat=3):
    best, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best.append(time.perf_counter() - t)
    return out, float(np.median(best))


def synthetic(count, params):
    rows = []
    for kind in ('plate', 'bent', 'outline'):
        for i in range(count):
            rng = np.random.default_rng(1000 * len(kind) + i)
            faces = posed(_part(kind, rng), yaw=rng.uniform(-np.pi, np.pi),
                          tilt=rng.uniform(-0.1, 0.1),
                          t=(rng.uniform(0.45, 0.65), rng.uniform(-0.1, 0.1), 0.0))
            points, stripe, face = stripe_cloud(faces, step=3e-5, noise=rng.uniform(5e-5, 2e-4),
                                                stripes=int(rng.integers(7, 12)), seed=i)
            seg, t_planes = _timed(lambda: segment_planes(points, stripe))
            res, t_grasp = _timed(lambda: plan_grasp(points, seg, stripe, params))
            _, t_ransac = _timed(lambda: ransac_planes(points, 0.001, 200), repeat=1)
            errs, prec, rec = [], [], []
            for k, f in enumerate(faces):
                near = [np.degrees(np.arccos(min(1.0, abs(p.normal @ f.normal))))
                        for p in seg.planes]
                if not near or min(near) > 5.0:
                    errs.append(np.inf)
                    continue
                j = int(np.argmin(near))
                hits = ((seg.labels == j) & (face == k)).sum()
                errs.append(near[j])
                prec.append(hits / (seg.labels == j).sum())
                rec.append(hits / (face == k).sum())
            clearance = _true_clearance(faces[0], res.grasp.position) if res.grasp else None
            rows.append(dict(kind=kind, n=points.shape[0], err=max(errs), prec=min(prec or [0]),
                             rec=min(rec or [0]), planes=len(seg.planes), faces=len(faces),
                             clearance=clearance, reason=res.reason, t_planes=t_planes,
                             t_grasp=t_grasp, t_ransac=t_ransac))
    return rows


def scenes(folder):
    for scene in sorted(Path(folder).glob('*_scene.json')):
        name = scene.name[:-len('_scene.json')]
        ply = scene.with_name(name + '.ply')
        if not ply.exists():
            continue
        truth = json.loads(scene.read_text())['target']['planes']
        points, props = read_ply(ply)
        seg, t = _timed(lambda: segment_planes(points, props.get('stripe')))
        res = plan_grasp(points, seg, props.get('stripe'))
        errs = []
        for tp in truth:
            n = np.asarray(tp['normal'], float)
            errs.append(min([np.degrees(np.arccos(min(1.0, abs(p.normal @ n))))
                             for p in seg.planes] or [np.inf]))
        grasp = f'clearance {res.grasp.clearance * 1e3:.1f} mm' if res.grasp else res.reason
        print(f'{name}: {points.shape[0]} pts, {len(seg.planes)} planes for {len(truth)} true, '
              f'normal errors {np.round(errs, 3).tolist()} deg, planes {t * 1e3:.1f} ms, '
              f'grasp: {grasp}')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--count', type=int, default=8, help='clouds per kind')
    ap.add_argument('--scenes', help='a folder of NAME.ply + NAME_scene.json')
    args = ap.parse_args()
    params = GraspParams()
    rows = synthetic(args.count, params)
    print(f'{"kind":8s} {"clouds":>6s} {"points":>7s} {"max err deg":>11s} {"min prec":>8s} '
          f'{"min rec":>7s} {"all planes":>10s} {"grasps":>6s} {"min clear mm":>12s} '
          f'{"planes ms":>9s} {"grasp ms":>8s} {"ransac ms":>9s}')
    for kind in ('plate', 'bent', 'outline'):
        r = [x for x in rows if x['kind'] == kind]
        clear = [x['clearance'] for x in r if x['clearance'] is not None]
        print(f'{kind:8s} {len(r):6d} {int(np.mean([x["n"] for x in r])):7d} '
              f'{max(x["err"] for x in r):11.4f} {min(x["prec"] for x in r):8.4f} '
              f'{min(x["rec"] for x in r):7.4f} '
              f'{sum(x["planes"] >= x["faces"] for x in r):5d}/{len(r):<4d} '
              f'{len(clear):3d}/{len(r):<2d} '
              f'{(min(clear) * 1e3 if clear else float("nan")):12.1f} '
              f'{np.median([x["t_planes"] for x in r]) * 1e3:9.1f} '
              f'{np.median([x["t_grasp"] for x in r]) * 1e3:8.1f} '
              f'{np.median([x["t_ransac"] for x in r]) * 1e3:9.1f}')
    for x in rows:
        if x['clearance'] is None:
            print(f'  no grasp ({x["kind"]}): {x["reason"]}')
    bad = [x for x in rows if x['clearance'] is not None and
           x['clearance'] <= params.inner_radius]
    print(f'grasps with true clearance <= inner radius {params.inner_radius * 1e3:.0f} mm: '
          f'{len(bad)} of {sum(x["clearance"] is not None for x in rows)}')
    if args.scenes:
        scenes(args.scenes)


if __name__ == '__main__':
    main()
