"""Residuals of a map at dots: in-sample, and held out by two-fold checkerboard refits.

In-sample residuals are measured at the dots the map was fitted to (they flatter a map that passes
through them); held-out residuals at dots the refitted map did not see (docs/conventions.md). One
split serves every held-out figure (:func:`checkerboard_fold`: dots with ``i + j`` even against
odd): of a calibration (:func:`held_out_residuals`), of a detected grid under a chosen model
(:func:`held_out_residual`, the measure of ``docs/realdata.md`` for printed targets), and of two
point sets under one neutral model (:func:`two_fold_residuals`, ours against OpenCV's).

>>> import panelrectify as pr                                          # doctest: +SKIP
>>> calib = pr.Calibration.load("calib.npz")                           # doctest: +SKIP
>>> held = held_out_residuals(calib)                                   # doctest: +SKIP
>>> held.stats()["rms"], held.stats(units="panel")["p99"]              # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..detection import GridDetection
from ..detection.lattice import IndexedLattice, local_fit
from ..errors import EstimationError, InvalidInputError
from ..mapping import LensPlaneModel, LensSplineModel, SmoothMap
from ..stats import error_stats

if TYPE_CHECKING:
    from .calibration import Calibration

__all__ = ["DotResiduals", "in_sample_residuals", "held_out_residuals", "checkerboard_fold",
           "HeldOutResidual", "held_out_residual", "two_fold_residuals"]

HELD_OUT_DESCRIPTION = (
    "two-fold checkerboard cross-validation: the calibration's model is refitted by the same method "
    "to the used dots with i + j even and evaluated at those with i + j odd, then the reverse (the "
    "smooth map keeps its penalty order and chooses its strength anew); each used dot is predicted "
    "once by a map that did not see it (fitted to half the dots, so slightly pessimistic for the "
    "map built from all of them)"
)
IN_SAMPLE_DESCRIPTION = "the calibration's map evaluated at the dots it was fitted to"


def checkerboard_fold(ij: np.ndarray) -> np.ndarray:
    """The two-fold split of every held-out figure: 0 where ``i + j`` is even, 1 where odd.

    ``ij`` is ``(..., 2)`` integer (column i, row j); the result has its leading shape."""
    return np.asarray(ij).sum(axis=-1) % 2


@dataclass(frozen=True)
class DotResiduals:
    """Model minus measured camera position at every dot of the grid.

    Attributes
    ----------
    kind : {"in-sample", "held-out"}
    description : str
        What was fitted to what, in a sentence (for reports).
    vector : (rows, cols, 2) ndarray of float64
        ``model(panel centre) - measured`` camera (x, y), camera px; NaN where the dot was not
        used (not found, rejected) or, held out, where its fold could not be fitted.
    magnification : (rows, cols) ndarray of float64
        Local camera px per panel px at the dot, ``sqrt|det J|`` of the calibration's model.
    notes : tuple of str
        Why some dots have no residual (e.g. a fold that could not be fitted).
    """

    kind: Literal["in-sample", "held-out"]
    description: str
    vector: np.ndarray
    magnification: np.ndarray
    notes: tuple[str, ...] = ()

    @property
    def camera_px(self) -> np.ndarray:
        """``(rows, cols)`` float64 Euclidean residual, camera px (NaN where not used)."""
        return np.sqrt((self.vector**2).sum(axis=2))

    @property
    def panel_px(self) -> np.ndarray:
        """``(rows, cols)`` float64 residual in panel px (camera px over the local magnification)."""
        return self.camera_px / self.magnification

    def stats(self, *, units: Literal["camera", "panel"] = "camera") -> dict[str, float]:
        """:func:`~panelrectify.stats.error_stats` of the residuals over the dots that have one."""
        if units not in ("camera", "panel"):
            raise InvalidInputError(f"units must be 'camera' or 'panel', got {units!r}")
        return error_stats(self.camera_px if units == "camera" else self.panel_px)


def _panel_grid(calib: "Calibration") -> np.ndarray:
    spec = calib.spec
    return spec.dot_centers().reshape(spec.rows, spec.cols, 2)


def _magnification(calib: "Calibration") -> np.ndarray:
    spec = calib.spec
    J = calib.model.jacobian(spec.dot_centers())
    return np.sqrt(np.abs(np.linalg.det(J))).reshape(spec.rows, spec.cols)


def _check(calib: object) -> "Calibration":
    # duck-typed: calibration.py imports this module, so this one does not import it back
    if not all(hasattr(calib, a) for a in ("spec", "model", "camera_xy", "to_camera")):
        raise InvalidInputError(f"calib must be a Calibration, got {type(calib).__name__}")
    return calib  # type: ignore[return-value]


def in_sample_residuals(calib: "Calibration") -> DotResiduals:
    """Residuals of the calibration's own map at the dots it used.

    Parameters
    ----------
    calib : Calibration

    Returns
    -------
    DotResiduals
        ``kind="in-sample"``; its :meth:`~DotResiduals.stats` equal the calibration's
        ``report["in_sample_residual_cam_px"]``.
    """
    calib = _check(calib)
    xy = calib.camera_xy
    ok = np.isfinite(xy).all(axis=2)
    vec = np.full(xy.shape, np.nan)
    if ok.any():
        vec[ok] = calib.model(_panel_grid(calib)[ok]) - xy[ok]
    return DotResiduals("in-sample", IN_SAMPLE_DESCRIPTION, vec, _magnification(calib))


def _refit(calib: "Calibration", camera_xy: np.ndarray) -> Any:
    """The calibration's model class fitted to ``camera_xy`` (NaN: left out); falsy on failure."""
    from ..mapping import FailedEstimation, Homography

    if isinstance(calib.model, SmoothMap):
        # the penalty order fixed at the calibration's; each fold chooses its own strength (λ,
        # or no residual field) by its own cross-validation (3x quicker than choosing the order too)
        return SmoothMap.from_estimate(calib.spec, camera_xy, orders=(calib.model.order,))
    if isinstance(calib.model, Homography):
        ok = np.isfinite(camera_xy).all(axis=2).ravel()
        if ok.sum() < 4:
            return FailedEstimation(f"a homography needs 4 dots, this fold has {int(ok.sum())}")
        return Homography.from_estimate(calib.spec.dot_centers()[ok], camera_xy.reshape(-1, 2)[ok])
    return type(calib.model).from_estimate(calib.spec, camera_xy)


