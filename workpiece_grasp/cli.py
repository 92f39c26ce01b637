"""The `workpiece-grasp` command: one sub-command per job of DESIGN.md.

Each sub-command lives in its own module and is imported only when it runs, so that
`workpiece-grasp grasp` never loads the simulator and start-up stays quick.
"""
import argparse
import importlib
import sys

# name: (module, help). Each module has `add_arguments(parser)` and `run(args) -> int`.
COMMANDS = {
    'demo': ('workpiece_grasp_sim.demo', 'run pick cycles in the simulated cell, write a report'),
    'sim-dataset': ('workpiece_grasp_sim.dataset', 'write seeded scenes of the simulated cell'),
    'segment': ('workpiece_grasp.commands.segment', 'segment a dataset folder'),
    'cloud': ('workpiece_grasp.commands.cloud', 'a scene to the target point cloud (PLY)'),
    'grasp': ('workpiece_grasp.commands.grasp', 'planes and the optimal grasp of a PLY cloud'),
    'calibrate': ('workpiece_grasp_sim.calibrate',
                  'calibrate camera, light planes and hand-eye in the sim'),
}


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The argument parser. Only the chosen sub-command's module is imported (for its
    options); the others appear in --help by name and help text."""
    parser = argparse.ArgumentParser(prog='workpiece-grasp', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = next((a for a in argv if not a.startswith('-')), None)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(run=module.run)
    return parser


def main(argv=None) -> int:
    """Entry point of the `workpiece-grasp` console script."""
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
