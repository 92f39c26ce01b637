"""Benchmark of the point-cloud stage on `sim-dataset` scenes (issue 4, "Done means").

    python benchmarks/bench_cloud.py [--data DIR] [--count N] [--seed S] [--repeat R]

Without --data it writes N scenes to a temporary folder first. For each scene it runs stripe
extraction, identification and triangulation (``stripe_cloud``) on the true mask with the
sim's true calibration and prints:

- time per frame (median of R runs; extraction + identification + triangulation);
- RMS distance of the target's points to its true surface (the scene's planes), mm;
- points off the target: pixel not on the target (instance image) or farther than 1 mm from
  its surface, %;
- stripe length recovered: rows where a stripe (NAME_stripe_truth.png) crosses the target
  entirely (its band and one pixel either side on the target) that hold a point of that
  stripe, %;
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

OFF_TARGET_M = 1e-3


def visible_rows(truth, target):
    """(stripe, row) pairs where a stripe's band lies wholly on the target, with one pixel of
    the target either side."""
    pairs = set()
    for i in np.unique(truth):
        if i == 255:
            continue
        band = truth == i
        rows = np.flatnonzero(band.any(axis=1))
        for r in rows:
            cols = np.flatnonzero(band[r])
            lo, hi = cols[0] - 1, cols[-1] + 1
            if lo >= 0 and hi < truth.shape[1] and target[r, lo:hi + 1].all() \
                    and cols.size == hi - lo - 1:
                pairs.add((int(i), int(r)))
    return pairs


def evaluate(prefix, cal, options, repeat):
    """Figures of one scene (a dict)."""
    stripes, ambient, T = read_scene(prefix)
    mask = cv2.imread(f'{prefix}_mask.png', cv2.IMREAD_GRAYSCALE) == 255
    instance = cv2.imread(f'{prefix}_instance.png', cv2.IMREAD_UNCHANGED)
    truth = cv2.imread(f'{prefix}_stripe_truth.png', cv2.IMREAD_UNCHANGED)
    scene = json.loads(Path(f'{prefix}_scene.json').read_text())
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = stripe_cloud(stripes, ambient, mask, cal.K, cal.D, cal.light_planes, T,
                              options)
        times.append(time.perf_counter() - t0)
    planes = scene['target']['planes']
    dist = np.min(np.abs([result.points_world @ np.asarray(p['normal']) - p['offset']
                          for p in planes]), axis=0) if result.stripe.size else np.empty(0)
    uv = np.round(result.pixels).astype(int)
    on_target = instance[uv[:, 1], uv[:, 0]] == 1
    good = on_target & (dist <= OFF_TARGET_M)
    want = visible_rows(truth, instance == 1)
    got = set(zip(result.stripe.tolist(), uv[:, 1].tolist()))
    true_index = truth[uv[:, 1], uv[:, 0]]
    wrong = int(np.count_nonzero((true_index != 255) & (true_index != result.stripe)))
    return {
        'name': Path(prefix).name, 'kind': scene.get('target', {}).get('kind', ''),
        'ms': 1e3 * float(np.median(times)), 'points': int(result.stripe.size),
        'rms_mm': 1e3 * float(np.sqrt(np.mean(dist[good] ** 2))) if good.any() else np.nan,
        'off_pct': 100.0 * float(np.mean(~good)) if good.size else 0.0,
        'recovered_pct': 100.0 * len(want & got) / max(len(want), 1),
        'visible_rows': len(want), 'wrong_index': wrong,
    }


def main(argv=None) -> int:
    """Run the benchmark; prints one line per scene and a summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', help='a sim-dataset folder (default: write a new one)')
    parser.add_argument('--count', type=int, default=6)
    parser.add_argument('--seed', type=int, default=100)
    parser.add_argument('--repeat', type=int, default=5)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(args.data or tmp)
        if not args.data:
            subprocess.run([sys.executable, '-m', 'workpiece_grasp.cli', 'sim-dataset',
                            '--out', str(data), '--count', str(args.count),
                            '--seed', str(args.seed)], check=True)
        cal = load_calibration(data / 'calibration_truth.yaml')
        options = StripeOptions()
        prefixes = sorted(str(p)[:-len('_stripes.png')] for p in data.glob('*_stripes.png'))
        stripe_cloud(*read_scene(prefixes[0])[:2], np.ones((cal.height, cal.width), bool),
                     cal.K, cal.D, cal.light_planes)   # compile before timing
        rows = [evaluate(p, cal, options, args.repeat) for p in prefixes]
    print(f'{"scene":14s} {"kind":8s} {"ms":>6s} {"points":>7s} {"rms mm":>7s} {"off %":>6s} '
          f'{"recov %":>7s} {"rows":>6s} {"wrong":>5s}')
    for r in rows:
        print(f'{r["name"]:14s} {r["kind"]:8s} {r["ms"]:6.1f} {r["points"]:7d} '
              f'{r["rms_mm"]:7.3f} {r["off_pct"]:6.2f} {r["recovered_pct"]:7.2f} '
              f'{r["visible_rows"]:6d} {r["wrong_index"]:5d}')
    points = np.array([r['points'] for r in rows], float)
    rms = np.sqrt(np.nansum([r['rms_mm'] ** 2 * r['points'] for r in rows]) / points.sum())
    off = np.sum([r['off_pct'] * r['points'] for r in rows]) / points.sum()
    want = np.array([r['visible_rows'] for r in rows], float)
    recovered = np.sum([r['recovered_pct'] * w for r, w in zip(rows, want)]) / want.sum()
    print(f'all: median {np.median([r["ms"] for r in rows]):.1f} ms/frame '
          f'(max {max(r["ms"] for r in rows):.1f}), rms {rms:.3f} mm, off target {off:.3f} %, '
          f'stripe length recovered {recovered:.2f} %, wrong index '
          f'{sum(r["wrong_index"] for r in rows)} points')
    return 0


if __name__ == '__main__':
    sys.exit(main())
