"""Session setup shared by every test module, and the layout of ``tests/``.

Layout: ``tests/`` mirrors ``src/panelrectify/``. The tests of ``panelrectify.<pkg>.<module>``
are in ``tests/<pkg>/test_<module>.py`` (``tests/calibrate/test_calibration.py``); those of a
top-level module ``panelrectify/<module>.py`` (``io``, ``pattern``, ``threads``) are
``tests/test_<module>.py``; the command line's (``panelrectify.cli``) are in ``tests/cli/``.
Whole-project checks stay top-level: ``test_doctests.py``, ``test_promise.py`` (the README's
figures), ``test_bench_guard.py``. Basenames may repeat across folders (``--import-mode=importlib``).

Shared scenes and helpers are in ``tests/helpers.py`` (``from helpers import dot_capture``): this
folder is put on ``sys.path`` here, since importlib mode adds nothing there. The fixtures below are
the scenes many modules use, rendered once per session (read-only).

The ``gpu`` tests (tests/rectify/test_gpu.py) run on numba's CUDA simulator unless a real device
is asked for (``make gpu-check`` sets ``NUMBA_ENABLE_CUDASIM=0``). numba reads the variable once,
when it is first imported, so it is set here, before any test module imports numba; it changes
nothing for the CPU kernels (only ``numba.cuda`` reads it), and ``backend="auto"`` never takes
the simulator for a GPU. On a real GPU the tests' small grids would draw numba-cuda's
low-occupancy warning, which pytest turns into an error: it is switched off.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("NUMBA_ENABLE_CUDASIM", "1")
os.environ.setdefault("NUMBA_CUDA_LOW_OCCUPANCY_WARNINGS", "0")

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

from helpers import dot_capture  # noqa: E402  (after the environment and the path are set)


@pytest.fixture(scope="session")
def paper_half():
    """``(rig, spec, capture)``: the paper lens at scale 0.5 (2448x1376 camera, 1920x1080 panel,
    96x54 dots at pitch 20: the full-size layout, halved), seed 0."""
    return dot_capture("paper", 0.5)


@pytest.fixture(scope="session")
def paper_quarter():
    """``(rig, spec, capture)``: the paper lens at scale 0.25 (1224x688 camera, 960x540 panel,
    48x27 dots at pitch 20), seed 0."""
    return dot_capture("paper", 0.25)
