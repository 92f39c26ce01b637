"""Running nodes in their own processes for topic-level tests, with deadlines throughout."""
from contextlib import contextmanager
import os
import signal
import subprocess
import sys
import time

from workpiece_grasp.orchestration.processes import dump_and_kill, spawn_node


def start_node(module, *ros_args, log=None):
    """Start ``python -m module --ros-args ros_args`` in its own process group with this
    test's environment (its ROS_DOMAIN_ID), SIGINT held until it can take it
    (``processes.spawn_node``); output goes to ``log`` (a path) or is dropped."""
    cmd = [sys.executable, '-m', module]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    out = open(log, 'w') if log else subprocess.DEVNULL
    return spawn_node(cmd, env=os.environ.copy(), stdout=out, stderr=subprocess.STDOUT)


def stop_node(proc, timeout=60.0) -> int:
    """SIGINT to the node's process group (as ros2 run users do); its exit code. A node that
    does not stop in ``timeout`` seconds has its stacks written to its log and is killed,
    reported as -9 (``processes.dump_and_kill``; generous: a node still compiling its kernels
    in native code takes the signal only when that returns, and under a loaded machine that
    took more than 20 s once)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return dump_and_kill(proc)
    return proc.returncode


def spin_until(executor, done, timeout):
    """Spin ``executor`` until ``done()`` is true or ``timeout`` seconds pass; returns done()."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


def call(executor, client, request, timeout):
    """Call a service (waiting for it first), spinning until the reply; None on timeout."""
    deadline = time.monotonic() + timeout
    while not client.service_is_ready():
        if time.monotonic() > deadline:
            return None
        executor.spin_once(timeout_sec=0.1)
    future = client.call_async(request)
    spin_until(executor, future.done, max(0.0, deadline - time.monotonic()))
    return future.result() if future.done() else None


@contextmanager
def running_cell(specs, domain, log_dir, name, timeout):
    """The cell's nodes ``specs`` (NodeSpec list) started as a ProcessGroup on ``domain`` with
    a CellCommander called ``name``, waited up (``timeout`` s); yields (group, commander), then
    stops every node with SIGINT and asserts that each exited 0."""
    from workpiece_grasp.orchestration.commander import CellCommander
    from workpiece_grasp.orchestration.processes import ProcessGroup
    group = ProcessGroup(specs, domain, log_dir)
    cmd = CellCommander(domain, name=name)
    group.start_all()
    try:
        group.wait_until_up(cmd.node, timeout=timeout, spin=cmd.spin)
        yield group, cmd
    finally:
        codes = group.stop_all()
        cmd.close()
        assert all(c == 0 for c in codes.values()), codes
