"""Per-item numba kernels run on every core from Python threads: :func:`split_run`.

The detection's window kernels are serial ``nogil`` loops over independent windows. Splitting the
windows over a small shared thread pool uses the second core without numba's ``parallel=True``,
whose default threading layer (``workqueue`` where OpenMP/TBB are missing) aborts when two
threads enter parallel regions at once, as the calibration's threads do
(:func:`panelrectify.uncertainty.measure_systematics`). Outputs are identical: each window is
computed by the same code whichever thread runs it.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

__all__ = ["available_cores", "n_parts", "split_run"]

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


def split_run(fn: Callable[..., np.ndarray], n: int, args: tuple[Any, ...],
              sliced: tuple[int, ...], *, min_items: int = 64) -> np.ndarray:
    """``fn(*args)`` with the arguments at positions ``sliced`` (arrays of ``n`` items along axis
    0) cut into contiguous parts run in parallel, the results (item-major arrays) concatenated
    along axis 0. Serial below ``2 min_items`` items, on one CPU, and from inside a pool thread
    (no nested waits)."""
    parts = min(n_parts(), n // min_items)
    if parts < 2 or threading.current_thread().name.startswith("panelrectify"):
        return fn(*args)
    edges = np.linspace(0, n, parts + 1).astype(int)

    def part(lo: int, hi: int) -> tuple[Any, ...]:
        return tuple(a[lo:hi] if i in sliced else a for i, a in enumerate(args))

    pool = _pool()
    futs = [pool.submit(fn, *part(lo, hi)) for lo, hi in zip(edges[1:-1], edges[2:])]
    first = fn(*part(edges[0], edges[1]))  # this thread does a part too
    return np.concatenate([first] + [f.result() for f in futs], axis=0)
