"""What makes a calibration: from one capture of the dot pattern to the model panel → camera.

:mod:`.calibration` holds :class:`Calibration` (detect, fit, save, load, rectify) and its
:class:`DenseMap`; :mod:`.uncertainty` the systematic terms and the σ map; :mod:`.residuals` the
in-sample and held-out residuals of a map at its dots.
"""

from __future__ import annotations

from .calibration import CALIBRATION_SCHEMA_VERSION, METHODS, Calibration, DenseMap

__all__ = ["Calibration", "DenseMap", "METHODS", "CALIBRATION_SCHEMA_VERSION"]
