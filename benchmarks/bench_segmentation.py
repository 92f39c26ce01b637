"""Benchmark of the segmentation stage: error rate (eq. 7) and time of rfc, basic graph cuts and
GrabCut on the same sim-dataset scenes, in one run on this machine.

    python benchmarks/bench_segmentation.py [DIR] [--count 50] [--seed 1] [--limit N]
        [--pictures DIR] [--compare-full N] [--k-study] [--solvers]

Without DIR (or with an empty one) it writes the scenes with `workpiece-grasp sim-dataset`.
Prints the Table I style table, the mean error per method, the worst 5 samples, time per image
(mean and max), the per-stage times of rfc and the time ratio to GrabCut (5 iterations), each
image's rfc and GrabCut timed back to back; then issue 3's check (rfc at most 150 ms and at most
0.1 x GrabCut per image) with the machine's load average, since the load moves the times, and
rfc's processor time per image (rfc runs part of its work on a second thread, so on a loaded
machine its time moves more than its processor time), and a fixed workload's time before and
after (``machine_probe``: the shared machine's own speed drifts).
Pictures of the rfc method's worst 5 samples (cropped to the polygon, the image beside its
errors: false object red, missed object blue, polygon yellow) go to --pictures (default: a
temporary folder, named in the output). --compare-full N
also runs the single full-resolution cut (scale 1) on the first N samples and prints both
cuts' error and their energy under the full-resolution energy (rfc_energy). --k-study
prints the mean error of the run-time K rule beside that of every fixed K it may pick.
--solvers times the coarse cut's K sequence per sample by BK and by push-relabel (best of 3,
interleaved), says which one the run-time rule picks and checks that both give the same mask.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from workpiece_grasp.commands.segment import (DEFAULT_PARAMS, _load, evaluate, find_samples,
                                              load_params, print_table)
from workpiece_grasp.core import segmentation as seg
from workpiece_grasp.core.segmentation import METHODS, error_rate, rfc_energy, segment


def write_picture(path, image, polygon, mask, truth, margin=20):
    """Side by side, cropped to the polygon's box (plus ``margin`` pixels): the image, and the
    image with false object pixels red, missed ones blue and the polygon yellow."""
    out = image.copy()
    out[mask & (truth == 0)] = (255, 0, 0)
    out[~mask & (truth == 255)] = (0, 0, 255)
    pts = np.rint(np.asarray(polygon)).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(out, [pts], True, (255, 220, 0), 2)
    h, w = image.shape[:2]
    x0, y0 = np.maximum(pts.min(axis=(0, 1)) - margin, 0)
    x1, y1 = np.minimum(pts.max(axis=(0, 1)) + margin, (w, h))
    both = np.hstack([image[y0:y1, x0:x1], out[y0:y1, x0:x1]])
    cv2.imwrite(str(path), cv2.cvtColor(both, cv2.COLOR_RGB2BGR))


def machine_probe(repeats=9):
    """Milliseconds of a fixed workload (OpenCV's Gaussian blur, sigma 8, of a seeded
    1280 x 1024 float32 image), best of ``repeats``: this shared machine's speed drifts (the
    same blur on a 916 x 937 box took 10.4 and 16.9 ms within half an hour on 2026-12-22),
    so runs compare only with this beside them."""
    image = np.random.default_rng(0).random((1024, 1280), dtype=np.float32)
    best = float('inf')
    for _ in range(repeats):
        t = time.perf_counter()
        cv2.GaussianBlur(image, (0, 0), 8.0)
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


def k_study(loaded, params, rule_rows):
    """The run-time K rule against each fixed K of its sequence (one cut each)."""
    ks = [params.k * params.k_ratio ** i for i in range(int(params.k_steps))]
    rule = np.mean([e for e, _, _ in rule_rows])
    cells = [f'rule {100 * rule:.2f} %']
    for k in ks:
        errs = [error_rate(segment(img, poly, params.with_(k=k, k_steps=1)).mask, truth)
                for _, img, poly, truth in loaded]
        cells.append(f'K={k:g} {100 * np.mean(errs):.2f} %')
    print(f'K study, mean error over {len(loaded)} samples: ' + '; '.join(cells))


def compare_full(loaded, params, count):
    """Multi-scale against the single full-resolution cut: error, time, full-res energy."""
    rows = []
    for _name, image, polygon, truth in loaded[:count]:
        multi = segment(image, polygon, params)
        t = time.perf_counter()
        full = segment(image, polygon, params.with_(scale=1, k=multi.k, k_steps=1))
        seconds = time.perf_counter() - t
        e_multi = rfc_energy(image, polygon, multi.mask, params, multi.k)
        e_full = rfc_energy(image, polygon, full.mask, params, multi.k)
        rows.append((error_rate(multi.mask, truth), error_rate(full.mask, truth),
                     multi.timings['total'], seconds, e_multi / e_full - 1.0))
    r = np.array(rows)
    print(f'multi-scale vs full-resolution cut (same K, {len(rows)} samples): error '
          f'{100 * r[:, 0].mean():.2f} % vs {100 * r[:, 1].mean():.2f} %, time '
          f'{1e3 * r[:, 2].mean():.0f} ms vs {1e3 * r[:, 3].mean():.0f} ms, energy above the '
          f'full cut\'s minimum: mean {100 * r[:, 4].mean():.3f} %, '
          f'max {100 * r[:, 4].max():.3f} %')


def solver_study(loaded, params, repeats=3):
    """The coarse rfc cut (its whole K sequence) by BK and by push-relabel on each sample."""
    rows = []
    for name, image, polygon, _truth in loaded:
        inside_full = seg.polygon_mask(polygon, image.shape[:2])
        y0, y1, x0, x1 = seg._roi(inside_full)
        small = seg._block_means(image[y0:y1, x0:x1], int(params.scale))
        inside = seg._blocks_inside(inside_full[y0:y1, x0:x1], int(params.scale))
        u1, u0, pairs, _, _, _ = seg._rfc_terms(small, inside, params)
        best, masks = {}, {}
        for _ in range(repeats):
            for solver in (seg._CutSolver, seg._FlowSolver):
                t = time.perf_counter()
                masks[solver], _, _ = seg._k_sequence(solver(pairs, ~inside), u1, u0, params)
                best[solver] = min(best.get(solver, np.inf), time.perf_counter() - t)
        flow = seg._smoothness_dominates(u1, u0, pairs, inside, params.data_weight / params.k)
        rows.append((best[seg._CutSolver], best[seg._FlowSolver], flow))
        same = np.array_equal(masks[seg._CutSolver], masks[seg._FlowSolver])
        print(f'{name}: BK {1e3 * rows[-1][0]:.0f} ms, push-relabel {1e3 * rows[-1][1]:.0f} ms, '
              f'rule: {"push-relabel" if flow else "BK"}, masks {"same" if same else "DIFFER"}')
    r = np.array(rows)
    rule = np.where(r[:, 2] > 0, r[:, 1], r[:, 0])
    print(f'coarse cuts over {len(rows)} samples (mean / max ms): BK {1e3 * r[:, 0].mean():.0f} / '
          f'{1e3 * r[:, 0].max():.0f}, push-relabel {1e3 * r[:, 1].mean():.0f} / '
          f'{1e3 * r[:, 1].max():.0f}, rule {1e3 * rule.mean():.0f} / {1e3 * rule.max():.0f}; '
          f'the rule picks the faster in {int(np.sum(rule <= r[:, :2].min(axis=1)))}')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('dir', nargs='?', type=Path)
    parser.add_argument('--count', type=int, default=50)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--limit', type=int, default=0)
    parser.add_argument('--params', type=Path, default=DEFAULT_PARAMS)
    parser.add_argument('--pictures', type=Path, help='folder for the worst 5 pictures')
    parser.add_argument('--compare-full', type=int, default=0, metavar='N')
    parser.add_argument('--k-study', action='store_true',
                        help='also the mean error of each fixed K of the rule\'s sequence')
    parser.add_argument('--solvers', action='store_true',
                        help='also the coarse cut\'s time by BK and by push-relabel')
    args = parser.parse_args()
    folder = args.dir or Path(tempfile.mkdtemp(prefix='bench_segmentation_'))
    if not find_samples(folder):
        subprocess.run(['workpiece-grasp', 'sim-dataset', '--out', str(folder), '--count',
                        str(args.count), '--seed', str(args.seed)], check=True)
    samples = find_samples(folder)[:args.limit or None]
    params = load_params(args.params)
    loaded = [_load(s) for s in samples]
    # numba's cache loads (or compiles, after a change of the source) and OpenCV's start-up,
    # not timed: the kernels that the first sample does not reach, then that sample.
    seg.load_kernels(params)
    evaluate(loaded[:1], params, 'rfc')
    load_before, probe_before = os.getloadavg(), machine_probe()
    table = {m: [] for m in METHODS}
    cpu = []   # rfc's processor time per image, all the process's threads together
    for i, sample in enumerate(loaded):
        for m in METHODS:
            c = time.process_time()
            table[m].append(evaluate([sample], params, m)[0])
            if m == 'rfc':
                cpu.append(time.process_time() - c)
        print(f'[{i + 1}/{len(loaded)}] {sample[0]}', file=sys.stderr, flush=True)
    print(f'{len(loaded)} samples of {folder}, {loaded[0][1].shape[1]} x '
          f'{loaded[0][1].shape[0]}; parameters {args.params}')
    print_table([s[0] for s in loaded], table)
    rfc = np.array([t for _, t, _ in table['rfc']])
    ratio = rfc / np.array([t for _, t, _ in table['grabcut']])
    print(f'issue 3, speed: rfc per image median {1e3 * np.median(rfc):.0f} ms, mean '
          f'{1e3 * rfc.mean():.0f} ms, max {1e3 * rfc.max():.0f} ms (limit 150: '
          f'{int(np.sum(rfc > 0.150))} over); rfc / GrabCut per image mean {ratio.mean():.3f}, '
          f'max {ratio.max():.3f} (limit 0.1: {int(np.sum(ratio > 0.1))} over); load average '
          f'(1 min) {load_before[0]:.2f} before, {os.getloadavg()[0]:.2f} after, '
          f'{os.cpu_count()} cores; machine probe (machine_probe: a fixed blur) '
          f'{probe_before:.1f} ms before, {machine_probe():.1f} after')
    cpu = np.array(cpu)
    print(f'rfc processor time per image (all its threads: the second one\'s look-ahead cut, '
          f'outline and floods, OpenCV\'s): median {1e3 * np.median(cpu):.0f} ms, mean '
          f'{1e3 * cpu.mean():.0f} ms, max {1e3 * cpu.max():.0f} ms')
    stages = {}
    for _, _, result in table['rfc']:
        for k, v in result.timings.items():
            stages.setdefault(k, []).append(v)
    means = ', '.join(f'{k} {1e3 * np.mean(v):.0f}' for k, v in stages.items())
    print(f'rfc stages (mean ms): {means}')
    ks = [len(r.ks) for _, _, r in table['rfc']]
    print(f'rfc cuts per image: mean {np.mean(ks):.2f}, max {max(ks)}')
    pictures = args.pictures or Path(tempfile.mkdtemp(prefix='bench_segmentation_worst_'))
    pictures.mkdir(parents=True, exist_ok=True)
    errors = [-1.0 if e is None else e for e, _, _ in table['rfc']]
    for rank, i in enumerate(np.argsort(errors)[::-1][:5]):
        name, image, polygon, truth = loaded[i]
        if truth is not None:
            write_picture(pictures / f'worst{rank + 1}_{name}.png', image, polygon,
                          table['rfc'][i][2].mask, truth)
    print(f'worst 5 rfc pictures in {pictures}')
    if args.compare_full:
        compare_full(loaded, params, args.compare_full)
    if args.k_study:
        k_study(loaded, params, table['rfc'])
    if args.solvers:
        solver_study(loaded, params)
    return 0


if __name__ == '__main__':
    sys.exit(main())
