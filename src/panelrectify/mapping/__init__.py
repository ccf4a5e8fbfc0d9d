"""Geometric models panel → camera, all following one protocol (:class:`PanelToCamera`).

Point-pair models: :class:`Homography` (the paper's global parameters) and, for photographed
printed targets, :class:`LensPlaneModel` and :class:`LensSplineModel`. Dot-grid models, fitted to
``(spec, camera_xy)``: :class:`CellBilinearMap` (the paper's local parameters),
:class:`ParametricMap` (homography + lens distortion) and :class:`SmoothMap` (lens + C² residual).
"""

from .bilinear import CellBilinearMap
from .homography import Homography, normalize_points
from .lens import ParametricMap
from .lens_plane import LensPlaneModel, LensSplineModel
from .protocol import FailedEstimation, PanelToCamera
from .smooth import SmoothMap

__all__ = [
    "CellBilinearMap",
    "FailedEstimation",
    "Homography",
    "LensPlaneModel",
    "LensSplineModel",
    "PanelToCamera",
    "ParametricMap",
    "SmoothMap",
    "normalize_points",
]
