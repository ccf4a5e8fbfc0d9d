"""numba's threading rule, in one place: which kernels may use ``parallel=True``, and how the
others are spread over the cores (:func:`split_run`).

What: numba's default threading layer where OpenMP and TBB are missing, ``workqueue``, aborts the
process when two Python threads are inside ``parallel=True`` kernels at once. Hence:

1. A kernel that may run while another thread runs one is a serial ``@njit(nogil=True)`` loop
   over independent items, split over the cores by :func:`split_run`. These are the detection's
   window kernels (centroids, acceptance, ePSF, background, dirt): the calibration measures a
   perturbed capture in a second thread while it fits the map
   (:func:`panelrectify.calibrate.uncertainty.measure_systematics`).
2. ``parallel=True`` (``prange``) only in kernels that one thread per process enters at a time:
   resampling (its compute step holds :data:`PARALLEL_LOCK`, so threads that read and write
   files around it stay safe), the flux estimator and the simulator (run in the caller's
   thread). A batch's workers are processes of one task thread each, with
   ``NUMBA_NUM_THREADS = cores // workers`` (:mod:`panelrectify.batch.run`).

Outputs are identical either way: each item is computed by the same code whichever thread runs it,
and :func:`split_run` concatenates the parts in order.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

__all__ = ["PARALLEL_LOCK", "available_cores", "n_parts", "split_run"]

#: held around a call of ``parallel=True`` kernels that another thread of the process might also
#: make (rule 2 of the module docstring)
PARALLEL_LOCK = threading.Lock()

_POOL: ThreadPoolExecutor | None = None
_LOCK = threading.Lock()


def available_cores() -> int:
    """CPU cores this process may run on (``os.sched_getaffinity``, else ``os.cpu_count``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def n_parts() -> int:
    """Threads a split uses: the cores this process may run on (at most 8)."""
    return max(1, min(available_cores(), 8))


def _forget_pool() -> None:  # a forked child has none of the parent's threads
    global _POOL, _LOCK
    _POOL, _LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _pool() -> ThreadPoolExecutor:
    global _POOL
    with _LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=n_parts(), thread_name_prefix="panelrectify")
        return _POOL


def split_run(fn: Callable[..., Any], n: int, args: tuple[Any, ...],
              sliced: tuple[int, ...], *, min_items: int = 64) -> Any:
    """``fn(*args)`` with the arguments at positions ``sliced`` (arrays of ``n`` items along axis
    0) cut into contiguous parts run in parallel, the results (item-major arrays, or a tuple of
    them) concatenated along axis 0. Serial below ``2 min_items`` items, on one CPU, and from
    inside a pool thread (no nested waits)."""
    parts = min(n_parts(), n // min_items)
    if parts < 2 or threading.current_thread().name.startswith("panelrectify"):
        return fn(*args)
    edges = np.linspace(0, n, parts + 1).astype(int)

    def part(lo: int, hi: int) -> tuple[Any, ...]:
        return tuple(a[lo:hi] if i in sliced else a for i, a in enumerate(args))

    pool = _pool()
    futs = [pool.submit(fn, *part(lo, hi)) for lo, hi in zip(edges[1:-1], edges[2:])]
    first = fn(*part(edges[0], edges[1]))  # this thread does a part too
    parts_out = [first] + [f.result() for f in futs]
    if isinstance(first, tuple):
        return tuple(np.concatenate(col, axis=0) for col in zip(*parts_out))
    return np.concatenate(parts_out, axis=0)
