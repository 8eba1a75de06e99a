"""BLAS in one thread: what every process that runs the bench's nodes wants.

A node's numerical work is 4x4 matrix products (the plant's hold map, the probe's stack),
which OpenBLAS's worker threads cannot speed up; but after each product they spin, waiting
for more, and take another core. In a sweep that made two workers on two cores no faster
than one (README, *Sweeps*); in real time the spinning threads compete with the nodes'
own threads for the cores their deadlines need.
"""

from __future__ import annotations

import os
import sys

__all__ = ["single_threaded_blas"]

_BLAS_LIMITED = False


#: What OpenBLAS, MKL and BLIS read, when they are loaded, for their number of threads.
_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


def single_threaded_blas() -> None:
    """Limit numpy's and scipy's BLAS to one thread in this process, once. Results do not
    change: a 4x4 product is not split between threads; only the spinning stops.

    Both ways, because numpy and scipy are imported where they compute, often after this
    call (a node process's settings need neither): libraries loaded from now on read the
    environment variables (which this process's children inherit, as they should: they run
    nodes too); those loaded already are limited by threadpoolctl (without it, nothing)."""
    global _BLAS_LIMITED
    if _BLAS_LIMITED:
        return
    _BLAS_LIMITED = True
    for name in _THREAD_VARIABLES:
        os.environ[name] = "1"
    if "numpy" not in sys.modules:  # nothing loaded yet reads them (no threadpoolctl needed)
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - an optional speed-up
        return
    threadpool_limits(limits=1, user_api="blas")
