"""The exception family of panelrectify.

Every error the library raises on purpose subclasses :class:`PanelRectifyError` *and* a builtin, so
callers can catch either. Messages name the argument, what was expected, what arrived and what to do.
"""

from __future__ import annotations

__all__ = [
    "PanelRectifyError",
    "InvalidInputError",
    "PatternSpecError",
    "PatternNotFoundError",
    "CalibrationFileError",
    "EstimationError",
]


class PanelRectifyError(Exception):
    """Base class of every error panelrectify raises deliberately."""


class InvalidInputError(PanelRectifyError, ValueError):
    """An argument or input file is of the wrong type, shape, dtype or content."""


class PatternSpecError(InvalidInputError):
    """A dot-grid pattern spec is impossible or malformed."""


class PatternNotFoundError(PanelRectifyError, RuntimeError):
    """The dot pattern could not be found or identified in a capture."""


class CalibrationFileError(PanelRectifyError, ValueError):
    """A calibration file is missing, corrupt, tampered with or of another schema version."""


class EstimationError(PanelRectifyError, RuntimeError):
    """A model could not be estimated (degenerate or too few points)."""
