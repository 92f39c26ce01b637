"""Benchmark of the point-cloud stage on `sim-dataset` scenes (issue 4, "Done means").

    python benchmarks/bench_cloud.py [--data DIR] [--count N] [--seed S] [--repeat R]

Without --data it writes N scenes to a temporary folder first. For each scene it runs stripe
extraction, identification and triangulation (``stripe_cloud``) on the true mask, once with
the sim's true calibration (``calibration_truth.yaml``, the true camera pose) and once with a
measured one (``--calibration``, default config/calibration.yaml; the camera pose is then
``T_world_tool0`` of the scene, i.e. the arm's FK, times the calibrated hand-eye, as
capture_node computes it), and prints for each:

- time per frame (median of R runs; extraction + identification + triangulation);
- RMS distance of the target's points to its true surface (the scene's planes), mm;
- points off the target: pixel not on the target (instance image) or farther than 1 mm from
  its surface, %;
- stripe length recovered: of the visible stripe rows, those that hold a point of that
  stripe, %. A (stripe, row) is visible when the stripe is lit by the projector (its band in
  NAME_stripe_truth.png, one run in that row), seen by the camera (the ambient image's red,
  the projector's colour, is not saturated at the band's centre: under glare that saturates
  it without the projector no stripe can be seen) and on the target's top faces (the band and
  one pixel either side have true 3-D points, from NAME_depth.npy, within 0.5 mm of one of
  the target's planes in NAME_scene.json: not the sheet's side faces, not another part);
- points whose stripe index differs from the truth image's.
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from workpiece_grasp.commands.cloud import read_scene
from workpiece_grasp.core.calibration import load_calibration
from workpiece_grasp.core.stripes import StripeOptions, stripe_cloud
from workpiece_grasp.core.triangulation import undistort_pixels

CONFIG = Path(__file__).resolve().parents[1] / 'config'
OFF_TARGET_M = 1e-3


TOP_FACE_M = 0.5e-3


def top_face_pixels(depth, rays, T_world_camera, planes):
    """H x W bool: the pixel's true point (depth along z times its ray) lies within
    TOP_FACE_M of one of the target's planes (world frame)."""
    points = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=2) * depth[..., None]
    world = points @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]
    dist = np.min([np.abs(world @ np.asarray(p['normal']) - p['offset']) for p in planes],
                  axis=0)
    return dist <= TOP_FACE_M


