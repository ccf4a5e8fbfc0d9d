"""Geometric models panel → camera. Every model follows one protocol (docs/conventions.md):

- ``Model.from_estimate(...)`` fits it, returning the model or a falsy :class:`FailedEstimation`
  that carries the reason (:class:`Homography` from point pairs; the dot-grid models
  :class:`CellBilinearMap`, :class:`ParametricMap` and :class:`SmoothMap` from
  ``(spec, camera_xy)``);
- ``model(points)`` maps panel (x, y) → camera (x, y), ``(N, 2)`` float64;
- ``model.inverse(points)`` maps camera → panel;
- ``model.residuals(src, dst)`` gives per-point Euclidean residuals in camera pixels;
- the dot-grid models add ``dense_map(panel_shape)`` → ``(map_x, map_y, valid)`` and
  ``to_arrays()`` / ``params()`` / ``from_arrays(arrays, params, spec)`` for pickle-free files.
"""

from .bilinear import CellBilinearMap
from .homography import FailedEstimation, Homography, normalize_points
from .smooth import ParametricMap, RejectedDot, SmoothMap

__all__ = [
    "CellBilinearMap",
    "FailedEstimation",
    "Homography",
    "ParametricMap",
    "RejectedDot",
    "SmoothMap",
    "normalize_points",
]
