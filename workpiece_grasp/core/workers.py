"""A second thread for work that overlaps the calling thread's (segmentation's look-ahead,
the connectedness floods): a one-worker pool that a forked child makes anew.

A fork copies the pool but not its worker thread; a child that submitted to the copy would
wait for the result forever. Each ``Worker`` therefore registers an ``after_in_child`` hook
that starts a fresh pool in the child.
"""
import os
from concurrent.futures import Future, ThreadPoolExecutor

__all__ = ['Worker']


class Worker:
    """One worker thread named ``name``; ``submit`` as ThreadPoolExecutor's."""

    def __init__(self, name: str):
        self._name = name
        self._start()
        os.register_at_fork(after_in_child=self._start)

    def _start(self):
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=self._name)

    def submit(self, fn, /, *args, **kwargs) -> Future:
        """Run ``fn(*args, **kwargs)`` on the worker thread; its Future."""
        return self._pool.submit(fn, *args, **kwargs)
