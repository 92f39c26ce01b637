"""What every node shares: the Jazzy main() pattern, parameter declaration with descriptors
and ranges, the QoS profile, and throttled warnings."""
import ctypes
import faulthandler
import gc
import os
from pathlib import Path
import signal
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import NotInitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['run_node', 'declare', 'RELIABLE_QOS', 'ThrottledLog', 'StampCache', 'warm_up',
           'since_stamp_ms']

# Reliable, keep-last: a stripe/ambient pair is useless when one frame of it is lost, so the
# pipeline's topics are reliable (README: QoS).
RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                          reliability=ReliabilityPolicy.RELIABLE)

# Fast DDS writer defaults of the nodes (a 50 ms heartbeat: the file says why); a profile
# file the user has set is left alone.
FASTDDS_PROFILE = Path(__file__).with_name('fastdds_profile.xml')


def declare(node, name, default, description, low=None, high=None, read_only=False,
            step=None):
    """Declare a parameter with a descriptor (description with units, optional range) and
    return its value. Integer ranges need integer bounds; floats get a FloatingPointRange."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if low is not None and high is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                               step=int(step or 1))]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=float(step or 0.0))]
    return node.declare_parameter(name, default, desc).value


class StampCache:
    """Messages of several inputs keyed by stamp, until one stamp has all of them.

    ``add`` returns the complete dict (input name -> message) the moment the last input of a
    stamp arrives; ``expire`` removes and returns ``(stamp_key, missing names)`` of stamps
    older than ``timeout`` seconds (or beyond ``size`` stamps). Stamps already completed are
    remembered for a while so that a late duplicate does not start a new entry.
    """

    def __init__(self, names, timeout, size, clock=time.monotonic):
        self.names = tuple(names)
        self.timeout = float(timeout)
        self.size = int(size)
        self._clock = clock
        self._entries = {}   # key -> (first arrival, {name: msg})
        self._done = {}      # key -> completion time

    def add(self, key, name, msg):
        """File ``msg`` as input ``name`` of stamp ``key``; the full dict once complete."""
        if key in self._done:
            return None
        now = self._clock()
        _, msgs = self._entries.setdefault(key, (now, {}))
        msgs[name] = msg
        if len(msgs) < len(self.names):
            return None
        del self._entries[key]
        self._done[key] = now
        return msgs

    def expire(self):
        """Drop and return ``[(key, missing names)]`` of stale or surplus incomplete stamps."""
        now = self._clock()
        self._done = {k: t for k, t in self._done.items() if now - t < 10 * self.timeout}
        by_age = sorted(self._entries.items(), key=lambda kv: kv[1][0])
        surplus = max(0, len(by_age) - self.size)
        out = []
        for i, (key, (first, msgs)) in enumerate(by_age):
            if i < surplus or now - first > self.timeout:
                del self._entries[key]
                out.append((key, [n for n in self.names if n not in msgs]))
        return out


class ThrottledLog:
    """Warn at most once per ``period`` seconds per key, counting what was suppressed."""

    def __init__(self, logger, period=2.0):
        self._logger = logger
        self._period = period
        self._last = {}
        self._suppressed = {}

    def warn(self, key, text):
        """Log ``text`` as a warning unless the same key was logged less than a period ago."""
        now = time.monotonic()
        if now - self._last.get(key, -1e9) < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        extra = self._suppressed.pop(key, 0)
        self._last[key] = now
        self._logger.warning(text + (f' (+{extra} similar suppressed)' if extra else ''))


def since_stamp_ms(node, stamp) -> float:
    """Milliseconds from a header stamp to the node's clock now: how long after the capture
    a result is out (the latency the nodes log; the clocks agree on one machine)."""
    return (node.get_clock().now().nanoseconds - (int(stamp.sec) * 10 ** 9
                                                  + int(stamp.nanosec))) * 1e-6


def warm_up(node, what, fn) -> None:
    """Run ``fn()`` once at start-up (on a small synthetic input) so that the compiled
    kernels are loaded, or compiled on a fresh install, before the first real request: it
    would otherwise wait seconds. A failure is logged, never fatal."""
    t0 = time.perf_counter()
    try:
        fn()
    except Exception as exc:  # a warm-up problem must not stop the node
        node.get_logger().warning(f'{what} warm-up failed: {exc!r}')
        return
    node.get_logger().info(f'{what} kernels ready in {(time.perf_counter() - t0) * 1e3:.0f} ms')


def run_node(node_factory, args=None, executor_factory=None):
    """Jazzy's main(): init, build the node, spin until Ctrl-C or shutdown, clean up; exit 0.
    ``executor_factory`` gives another executor (for example a MultiThreadedExecutor).
    Points FASTRTPS_DEFAULT_PROFILES_FILE at ``FASTDDS_PROFILE`` unless it is set.

    SIGINT is unblocked once rclpy's handler is in place: a node started by
    ``orchestration.processes.spawn_node`` has it blocked until then, so that a SIGINT sent
    while it was starting stops it here, with exit 0, and not out of an import. SIGUSR1
    writes every thread's Python stack to stderr (faulthandler): what a node that does not
    stop is doing (``processes.dump_and_kill`` sends it before SIGKILL).

    It is the process's main: when it returns the process ends, and every object is frozen
    (``gc.freeze``) first. Interpreter finalization otherwise runs full collections over
    every object numba, scipy and PyBullet made: 90 % of an idle node's exit after SIGINT
    (median 1.7 s, 0.3 s frozen), and 3 to 6 s for the cell's five nodes stopping together
    on two busy cores (0.3 to 0.5 s frozen)."""
    if FASTDDS_PROFILE.exists():
        os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(FASTDDS_PROFILE))
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args)
    node = None
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        node = node_factory()
        rclpy.spin(node, executor=executor_factory() if executor_factory else None)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (RuntimeError, NotInitializedException):
        # A message taken while SIGINT is shutting the context down fails in rclpy's
        # binding ("Unable to convert call argument"), and a SIGINT that was pending at the
        # unblock above can shut the context down before the node is made ("rclpy.init()
        # has not been called"): that is the shutdown, not a fault.
        if rclpy.ok():
            raise
    except SystemError as exc:
        # A SIGINT that lands while a numba function loads its compiled code (its first call
        # in the process) raises KeyboardInterrupt inside the dispatcher, which reports it as
        # "returned a result with an exception set": the stop again (a grasp node stopped
        # while it planned exited 1 so, 1 full test run in 2 on a fresh machine).
        if not _from_interrupt(exc):
            raise
    finally:
        # (Cancelled whatever the teardown does: a teardown that raises leaves with its
        # error, not with the watchdog's exit 0 during the interpreter's finalization.)
        watchdog = _teardown_watchdog(TEARDOWN_LIMIT_S)
        try:
            if node is not None:
                node.destroy_node()
            try:
                rclpy.try_shutdown()
            except RCLError:
                pass   # SIGINT's own shutdown of the context came between check and call
        finally:
            watchdog.cancel()
        _forget_caught_keyboard_interrupt()
        gc.freeze()
    return 0


# Seconds the node's teardown (destroy_node, the context's shutdown) may take before the
# process leaves without it (``_teardown_watchdog``): well within the 20 s that
# ``orchestration.processes`` waits for a stopped node before its SIGKILL.
TEARDOWN_LIMIT_S = 8.0


def _teardown_watchdog(seconds: float) -> threading.Timer:
    """A timer that, unless cancelled within ``seconds``, writes every thread's stack to
    stderr and ends the process with exit 0. The node has stopped by then, and the process
    is leaving: once in a full test run rclpy's destroy_node blocked inside the node's
    native teardown (capture_node, stopped before its first capture, no callback running:
    its main thread alone, in ``destroy_when_not_in_use``) until the SIGKILL, exit -9."""
    def leave():
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()   # (os._exit does not: what the node wrote, then the note)
            except (OSError, ValueError, AttributeError):
                pass
        os.write(2, f'node teardown still blocked after {seconds:g} s: leaving without '
                    f'it\n'.encode())
        faulthandler.dump_traceback(all_threads=True)
        os._exit(0)
    timer = threading.Timer(seconds, leave)
    timer.daemon = True
    timer.start()
    return timer


def _from_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt lies in ``exc``'s chain of causes and contexts."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _forget_caught_keyboard_interrupt():
    """CPython 3.11 notes a KeyboardInterrupt that passes through ``PyRun_String`` (as
    pybind11's ``exec``/``eval`` do: a SIGINT that lands while one runs, during a node's
    start) as unhandled even when it is caught further up, and at exit kills the process
    with SIGINT: exit -2 with no traceback (3 of 50 cloud_node starts stopped 1.3 to 3.2 s
    in, strace: a clean stop, then Python's own kill(SIGINT) after finalization). run_node
    caught it: the flag is cleared. A Python without the symbol has nothing to clear."""
    try:
        ctypes.c_int.in_dll(ctypes.pythonapi, '_Py_UnhandledKeyboardInterrupt').value = 0
    except (ValueError, AttributeError):
        pass
