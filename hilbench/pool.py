"""Runs in an executor: a bounded number in flight, and Ctrl-C that stops a run cleanly.

``hilbench paper`` and ``hilbench sweep`` both hand independent runs to a
``concurrent.futures.Executor`` (a process pool by default; a thread pool, a synchronous
one, or a Dask client's ``get_executor()`` work the same). Two things are shared:

- ``bounded``: at most ``window`` jobs are with the executor at a time, so that when one
  fails or the user interrupts, nothing queued behind it starts (an executor's own queue
  cannot be taken back), and a sweep of a million runs holds ``window`` futures, not a
  million;
- ``worker_init`` / ``running``: Ctrl-C sends SIGINT to the whole process group; a worker
  in the middle of a run stops it (its log is closed by the run's ``finally``), a worker
  waiting for work ignores it, so the pool shuts down without tracebacks from idle workers;
- ``single_threaded_blas``: a bench run is one thread of small (4x4) matrix products, which
  OpenBLAS's worker threads cannot speed up; but after each call they spin, waiting for
  more, and take a second core. Measured: a 5 s run at 10 ms took 1.3-1.8x the CPU time
  of its wall time, and two runs side by side on two cores went barely faster than one.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from contextlib import contextmanager
from typing import Any, TypeVar

from nodekit.blas import single_threaded_blas

from .interrupt import request

__all__ = ["bounded", "running", "single_threaded_blas", "worker_init"]

J = TypeVar("J")
R = TypeVar("R")

# In a worker process: whether a run is under way (see the module docstring).
_RUNNING = False


def worker_init() -> None:
    """A process pool's ``initializer``: Ctrl-C interrupts only a run under way, and BLAS
    runs in this thread only."""
    signal.signal(signal.SIGINT, _worker_sigint)
    single_threaded_blas()


def _worker_sigint(signum: int, frame: Any) -> None:
    if _RUNNING:  # the run stops at its next clean point (hilbench.interrupt)
        request(KeyboardInterrupt)


@contextmanager
def running() -> Iterator[None]:
    """Mark a run under way in this worker, for ``worker_init``'s SIGINT handler."""
    global _RUNNING
    _RUNNING = True
    try:
        yield
    finally:
        _RUNNING = False


def bounded(
    executor: Executor, fn: Callable[[J], R], jobs: Iterable[J], window: int
) -> Iterator[tuple[int, R]]:
    """``(index, fn(job))`` for each job, in the order they finish, with at most ``window``
    submitted and not yet finished. ``jobs`` is consumed lazily. An exception from ``fn``
    is raised here, after which nothing more is submitted."""
    todo = iter(enumerate(jobs))
    pending: dict[Future[R], int] = {}

    def submit_next() -> None:
        item = next(todo, None)
        if item is not None:
            pending[executor.submit(fn, item[1])] = item[0]

    for _ in range(max(1, window)):
        submit_next()
    while pending:
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        for future in done:
            index = pending.pop(future)
            result = future.result()
            submit_next()
            yield index, result
