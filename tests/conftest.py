"""Session setup shared by every test module.

The ``gpu`` tests (tests/test_rectify_gpu.py) run on numba's CUDA simulator unless a real device
is asked for (``make gpu-check`` sets ``NUMBA_ENABLE_CUDASIM=0``). numba reads the variable once,
when it is first imported, so it is set here, before any test module imports numba; it changes
nothing for the CPU kernels (only ``numba.cuda`` reads it), and ``backend="auto"`` never takes
the simulator for a GPU. On a real GPU the tests' small grids would draw numba-cuda's
low-occupancy warning, which pytest turns into an error: it is switched off.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_ENABLE_CUDASIM", "1")
os.environ.setdefault("NUMBA_CUDA_LOW_OCCUPANCY_WARNINGS", "0")
