"""Perception latency of the cell (issue 6): from the `capture` call to `grasp/pose`, through
the topics, with the real nodes in separate processes (local-only discovery, a domain id of
its own), on N seeded scenes.

    python benchmarks/bench_latency.py --scenes 20 --seed 1000 [--lean]

Per scene: ``sim/reset`` (the next seed; the sim renders the view while the arm stands
still), then the ``capture`` call, and the arrival, at the orchestrator, of each message of
that capture. Printed per stage (median, max, ms): the capture call, ambient, mask, points
and pose arrival after the call, and the differences (segmentation = mask - ambient, cloud =
points - mask, planes_grasp = pose - points); the end to end figure is pose - call. By default
the orchestrator subscribes what the demo subscribes (the images too, for its pictures);
``--lean`` leaves the 4 MB images out. Writes REPORT/latency.json and the nodes' logs.
"""
import argparse
import json
import os
from pathlib import Path
import sys
import time

import numpy as np

from workpiece_grasp.orchestration.commander import CellCommander
from workpiece_grasp.orchestration.processes import ProcessGroup
from workpiece_grasp_sim.demo import CONFIG, node_specs

ARRIVALS = ('capture/ambient', 'segmentation/mask', 'workpiece/points', 'grasp/pose')
LEAN = ('capture/camera_pose', 'segmentation/mask', 'workpiece/points', 'grasp/pose',
        'grasp/candidates', 'capture/ambient')
TARGET_S = 0.5


def one_scene(cmd, timeout) -> dict:
    """Reset, capture, wait for the pose; seconds after the capture call of each arrival."""
    ok, message = cmd.reset(timeout)
    if not ok:
        return {'reason': f'reset: {message}'}
    t0 = time.monotonic()
    stamp, seconds, reason = cmd.capture(timeout)
    if stamp is None:
        return {'reason': f'capture: {reason}'}
    row = {'scene': message, 'capture': seconds}
    for topic in ARRIVALS:
        if topic == 'grasp/pose':
            got, _ = cmd.wait_for_grasp(stamp, timeout)
        else:
            got = cmd.wait_for(topic, stamp, timeout)
        if got is None:
            row['reason'] = f'no {topic}'
            return row
        row[topic.split('/')[1]] = got.arrived - t0
    row['segmentation'] = row['mask'] - row['ambient']
    row['cloud'] = row['points'] - row['mask']
    row['planes_grasp'] = row['pose'] - row['points']
    return row


def main() -> int:
    """Start the nodes, run the scenes, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenes', type=int, default=20)
    parser.add_argument('--seed', type=int, default=1000)
    parser.add_argument('--lean', action='store_true',
                        help='the orchestrator does not subscribe the 4 MB images')
    parser.add_argument('--timeout', type=float, default=30.0)
    parser.add_argument('--report', default='bench_latency_report')
    args = parser.parse_args()
    report = Path(args.report)
    report.mkdir(parents=True, exist_ok=True)
    domain = int(os.environ.get('ROS_DOMAIN_ID', str(100 + os.getpid() % 100)))
    group = ProcessGroup(node_specs(args.seed, CONFIG / 'calibration.yaml', 1280, 1024,
                                    args.timeout), domain, report / 'logs')
    cmd = CellCommander(domain, topics=LEAN) if args.lean else CellCommander(domain)
    rows = []
    try:
        group.start_all()
        up = group.wait_until_up(cmd.node, timeout=180, spin=cmd.spin)
        print(f'nodes up in {up:.1f} s (ROS_DOMAIN_ID={domain}); {args.scenes} scenes from '
              f'seed {args.seed}, {"lean" if args.lean else "demo"} subscriptions', flush=True)
        for k in range(args.scenes):
            row = one_scene(cmd, args.timeout)
            row['seed'] = args.seed + k
            rows.append(row)
            print(f'seed {row["seed"]}: ' + ', '.join(
                f'{key} {1e3 * v:.0f}' for key, v in row.items()
                if isinstance(v, float)) + (f' ({row["reason"]})' if 'reason' in row else ''),
                flush=True)
    finally:
        codes = group.stop_all()
        cmd.close()
    done = [r for r in rows if 'pose' in r]
    stages = ('capture', 'ambient', 'mask', 'points', 'pose', 'segmentation', 'cloud',
              'planes_grasp')
    summary = {'scenes': len(rows), 'with_pose': len(done), 'lean': args.lean,
               'exit_codes': codes}
    print(f'\n{len(done)}/{len(rows)} scenes reached grasp/pose; ms after the capture call:')
    print(f'{"stage":14s} {"median":>8s} {"max":>8s}')
    for s in stages:
        values = np.array([r[s] for r in done])
        if values.size:
            summary[s] = {'median': float(np.median(values)), 'max': float(values.max())}
            print(f'{s:14s} {1e3 * np.median(values):8.0f} {1e3 * values.max():8.0f}')
    if done:
        print(f'end to end (capture call -> grasp/pose): median '
              f'{1e3 * summary["pose"]["median"]:.0f} ms (target {1e3 * TARGET_S:.0f} ms)')
    summary['rows'] = rows
    (report / 'latency.json').write_text(json.dumps(summary, indent=1))
    return 0 if done else 1


if __name__ == '__main__':
    sys.exit(main())
