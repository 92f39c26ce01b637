"""Every node exits 0 on SIGINT in any state (issue 6). Here the state that can be hit on
purpose: the SIGINT sent the moment the process exists, while its interpreter starts and
imports numpy, numba and rclpy. Before nodes were started with SIGINT held (processes
.spawn_node) it stopped them out of an import (exit -2 or 1); now it waits until run_node can
take it. Idle and busy nodes are stopped the same way by test_package, test_pipeline and
test_demo."""
import os
import signal
import subprocess
import sys

import pytest

from node_harness import start_node, stop_node

MODULES = {
    'sim_node': 'workpiece_grasp_sim.sim_node',
    'capture_node': 'workpiece_grasp.nodes.capture_node',
    'segmentation_node': 'workpiece_grasp.nodes.segmentation_node',
    'cloud_node': 'workpiece_grasp.nodes.cloud_node',
    'grasp_node': 'workpiece_grasp.nodes.grasp_node',
}
DEADLINE = 120.0  # s for each exit: imports, rclpy.init and teardown on a loaded machine


def _exit_stderr(args, code, cwd=None) -> str:
    # Runs this Python with ``args``, checks its exit code, returns its stderr.
    done = subprocess.run([sys.executable, *args], capture_output=True, text=True,
                          timeout=DEADLINE, cwd=cwd)
    assert done.returncode == code, done.stderr[-1500:]
    return done.stderr


@pytest.mark.usefixtures('ros_domain')
def test_sigint_while_starting_exits_0(tmp_path):
    procs = {name: start_node(module, log=tmp_path / f'{name}.log')
             for name, module in MODULES.items()}
    for proc in procs.values():
        os.killpg(proc.pid, signal.SIGINT)  # the interpreter is not even up yet
    codes = {name: stop_node(proc, timeout=DEADLINE) for name, proc in procs.items()}
    logs = {name: (tmp_path / f'{name}.log').read_text() for name in MODULES}
    assert codes == {name: 0 for name in MODULES}, {n: logs[n][-1500:] for n in MODULES}
    assert not [n for n, text in logs.items() if 'Traceback' in text], logs


@pytest.mark.usefixtures('ros_domain')
def test_sigint_held_only_until_run_node():
    # A child spawned with SIGINT held has it blocked (so the test above tests the hold), and
    # the parent's own mask is left as it was.
    from workpiece_grasp.orchestration.processes import spawn_node
    before = signal.pthread_sigmask(signal.SIG_BLOCK, set())
    probe = spawn_node([sys.executable, '-c', 'import signal; print(signal.SIGINT in '
                        'signal.pthread_sigmask(signal.SIG_BLOCK, set()))'],
                       stdout=subprocess.PIPE, text=True)
    out, _ = probe.communicate(timeout=60)
    assert out.strip() == 'True'
    assert signal.pthread_sigmask(signal.SIG_BLOCK, set()) == before


@pytest.mark.parametrize('on_usr1, code', [('sys.exit(0)', 0), ('None', -9)])
def test_dump_and_kill_reports_what_happened(on_usr1, code):
    # A process that ignores SIGINT: stopped after its stack dump (SIGUSR1) it reports its
    # own exit code; one that goes on is killed and reported as -9.
    from workpiece_grasp.orchestration.processes import dump_and_kill
    program = ('import signal, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
               f'signal.signal(signal.SIGUSR1, lambda *a: {on_usr1}); print("up", flush=True)\n'
               'while True: time.sleep(0.01)')
    proc = subprocess.Popen([sys.executable, '-c', program], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    assert proc.stdout.readline().strip() == 'up'
    os.killpg(proc.pid, signal.SIGINT)
    assert dump_and_kill(proc) == code
    assert proc.poll() == code


@pytest.mark.usefixtures('ros_domain')
def test_context_shut_down_before_the_node_is_made_exits_0():
    # A SIGINT pending at run_node's unblock can shut the context down before the node is
    # built: the node's constructor then raises NotInitializedException. That is the stop,
    # not a fault: exit 0, no traceback (it was exit 1 with one, 1 start in 40).
    program = ('import rclpy, sys\nfrom rclpy.node import Node\n'
               'from workpiece_grasp.nodes.common import run_node\n'
               'def made_after_shutdown():\n    rclpy.shutdown()\n    return Node("late")\n'
               'sys.exit(run_node(made_after_shutdown))')
    stderr = _exit_stderr(['-c', program], 0)
    assert 'Traceback' not in stderr, stderr[-1500:]


@pytest.mark.usefixtures('ros_domain')
def test_keyboard_interrupt_through_pyrun_string_exits_0(tmp_path):
    # The SIGINT that lands while native code runs Python through PyRun_String (pybind11's
    # exec does) raises KeyboardInterrupt there; run_node catches it, and the node, run as
    # the nodes are (python -m, sys.exit(main())), must exit 0, not be killed by CPython
    # 3.11's own SIGINT at exit (-2, no traceback).
    (tmp_path / 'interrupted_node.py').write_text(
        'import ctypes, sys\nfrom workpiece_grasp.nodes.common import run_node\n'
        'run = ctypes.pythonapi.PyRun_String\nrun.restype = ctypes.py_object\n'
        'run.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]\n'
        'def interrupted():\n    run(b"raise KeyboardInterrupt", 257, {}, {})\n'
        'if __name__ == "__main__":\n    sys.exit(run_node(interrupted))\n')
    stderr = _exit_stderr(['-m', 'interrupted_node'], 0, cwd=tmp_path)
    assert 'Traceback' not in stderr, stderr[-1500:]


@pytest.mark.usefixtures('ros_domain')
@pytest.mark.parametrize('cause, code', [('KeyboardInterrupt', 0), ('ValueError', 1)])
def test_an_interrupt_wrapped_in_a_system_error_is_the_stop(cause, code):
    # A SIGINT that lands while a numba dispatcher loads its compiled code surfaces as a
    # SystemError ("returned a result with an exception set") caused by KeyboardInterrupt:
    # the stop, exit 0 without a traceback. A SystemError from anything else stays a fault.
    program = ('import sys\nfrom workpiece_grasp.nodes.common import run_node\n'
               'def planning():\n'
               f'    try:\n        raise {cause}()\n'
               '    except BaseException as exc:\n'
               '        raise SystemError("returned a result with an exception set") from exc\n'
               'sys.exit(run_node(planning))')
    stderr = _exit_stderr(['-c', program], code)
    assert ('Traceback' in stderr) == (code != 0), stderr[-1500:]


@pytest.mark.usefixtures('ros_domain')
def test_a_blocked_teardown_still_exits_0():
    # A node whose destroy_node never returns (rclpy's native teardown once blocked so until
    # the SIGKILL): the process leaves after TEARDOWN_LIMIT_S with exit 0 and says why.
    program = ('import sys, time\nfrom rclpy.node import Node\n'
               'from workpiece_grasp.nodes import common\n'
               'common.TEARDOWN_LIMIT_S = 1.0\n'
               'class Stuck(Node):\n'
               '    def __init__(self):\n'
               '        super().__init__("stuck")\n'
               '        self.create_timer(0.1, self.stop)\n'
               '    def stop(self):\n        raise KeyboardInterrupt\n'
               '    def destroy_node(self):\n        time.sleep(600)\n'
               'sys.exit(common.run_node(Stuck))')
    stderr = _exit_stderr(['-c', program], 0)
    assert 'teardown still blocked after 1 s' in stderr, stderr[-1500:]
    assert 'destroy_node' in stderr   # the stack dump shows where
