"""The second thread (workpiece_grasp.core.workers): jobs in order, errors and cancels
carried to the caller, and a process that ends while its worker is busy is not held."""
import subprocess
import sys
import threading
import time

import pytest

from workpiece_grasp.core.workers import Worker


def test_jobs_run_in_order_on_one_named_thread_and_errors_reach_the_caller():
    worker = Worker('test-worker')
    seen = []
    futures = [worker.submit(lambda i=i: seen.append((i, threading.current_thread().name)))
               for i in range(20)]
    for f in futures:
        f.result(timeout=10)
    assert [i for i, _ in seen] == list(range(20))
    assert {name for _, name in seen} == {'test-worker'}
    failing = worker.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        failing.result(timeout=10)
    assert worker.submit(lambda a, b=0: a + b, 2, b=3).result(timeout=10) == 5


def test_a_job_cancelled_while_queued_never_runs():
    worker = Worker('test-cancel')
    gate = threading.Event()
    ran = []
    busy = worker.submit(gate.wait, 10)
    queued = worker.submit(lambda: ran.append('queued'))
    assert queued.cancel() and queued.cancelled()
    after = worker.submit(lambda: ran.append('after'))
    gate.set()
    assert busy.result(timeout=10) is True
    after.result(timeout=10)
    assert ran == ['after']


def test_a_process_ends_while_its_worker_is_busy_with_jobs_queued():
    # The main thread returns while the worker runs a long job with more queued (a node
    # stopped in the middle of an image): the process exits at once, with its own code;
    # with ThreadPoolExecutor it ran every queued job first (here 3 x 20 s).
    program = ('import time, sys\n'
               'from workpiece_grasp.core.workers import Worker\n'
               'w = Worker("slow")\n'
               'for _ in range(3):\n'
               '    w.submit(time.sleep, 20)\n'
               'time.sleep(0.2)\n'
               'sys.exit(0)\n')
    start = time.monotonic()
    done = subprocess.run([sys.executable, '-c', program], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr[-1500:]
    assert time.monotonic() - start < 10
