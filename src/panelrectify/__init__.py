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
from .pattern import DotGridSpec, render_pattern

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    # Calibration pulls in scipy and numba; import it only when asked for
    if name in ("Calibration", "DenseMap"):
        from . import calibration

        return getattr(calibration, name)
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