def visible_rows(truth, top, ambient):
    """(stripe, row) pairs of the visible stripe length (see the module docstring)."""
    pairs = set()
    for i in np.unique(truth):
        if i == 255:
            continue
        band = truth == i
        rows = np.flatnonzero(band.any(axis=1))
        for r in rows:
            cols = np.flatnonzero(band[r])
            lo, hi = cols[0] - 1, cols[-1] + 1
            if lo >= 0 and hi < truth.shape[1] and top[r, lo:hi + 1].all() \
                    and cols.size == hi - lo - 1 and ambient[r, (lo + hi) // 2, 0] < 255:
                pairs.add((int(i), int(r)))
    return pairs


def pixel_rays(cal):
    """H x W x 2 normalised undistorted coordinates of every pixel of the camera."""
    v, u = np.mgrid[0:cal.height, 0:cal.width].astype(np.float64)
    rays = undistort_pixels(np.column_stack([u.ravel(), v.ravel()]), cal.K, cal.D)
    return rays.reshape(cal.height, cal.width, 2)


def evaluate(prefix, cals, rays, options, repeat):
    """Figures of one scene: a dict per calibration of ``cals`` (name -> Calibration)."""
    stripes, ambient, T_true = read_scene(prefix)
    mask = cv2.imread(f'{prefix}_mask.png', cv2.IMREAD_GRAYSCALE) == 255
    instance = cv2.imread(f'{prefix}_instance.png', cv2.IMREAD_UNCHANGED)
    truth = cv2.imread(f'{prefix}_stripe_truth.png', cv2.IMREAD_UNCHANGED)
    scene = json.loads(Path(f'{prefix}_scene.json').read_text())
    planes = scene['target']['planes']
    top = (instance == 1) & top_face_pixels(np.load(f'{prefix}_depth.npy'), rays, T_true,
                                            planes)
    want = visible_rows(truth, top, ambient)
    T_tool0 = np.asarray(scene['T_world_tool0'], float).reshape(4, 4)
    out = {}
    for name, cal in cals.items():
        T = T_true if name == 'truth' else T_tool0 @ cal.T_tool0_camera
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = stripe_cloud(stripes, ambient, mask, cal.K, cal.D, cal.light_planes, T,
                                  options)
            times.append(time.perf_counter() - t0)
        dist = np.min(np.abs([result.points_world @ np.asarray(p['normal']) - p['offset']
                              for p in planes]), axis=0) if result.stripe.size else np.empty(0)
        uv = np.round(result.pixels).astype(int)
        on_target = instance[uv[:, 1], uv[:, 0]] == 1
        good = on_target & (dist <= OFF_TARGET_M)
        got = set(zip(result.stripe.tolist(), uv[:, 1].tolist()))
        true_index = truth[uv[:, 1], uv[:, 0]]
        wrong = int(np.count_nonzero((true_index != 255) & (true_index != result.stripe)))
        out[name] = {
            'name': Path(prefix).name, 'kind': scene.get('target', {}).get('kind', ''),
            'ms': 1e3 * float(np.median(times)), 'points': int(result.stripe.size),
            'rms_mm': 1e3 * float(np.sqrt(np.mean(dist[good] ** 2))) if good.any() else np.nan,
            'off_pct': 100.0 * float(np.mean(~good)) if good.size else 0.0,
            'recovered_pct': 100.0 * len(want & got) / max(len(want), 1),
            'visible_rows': len(want), 'wrong_index': wrong,
        }
    return out


def summary(rows) -> str:
    """One line of the figures over all scenes (point- and row-weighted)."""
    points = np.array([r['points'] for r in rows], float)
    rms = np.sqrt(np.nansum([r['rms_mm'] ** 2 * r['points'] for r in rows]) / points.sum())
    off = np.sum([r['off_pct'] * r['points'] for r in rows]) / points.sum()
    want = np.array([r['visible_rows'] for r in rows], float)
    recovered = np.sum([r['recovered_pct'] * w for r, w in zip(rows, want)]) / want.sum()
    return (f'median {np.median([r["ms"] for r in rows]):.1f} ms/frame (max '
            f'{max(r["ms"] for r in rows):.1f}), rms {rms:.3f} mm, off target {off:.3f} %, '
            f'recovered {recovered:.2f} %, wrong index {sum(r["wrong_index"] for r in rows)}, '
            f'empty {sum(r["points"] == 0 for r in rows)}')


def main(argv=None) -> int:
    """Run the benchmark; prints one line per scene and a summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', help='a sim-dataset folder (default: write a new one)')
    parser.add_argument('--count', type=int, default=6)
    parser.add_argument('--seed', type=int, default=100)
    parser.add_argument('--repeat', type=int, default=5)
    parser.add_argument('--calibration', default=str(CONFIG / 'calibration.yaml'),
                        help='a measured calibration (default config/calibration.yaml)')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(args.data or tmp)
        if not args.data:
            subprocess.run([sys.executable, '-m', 'workpiece_grasp.cli', 'sim-dataset',
                            '--out', str(data), '--count', str(args.count),
                            '--seed', str(args.seed)], check=True)
        cals = {'truth': load_calibration(data / 'calibration_truth.yaml'),
                'measured': load_calibration(args.calibration)}
        rays = pixel_rays(cals['truth'])
        options = StripeOptions()
        prefixes = sorted(str(p)[:-len('_stripes.png')] for p in data.glob('*_stripes.png'))
        cal = cals['truth']
        stripe_cloud(*read_scene(prefixes[0])[:2], np.ones((cal.height, cal.width), bool),
                     cal.K, cal.D, cal.light_planes)   # compile before timing
        rows = [evaluate(p, cals, rays, options, args.repeat) for p in prefixes]
    print(f'{"scene":12s} {"kind":8s} {"ms":>5s} {"points":>6s} {"rows":>5s}   '
          f'{"rms mm":>6s} {"off %":>5s} {"recov %":>7s} {"wrong":>5s}   (truth | measured)')
    for r in rows:
        t, m = r['truth'], r['measured']
        print(f'{t["name"]:12s} {t["kind"]:8s} {t["ms"]:5.1f} {t["points"]:6d} '
              f'{t["visible_rows"]:5d}   ' + ' | '.join(
                  f'{x["rms_mm"]:6.3f} {x["off_pct"]:5.2f} {x["recovered_pct"]:7.2f} '
                  f'{x["wrong_index"]:5d}' for x in (t, m)))
    for name in ('truth', 'measured'):
        print(f'{name}: {summary([r[name] for r in rows])}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
