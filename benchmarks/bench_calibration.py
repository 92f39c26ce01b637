"""Benchmark of `workpiece-grasp calibrate` against the sim's truth (issue 4, "Done means").

    python benchmarks/bench_calibration.py [--views N] [--seed S] [--width W --height H]

Runs the whole calibration (``workpiece_grasp_sim.calibrate.calibrate_in_sim``) and prints
the reprojection RMS of cv2.calibrateCamera, every light plane's normal angle and offset
error, each hand-eye method's self-consistency spread and its error, the chosen method's
error, the run time, and each figure against its target (RMS <= 0.1 px; planes within
0.05 deg and 0.05 mm; hand-eye within 0.05 deg and 0.3 mm).
"""
import argparse
import sys

from workpiece_grasp_sim.calibrate import calibrate_in_sim

TARGETS = {'rms_px': 0.1, 'plane_deg': 0.05, 'plane_mm': 0.05, 'hand_eye_deg': 0.05,
           'hand_eye_mm': 0.3}


def main(argv=None) -> int:
    """Run the benchmark; prints the figures and one verdict line per target."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--views', type=int, default=30)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--width', type=int, default=None)
    parser.add_argument('--height', type=int, default=None)
    parser.add_argument('--quiet', action='store_true', help='no per-view progress lines')
    args = parser.parse_args(argv)
    result = calibrate_in_sim(args.views, args.seed, args.width, args.height,
                              log=(lambda line: None) if args.quiet else print)
    e = result.errors
    print(f'{result.views} views ({result.rejected} dropped), {result.seconds:.0f} s; '
          f'K max error {e["K_abs_max"]:.3f} px, D max error {e["D_abs_max"]:.5f}')
    print(f'{"plane":>5s} {"deg":>8s} {"mm":>8s}')
    for i, (deg, mm) in enumerate(zip(e['plane_angle_deg'], e['plane_offset_mm'])):
        print(f'{i:5d} {deg:8.4f} {mm:8.4f}')
    print(f'{"hand-eye":10s} {"spread mm":>9s} {"deg":>8s} {"mm":>8s}')
    for name, row in result.hand_eye.items():
        mark = '  <- best' if name == result.best_method else ''
        print(f'{name:10s} {row["spread_mm"]:9.4f} {row["deg"]:8.4f} {row["mm"]:8.4f}{mark}')
    figures = {'rms_px': e['rms_px'], 'plane_deg': max(e['plane_angle_deg']),
               'plane_mm': max(e['plane_offset_mm']), 'hand_eye_deg': e['hand_eye_deg'],
               'hand_eye_mm': e['hand_eye_mm']}
    for name, value in figures.items():
        verdict = 'ok' if value <= TARGETS[name] else 'MISSED'
        print(f'{name:13s} {value:8.4f} (target <= {TARGETS[name]}) {verdict}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
