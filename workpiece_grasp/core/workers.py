"""A second thread for work that overlaps the calling thread's (segmentation's look-ahead,
the connectedness floods): one daemon worker thread with a queue of jobs.

Why not ThreadPoolExecutor: at interpreter exit Python joins an executor's threads, and they
first run every job still queued. A node stopped by SIGINT in the middle of an image (the
segmentation's first images on a fresh install compile numba kernels job by job) then kept
compiling the image's queued jobs past the orchestrator's 20 s and was killed (exit -9, a
fresh clone's CI run). A daemon thread does not hold the process at exit: the queued jobs
are dropped with it.

A fork copies the queue but not the thread; a child that submitted to the copy would wait
for the result forever. Each ``Worker`` therefore registers an ``after_in_child`` hook that
starts afresh in the child.
"""
import os
import queue
import threading
from concurrent.futures import Future

__all__ = ['Worker']


class Worker:
    """One daemon worker thread named ``name``, started at the first ``submit``; jobs run in
    submission order. ``submit`` as ThreadPoolExecutor's: a Future, which ``cancel`` stops
    before its job begins."""

    def __init__(self, name: str):
        self._name = name
        self._start()
        os.register_at_fork(after_in_child=self._start)

    def _start(self):
        self._jobs = queue.SimpleQueue()
        self._thread = None
        self._lock = threading.Lock()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        """Run ``fn(*args, **kwargs)`` on the worker thread; its Future."""
        future = Future()
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self._name,
                                                daemon=True)
                self._thread.start()
            self._jobs.put((future, fn, args, kwargs))
        return future

    def _run(self):
        while True:
            future, fn, args, kwargs = self._jobs.get()
            if not future.set_running_or_notify_cancel():
                continue   # cancelled while queued
            try:
                result = fn(*args, **kwargs)
            except BaseException as exc:  # the caller's result() raises it
                future.set_exception(exc)
            else:
                future.set_result(result)
            del future, fn, args, kwargs   # nothing of the job kept while waiting