def held_out_residuals(
    calib: "Calibration", *, scheme: Literal["checkerboard"] = "checkerboard"
) -> DotResiduals:
    """Residuals at each used dot of a map refitted without it (two-fold checkerboard).

    Parameters
    ----------
    calib : Calibration
        Any method; the model is refitted with its class's ``from_estimate`` and default options
        (the options :meth:`Calibration.from_capture` uses), except that a ``SmoothMap`` keeps
        the penalty order the calibration chose (each fold still chooses the penalty strength by
        its own cross-validation). Dots the calibration did not use (not found, rejected) are
        left out of both folds.
    scheme : {"checkerboard"}
        Fold ``f`` (0, 1) holds the dots with ``(i + j) % 2 == f``; the map fitted to one fold
        predicts the other.

    Returns
    -------
    DotResiduals
        ``kind="held-out"``, camera px; a fold that cannot be fitted leaves its dots NaN and says
        why in ``notes``.

    Notes
    -----
    Each fold has half the dots on a lattice rotated by 45° at √2 × the pitch, so a smoothing map
    interpolates over twice the area per dot: the held-out residual is an upper-side estimate of
    the full map's error at a dot (plus the measurement noise of the dot itself, which an
    in-sample residual partly absorbs). For the per-cell bilinear map (``guided``, ``local``)
    the held-out dots are filled by its local quadratic fill of missing dots.
    """
    calib = _check(calib)
    if scheme != "checkerboard":
        raise InvalidInputError(f"scheme must be 'checkerboard', got {scheme!r}")
    xy = calib.camera_xy
    used = np.isfinite(xy).all(axis=2)
    jj, ii = np.mgrid[: calib.spec.rows, : calib.spec.cols]
    fold = checkerboard_fold(np.stack([ii, jj], axis=-1))
    panel = _panel_grid(calib)
    vec = np.full(xy.shape, np.nan)
    notes = []
    for f in (0, 1):
        train = np.where((used & (fold == f))[:, :, None], xy, np.nan)
        target = used & (fold != f)
        model = _refit(calib, train)
        if not model:
            notes.append(f"the fold i + j {'even' if f == 0 else 'odd'} could not be fitted "
                         f"({model.reason}); the other fold's {int(target.sum())} dots have no "
                         f"held-out residual")
            continue
        if target.any():
            vec[target] = model(panel[target]) - xy[target]
    return DotResiduals("held-out", HELD_OUT_DESCRIPTION, vec, _magnification(calib), tuple(notes))


# ---------------------------------------------------------------------- detected grids, point sets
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
    train = checkerboard_fold(ij) == 0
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
    from ..mapping import Homography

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
    even = checkerboard_fold(q) == 0
    out = np.full(len(q), np.nan)
    for train in (even, ~even):
        f = _homography_cubic_fit(q[train], X[train])
        out[~train] = np.hypot(*(f(q[~train]) - X[~train]).T)
    return out
