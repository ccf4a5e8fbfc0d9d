"""Luminance of every panel pixel: frames in, per-pixel flux, its 1-σ, defects and mura out.

Names are imported lazily (``from panelrectify.measure import prepare`` loads only what it needs).
Layout: :mod:`.frames` (loading, checks, dark/flat, noise model), :mod:`.noise`, :mod:`.psf` (the
footprint model) and :mod:`.psf_fit` (its estimation), :mod:`.footprint`, :mod:`.inputs` (the
estimators' argument checks), :mod:`.solve` (one sparse frame's solve), :mod:`.estimate`,
:mod:`.floor` (the estimator), :mod:`.defects`, :mod:`.mura`, :mod:`.run` (the whole
``panelrectify measure``). See ``docs/measure.md``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "NoiseModel": ".noise",
    "PixelPSF": ".psf",
    "estimate_pixel_psf": ".psf_fit",
    "FluxResult": ".estimate",
    "measure_sparse": ".estimate",
    "measure_full": ".estimate",
    "noise_floor": ".floor",
    "load_frames": ".frames",
    "estimate_noise": ".frames",
    "prepare": ".frames",
    "prepare_frames": ".frames",
    "find_defects": ".defects",
    "DefectThresholds": ".defects",
    "mura_map": ".mura",
    "mura_stats": ".mura",
    "measure_files": ".run",
    "measure_arrays": ".run",
    "Measurement": ".result",
    "load_measurement": ".result",
    "SparseSpec": ".patterns",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'panelrectify.measure' has no attribute {name!r}")
    return getattr(importlib.import_module(mod, __name__), name)


def __dir__() -> list[str]:
    return __all__
