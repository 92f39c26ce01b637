"""The package as ROS users get it: colcon build into a workspace, executables where
`ros2 run` looks (lib/<package>/ under the prefix the ament index gives), each node starting
and stopping cleanly on SIGINT; and the version kept in one place."""
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import time

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODES = ['sim_node', 'capture_node', 'segmentation_node', 'cloud_node', 'grasp_node']
PY = f'python{sys.version_info.major}.{sys.version_info.minor}'


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if shutil.which('colcon', path=str(Path(sys.executable).parent)) is None:
        pytest.fail('colcon is not installed in this environment (requirements-test.txt)')
    ws = tmp_path_factory.mktemp('ws')
    (ws / 'src').mkdir()
    # A copy of the tracked tree, as a user's clone would be (no venv, no build output).
    files = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard'], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file():
            dst = ws / 'src' / 'workpiece_grasp' / f
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    colcon = str(Path(sys.executable).parent / 'colcon')
    result = subprocess.run([colcon, 'build', '--base-paths', 'src'], cwd=ws,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return ws


def test_executables_where_ros2_run_looks(workspace):
    from ament_index_python.packages import get_package_prefix
    os.environ['AMENT_PREFIX_PATH'] = str(workspace / 'install' / 'workpiece_grasp')
    prefix = Path(get_package_prefix('workpiece_grasp'))
    for node in NODES + ['workpiece-grasp']:
        exe = prefix / 'lib' / 'workpiece_grasp' / node
        assert exe.is_file() and os.access(exe, os.X_OK), exe
    share = prefix / 'share' / 'workpiece_grasp'
    assert (share / 'package.xml').is_file()
    assert sorted(p.name for p in (share / 'config').glob('*.yaml'))
    assert (share / 'sim' / 'assets' / 'cell.yaml').is_file()


def test_each_node_starts_and_stops_on_sigint(workspace, rclpy_context, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from node_harness import stop_node
    from workpiece_grasp.orchestration.processes import spawn_node
    prefix = workspace / 'install' / 'workpiece_grasp'
    env = os.environ.copy()
    # The installed copy, not the source tree's editable install.
    env['PYTHONPATH'] = str(prefix / 'lib' / PY / 'site-packages')
    env['AMENT_PREFIX_PATH'] = str(prefix)
    probe = subprocess.run([str(prefix / 'lib' / 'workpiece_grasp' / 'workpiece-grasp'),
                            '--help'], env=env, cwd=tmp_path, capture_output=True, text=True,
                           timeout=60)
    assert probe.returncode == 0 and 'sim-dataset' in probe.stdout, probe.stderr
    where = subprocess.run([sys.executable, '-c', 'import workpiece_grasp, workpiece_grasp_sim;'
                            'print(workpiece_grasp.__file__, workpiece_grasp_sim.__file__)'],
                           env=env, cwd=tmp_path, capture_output=True, text=True,
                           timeout=60).stdout
    assert str(prefix) in where and str(ROOT) not in where, where
    watcher = rclpy.create_node('package_test', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(watcher)
    procs = {}
    try:
        for node in NODES:
            log = open(tmp_path / f'{node}.log', 'w')
            procs[node] = spawn_node([str(prefix / 'lib' / 'workpiece_grasp' / node)],
                                     env=env, cwd=tmp_path, stdout=log,
                                     stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            names = set(watcher.get_node_names())
            if set(NODES) <= names:
                break
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
            assert not dead, f'{dead} exited early: ' + ' | '.join(
                (tmp_path / f'{n}.log').read_text()[-2000:] for n in dead)
            ex.spin_once(timeout_sec=0.2)
        else:
            pytest.fail(f'nodes not up in 120 s: {sorted(set(NODES) - names)}')
    finally:
        codes = {n: stop_node(p) for n, p in procs.items()}
        ex.shutdown()
        watcher.destroy_node()
    assert codes == {n: 0 for n in NODES}, codes


def test_one_version():
    xml = re.search(r'<version>([^<]+)</version>', (ROOT / 'package.xml').read_text()).group(1)
    from workpiece_grasp import __version__
    assert __version__ == xml
    out = subprocess.run([sys.executable, 'setup.py', '--version'], cwd=ROOT,
                         capture_output=True, text=True, timeout=60).stdout.split()
    assert out[-1] == xml
