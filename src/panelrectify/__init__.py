"""panelrectify: map a camera's image of a flat display panel onto the panel's own pixel grid."""

from __future__ import annotations

from .errors import (
    CalibrationFileError,
    EstimationError,
    InvalidInputError,
    PanelRectifyError,
    PatternNotFoundError,
    PatternSpecError,
)
__version__ = "0.1.0"

# imported on first use, so that `panelrectify --help` does not pay for numpy (pattern) or
# scipy and numba (calibration)
_LAZY = {"DotGridSpec": "pattern", "render_pattern": "pattern", "Calibration": "calibrate.calibration",
         "DenseMap": "calibrate.calibration"}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'panelrectify' has no attribute {name!r}")


__all__ = [
    "Calibration",
    "CalibrationFileError",
    "DenseMap",
    "DotGridSpec",
    "EstimationError",
    "InvalidInputError",
    "PanelRectifyError",
    "PatternNotFoundError",
    "PatternSpecError",
    "render_pattern",
    "__version__",
]
