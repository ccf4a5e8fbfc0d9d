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

__all__ = [
    "CalibrationFileError",
    "DotGridSpec",
    "EstimationError",
    "InvalidInputError",
    "PanelRectifyError",
    "PatternNotFoundError",
    "PatternSpecError",
    "render_pattern",
    "__version__",
]
