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
  waiting for work ignores it, so the pool shuts down without tracebacks from idle workers.
  A signal to the parent alone reaches the workers through ``stop_workers``. Workers stop
  when the parent dies, however it dies (``process_pool``: the kernel's SIGTERM on the
  parent's death; a worker stops its run at a clean point, then exits);
- ``single_threaded_blas``: a bench run is one thread of small (4x4) matrix products, which
  OpenBLAS's worker threads cannot speed up; but after each call they spin, waiting for
  more, and take a second core. Measured: a 5 s run at 10 ms took 1.3-1.8x the CPU time
  of its wall time, and two runs side by side on two cores went barely faster than one.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager, suppress
from typing import Any, TypeVar

from nodekit.blas import single_threaded_blas
from nodekit.cli import parent_death_signal

from .interrupt import Terminated, deferred, forget, request

__all__ = [
    "bounded",
    "process_pool",
    "running",
    "single_threaded_blas",
    "stop_workers",
    "worker_init",
]

J = TypeVar("J")
R = TypeVar("R")

# In a worker process: whether a run is under way (see the module docstring).
_RUNNING = False


def worker_init(parent_pid: int | None = None) -> None:
    """A process pool's ``initializer``: Ctrl-C interrupts only a run under way, the worker
    stops when its parent dies (``parent_pid``: the pool's process, to catch a parent that
    died before this ran), and BLAS runs in this thread only."""
    global _IN_WORKER
    _IN_WORKER = True
    signal.signal(signal.SIGINT, _worker_sigint)
    signal.signal(signal.SIGTERM, _worker_sigterm)
    # The kernel sends SIGTERM when the pool's process dies, SIGKILL included (Linux).
    parent_death_signal(signal.SIGTERM)
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(143)  # the parent is gone already
    single_threaded_blas()


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes set up by ``worker_init``: they stop with this one."""
    return ProcessPoolExecutor(
        max_workers=workers, initializer=worker_init, initargs=(os.getpid(),)
    )


def _worker_sigint(signum: int, frame: Any) -> None:
    if _RUNNING:  # the run stops at its next clean point (hilbench.interrupt)
        request(KeyboardInterrupt)


#: A worker told to go (SIGTERM: its parent died, or a user): exit once its run stopped.
_EXIT = False
#: This process is a pool's worker (``worker_init`` ran).
_IN_WORKER = False


def _worker_sigterm(signum: int, frame: Any) -> None:
    global _EXIT
    if not _RUNNING:
        os._exit(143)  # nothing open: go now
    _EXIT = True
    request(Terminated)  # the run stops at its next clean point, its log closed


@contextmanager
def running() -> Iterator[None]:
    """Mark a run under way in this worker, for ``worker_init``'s signal handlers (after a
    SIGTERM, the worker exits once the run has stopped). A signal waits for the run's next
    instant (``hilbench.interrupt.deferred``); in a worker, one that comes after the run's
    last instant (while its figures are computed) stops nothing: the run has finished and
    its result is kept."""
    global _RUNNING
    _RUNNING = True
    try:
        with deferred():
            yield
            if _IN_WORKER:
                forget()
    finally:
        _RUNNING = False
        if _EXIT:
            os._exit(143)


def stop_workers(executor: Executor) -> None:
    """SIGINT to each process of ``executor`` (a ``ProcessPoolExecutor``; nothing for
    another kind): their runs under way stop at their next clean point, as after Ctrl-C,
    which reaches them through the process group but a signal to this process alone does
    not."""
    processes = getattr(executor, "_processes", None) or {}
    for pid in list(processes):
        with suppress(ProcessLookupError):
            os.kill(pid, signal.SIGINT)


class bounded(Iterator[tuple[int, R]]):
    """``(index, fn(job))`` for each job, in the order they finish, with at most ``window``
    submitted and not yet finished. ``jobs`` is consumed lazily. An exception from ``fn``
    is raised here, after which nothing more is submitted. After an interruption,
    ``drain()`` gives the results of the jobs that finished all the same."""

    def __init__(
        self, executor: Executor, fn: Callable[[J], R], jobs: Iterable[J], window: int
    ) -> None:
        self._executor, self._fn = executor, fn
        self._todo: Iterator[tuple[int, J]] = iter(enumerate(jobs))
        self._pending: dict[Future[R], int] = {}
        self._done: list[Future[R]] = []
        for _ in range(max(1, window)):
            self._submit_next()

    def _submit_next(self) -> None:
        item = next(self._todo, None)
        if item is not None:
            self._pending[self._executor.submit(self._fn, item[1])] = item[0]

    def __next__(self) -> tuple[int, R]:
        while not self._done:
            if not self._pending:
                raise StopIteration
            done, _ = wait(self._pending, return_when=FIRST_COMPLETED)
            self._done.extend(done)
        future = self._done.pop()
        index = self._pending.pop(future)
        result = future.result()
        self._submit_next()
        return index, result

    def drain(self, stop: Callable[[], None] | None = None) -> Iterator[tuple[int, R]]:
        """Submit nothing more; cancel what has not started, call ``stop`` (to stop what
        runs: ``stop_workers``), wait, and give ``(index, result)`` of every job that
        finished (those that raised, interrupted ones included, are left out)."""
        self._todo = iter(())
        for future in self._pending:
            future.cancel()
        if stop is not None:
            stop()
        wait(self._pending)
        for future, index in list(self._pending.items()):
            if not future.cancelled() and future.exception() is None:
                yield index, future.result()
        self._pending.clear()
