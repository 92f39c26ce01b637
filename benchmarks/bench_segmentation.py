"""Benchmark of the segmentation stage: error rate (eq. 7) and time of rfc, basic graph cuts and
GrabCut on the same sim-dataset scenes, in one run on this machine.

    python benchmarks/bench_segmentation.py [DIR] [--count 50] [--seed 1] [--limit N]

Without DIR (or with an empty one) it writes the scenes with `workpiece-grasp sim-dataset`.
Prints the Table I style table, the mean error per method, the worst 5 samples, time per image
(mean and max), the per-stage times of rfc and the time ratio to GrabCut (5 iterations).
"""
import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from workpiece_grasp.commands.segment import (DEFAULT_PARAMS, _load, evaluate, find_samples,
                                              load_params, print_table)
from workpiece_grasp.core.segmentation import METHODS


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('dir', nargs='?', type=Path)
    parser.add_argument('--count', type=int, default=50)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--limit', type=int, default=0)
    parser.add_argument('--params', type=Path, default=DEFAULT_PARAMS)
    args = parser.parse_args()
    folder = args.dir or Path(tempfile.mkdtemp(prefix='bench_segmentation_'))
    if not find_samples(folder):
        subprocess.run(['workpiece-grasp', 'sim-dataset', '--out', str(folder), '--count',
                        str(args.count), '--seed', str(args.seed)], check=True)
    samples = find_samples(folder)[:args.limit or None]
    params = load_params(args.params)
    loaded = [_load(s) for s in samples]
    evaluate(loaded[:1], params, 'rfc')  # numba's cache load and OpenCV start-up, not timed
    table = {m: [] for m in METHODS}
    for i, sample in enumerate(loaded):
        for m in METHODS:
            table[m].append(evaluate([sample], params, m)[0])
        print(f'[{i + 1}/{len(loaded)}] {sample[0]}', file=sys.stderr, flush=True)
    print(f'{len(loaded)} samples of {folder}, {loaded[0][1].shape[1]} x '
          f'{loaded[0][1].shape[0]}; parameters {args.params}')
    print_table([s[0] for s in loaded], table)
    stages = {}
    for _, _, result in table['rfc']:
        for k, v in result.timings.items():
            stages.setdefault(k, []).append(v)
    means = ', '.join(f'{k} {1e3 * np.mean(v):.0f}' for k, v in stages.items())
    print(f'rfc stages (mean ms): {means}')
    ks = [len(r.ks) for _, _, r in table['rfc']]
    print(f'rfc cuts per image: mean {np.mean(ks):.2f}, max {max(ks)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
