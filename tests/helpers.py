"""Small helpers and cached simulator scenes shared by the test modules.

Imported as ``from helpers import ...`` (tests/conftest.py puts this folder on ``sys.path``;
pytest runs with ``--import-mode=importlib``, which adds nothing there itself). A scene is
rendered once per process (each pytest-xdist worker) however many modules ask for it: treat what
these functions return as read-only, and copy an array before changing it.
"""

from __future__ import annotations

import functools
import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from panelrectify.pattern import DotGridSpec
from panelrectify.simulate import preset_rig, render_dot_capture

#: the repository's root (``bench/``, ``README.md``)
ROOT = Path(__file__).resolve().parents[1]
#: real photographs, read in place from ``<repo>/../shared/realdata`` (tests skip where absent)
REALDATA = ROOT.parent / "shared" / "realdata"


def bench_module(name: str) -> ModuleType:
    """Import ``bench/<name>.py`` (not a package: loaded by path, registered for dataclasses)."""
    key = f"panelrectify_bench_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, ROOT / "bench" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[key] = mod
        spec.loader.exec_module(mod)
    return sys.modules[key]


def rms(a: np.ndarray) -> float:
    """Root mean square of every element (a NaN makes it NaN)."""
    return float(np.sqrt(np.mean(np.square(a))))


def nanrms(e: np.ndarray) -> float:
    """Root mean square of the finite elements (NaN where the map is invalid is left out)."""
    return float(np.sqrt(np.nanmean(e**2)))


def dot_spec(rig: Any, *, pitch: int = 20, dot: int = 3) -> DotGridSpec:
    """The dot grid for ``rig``'s panel: ``pitch`` panel px apart, ``dot`` px dots."""
    h, w = rig.panel_shape
    return DotGridSpec.for_panel(width=w, height=h, pitch=pitch, dot=dot)


def dot_capture(lens: str, scale: float, seed: int = 0, *, pitch: int = 20, **kw: Any):
    """``(rig, spec, capture)``: the dot pattern of :func:`dot_spec` on ``preset_rig(lens,
    scale=scale)``, rendered by :func:`~panelrectify.simulate.render_dot_capture` with ``seed``.

    Keyword arguments that :func:`~panelrectify.simulate.simulate_capture` takes
    (``photometry``, ``defects``, ``noise``, ``lighting``, ``psf``) go to it; the others are the
    rig's overrides (``rotation_deg=180.0``, ``shift_x=...``). Cached for the process: read-only.
    """
    # the defaults (None, noise=True) are left out, so that a call that spells them out shares
    # the cache entry of one that does not
    kw = {k: v for k, v in kw.items() if v is not None and not (k == "noise" and v is True)}
    return _dot_capture(lens, float(scale), int(seed), pitch, tuple(sorted(kw.items())))


@functools.lru_cache(maxsize=32)
def _dot_capture(lens: str, scale: float, seed: int, pitch: int, kw: tuple[tuple[str, Any], ...]):
    kw = dict(kw)
    capture_keys = {"photometry", "defects", "noise", "lighting", "psf"}
    cap_kw = {k: v for k, v in kw.items() if k in capture_keys}
    rig = preset_rig(lens, scale=scale, **{k: v for k, v in kw.items() if k not in capture_keys})
    spec = dot_spec(rig, pitch=pitch)
    return rig, spec, render_dot_capture(spec, rig, seed=seed, **cap_kw)
