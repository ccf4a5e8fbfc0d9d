"""Whether a usable NVIDIA GPU is there (:func:`gpu_available`): what ``backend="auto"`` asks before
it picks ``"cuda"``. Imports nothing of numba-cuda unless the ``gpu`` extra is installed, and
nothing of the backends, so that the backend registry can ask it.
"""

from __future__ import annotations

import functools
import importlib.util

__all__ = ["gpu_available"]


@functools.lru_cache(maxsize=1)
def gpu_available() -> bool:
    """Whether ``backend="auto"`` may pick ``"cuda"``: the ``gpu`` extra (numba-cuda) is installed,
    the CUDA simulator is off, and the driver reports a device. Checked on every call (without
    the ``gpu`` extra that is one ``importlib.util.find_spec``, microseconds)."""
    if importlib.util.find_spec("numba_cuda") is None:
        return False
    from numba.core import config

    if config.ENABLE_CUDASIM:
        return False
    try:
        from numba import cuda

        return bool(cuda.is_available())
    except Exception:  # a broken driver or toolkit is no GPU for "auto"; "cuda" says why
        return False
