"""Geometric models panel → camera. Every model follows one protocol (docs/conventions.md):

- ``Model.from_estimate(src, dst, ...)`` fits it, returning the model or a falsy
  :class:`FailedEstimation` that carries the reason;
- ``model(points)`` maps panel (x, y) → camera (x, y), ``(N, 2)`` float64;
- ``model.inverse(points)`` maps camera → panel;
- ``model.residuals(src, dst)`` gives per-point Euclidean residuals in camera pixels.
"""

from .homography import FailedEstimation, Homography, normalize_points

__all__ = ["FailedEstimation", "Homography", "normalize_points"]
