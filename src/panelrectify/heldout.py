"""Held-out residuals of a detected grid: fit a model on half the dots, measure it on the others.

The measure of ``docs/realdata.md`` for photographed printed targets, where there is no truth:
:func:`held_out_residual` fits one of the plane-lens models (or a homography, local homographies,
a :class:`~panelrectify.mapping.SmoothMap`) to the dots with ``i + j`` even and reports the
residuals at the odd ones. :func:`two_fold_residuals` is the neutral test of any two point sets
(ours and OpenCV's centres): a homography plus a cubic polynomial in the grid indices, fitted to
one checkerboard half and evaluated at the other, both ways.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .detection import GridDetection
from .detection.lattice import IndexedLattice, local_fit
from .errors import EstimationError, InvalidInputError
from .mapping import LensPlaneModel, LensSplineModel, SmoothMap
from .stats import error_stats

__all__ = ["HeldOutResidual", "held_out_residual", "two_fold_residuals"]


@dataclass(frozen=True)
class HeldOutResidual:
    """Residual statistics in camera px per split (:func:`~panelrectify.stats.error_stats`)."""

    model: str
    held_out: dict[str, float]
    in_sample: dict[str, float]

    def __repr__(self) -> str:
        h, s = self.held_out, self.in_sample
        return (f"HeldOutResidual({self.model}: held-out RMS {h['rms']:.3f} p99 {h['p99']:.3f} "
                f"max {h['max']:.3f} px (n={h['count']:.0f}); in-sample RMS {s['rms']:.3f} "
                f"max {s['max']:.3f} px (n={s['count']:.0f}))")


def held_out_residual(
    det: GridDetection,
    *,
    model: Literal["lens+spline", "lens", "homography", "local", "smoothmap"] = "lens+spline",
) -> HeldOutResidual:
    """Fit a model to the found dots with ``(i + j)`` even and predict those with ``(i + j)`` odd.

    >>> import numpy as np
    >>> from panelrectify.detection import boofcv_circle_regular_spec, detect_printed_grid
    >>> spec = boofcv_circle_regular_spec()
    >>> yy, xx = np.mgrid[0:300, 0:400]
    >>> img = np.full((300, 400), 220, np.uint8)
    >>> for j in range(8):
    ...     for i in range(10):
    ...         img[(xx - 40.3 - 35 * i) ** 2 + (yy - 30.6 - 35 * j) ** 2 < 100] = 30
    >>> r = held_out_residual(detect_printed_grid(img, spec), model="lens")
    >>> r.held_out["count"], bool(r.held_out["rms"] < 0.05)
    (40, True)

    Parameters
    ----------
    det : GridDetection
        A detection of a printed target (or of a display pattern).
    model : {"lens+spline", "lens", "homography", "local", "smoothmap"}
        ``"homography"``: one homography for the whole view. ``"lens"``: one
        :class:`LensPlaneModel` with three radial terms (a flat target seen through a radially
        distorting lens). ``"lens+spline"``: :class:`LensSplineModel`, a lens model with 0 to 3
        radial terms plus a smooth correction (paper that is not flat), both chosen by
        cross-validation on the training dots. ``"local"``: each held-out dot from a
        homography of the training dots within two lattice steps (three where fewer than 8).
        ``"smoothmap"``: :class:`panelrectify.mapping.smooth.SmoothMap` fitted to the training
        dots (its own warnings, e.g. about dots it rejects, pass through).

    Returns
    -------
    HeldOutResidual
        Euclidean residuals in camera px: ``held_out`` at the odd dots, ``in_sample`` at the
        even (training) dots; statistics count, RMS, mean, p99, max, min.

    Raises
    ------
    EstimationError
        The model cannot be fitted to the training dots.
    """
    if model not in ("lens+spline", "lens", "homography", "local", "smoothmap"):
        raise InvalidInputError(
            f"model must be 'lens+spline', 'lens', 'homography', 'local' or 'smoothmap', got "
            f"{model!r}"
        )
    ij, X, Y = det.points()
    train = (ij.sum(axis=1) % 2) == 0
    test = ~train
    if model in ("lens", "lens+spline", "homography"):
        if model == "lens+spline":
            m = LensSplineModel.from_estimate(X[train], Y[train])
        else:
            m = LensPlaneModel.from_estimate(X[train], Y[train],
                                             radial_terms=3 if model == "lens" else 0)
        if not m:
            raise EstimationError(f"the {model} model could not be fitted: {m.reason}")
        r_in = m.residuals(X[train], Y[train])
        r_out = m.residuals(X[test], Y[test])
    elif model == "smoothmap":
        cam = np.full_like(det.camera_xy, np.nan)
        cam[ij[train, 1], ij[train, 0]] = Y[train]
        m = SmoothMap.from_estimate(det.spec, cam)
        if not m:
            raise EstimationError(f"SmoothMap could not be fitted: {m.reason}")
        r_in = m.residuals(X[train], Y[train])
        r_out = m.residuals(X[test], Y[test])
    else:  # "local"
        lat = IndexedLattice(det.found.shape)
        jj, ii = ij[:, 1], ij[:, 0]
        lat.blob[jj[train], ii[train]] = np.flatnonzero(train)
        r_out = np.full(int(test.sum()), np.nan)
        for n, k in enumerate(np.flatnonzero(test)):
            fit = local_fit(lat, Y, int(jj[k]), int(ii[k]), exclude_self=True, radii=(2, 3))
            if fit is not None:
                r_out[n] = np.hypot(*(fit[0] - Y[k]))
        r_in = np.full(int(train.sum()), np.nan)
        for n, k in enumerate(np.flatnonzero(train)):
            fit = local_fit(lat, Y, int(jj[k]), int(ii[k]), exclude_self=False, radii=(2, 3))
            if fit is not None:
                r_in[n] = np.hypot(*(fit[0] - Y[k]))
    return HeldOutResidual(model=model, held_out=error_stats(r_out), in_sample=error_stats(r_in))


def _homography_cubic_fit(ij: np.ndarray, xy: np.ndarray):
    """``predict(ij) -> xy``: a homography grid index → camera plus a cubic polynomial in the
    (normalised) indices fitted to its residuals, by least squares."""
    from .mapping import Homography

    H = Homography.from_estimate(ij.astype(np.float64), xy)
    if not H:
        raise EstimationError(f"homography+cubic: the homography could not be fitted: {H.reason}")
    c = ij.mean(axis=0)
    s = max(float(np.abs(ij - c).max()), 1.0)

    def basis(q: np.ndarray) -> np.ndarray:
        u, v = ((q - c) / s).T
        return np.stack([u**a * v**b for a in range(4) for b in range(4 - a)], axis=1)

    B = basis(ij.astype(np.float64))
    if len(ij) < B.shape[1] + 2:
        raise EstimationError(f"homography+cubic needs at least {B.shape[1] + 2} dots, got {len(ij)}")
    coef, *_ = np.linalg.lstsq(B, xy - H(ij.astype(np.float64)), rcond=None)
    return lambda q: H(q.astype(np.float64)) + basis(q.astype(np.float64)) @ coef


def two_fold_residuals(ij: object, camera_xy: object) -> np.ndarray:
    """Held-out residual of every dot under the neutral model, camera px ``(M,)``.

    The model — a homography from the grid indices ``(i, j)`` to the camera plus a cubic
    polynomial in the indices (10 terms per axis) — is fitted to the dots with ``i + j`` even and
    evaluated at those with ``i + j`` odd, then the reverse; it knows nothing of how the points were
    measured, so it compares two point sets of one image fairly (ours and OpenCV's).

    >>> import numpy as np
    >>> jj, ii = np.mgrid[0:8, 0:10]
    >>> ij = np.stack([ii.ravel(), jj.ravel()], 1)
    >>> xy = 40.0 * ij + 0.01 * ij**2 + 7.0
    >>> bool(two_fold_residuals(ij, xy).max() < 1e-6)
    True

    Parameters
    ----------
    ij : (M, 2) array_like of int
        Grid index (column i, row j) of each point.
    camera_xy : (M, 2) array_like of float
        Camera (x, y) of each point ((x, y), not numpy axis order).
    """
    q = np.asarray(ij, dtype=np.int64).reshape(-1, 2)
    X = np.asarray(camera_xy, dtype=np.float64).reshape(-1, 2)
    if len(q) != len(X) or not np.isfinite(X).all():
        raise InvalidInputError(f"ij and camera_xy must be (M, 2) and finite, got {q.shape} and {X.shape}")
    even = (q.sum(axis=1) % 2) == 0
    out = np.full(len(q), np.nan)
    for train in (even, ~even):
        f = _homography_cubic_fit(q[train], X[train])
        out[~train] = np.hypot(*(f(q[~train]) - X[~train]).T)
    return out
