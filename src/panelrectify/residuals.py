"""Per-dot residuals of a calibration: in-sample, and held out by two-fold checkerboard refits.

In-sample residuals are measured at the dots the map was fitted to (they flatter a map that passes
through them); held-out residuals at dots the refitted map did not see (docs/conventions.md).

>>> import panelrectify as pr                                          # doctest: +SKIP
>>> calib = pr.Calibration.load("calib.npz")                           # doctest: +SKIP
>>> held = held_out_residuals(calib)                                   # doctest: +SKIP
>>> held.stats()["rms"], held.stats(units="panel")["p99"]              # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .errors import InvalidInputError
from .stats import error_stats

if TYPE_CHECKING:
    from .calibration import Calibration

__all__ = ["DotResiduals", "in_sample_residuals", "held_out_residuals"]

HELD_OUT_DESCRIPTION = (
    "two-fold checkerboard cross-validation: the calibration's model is refitted by the same method "
    "to the used dots with i + j even and evaluated at those with i + j odd, then the reverse (the "
    "smooth map keeps its penalty order and chooses its strength anew); each used dot is predicted "
    "once by a map that did not see it (fitted to half the dots, so slightly pessimistic for the "
    "map built from all of them)"
)
IN_SAMPLE_DESCRIPTION = "the calibration's map evaluated at the dots it was fitted to"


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
    from .mapping import FailedEstimation, Homography, SmoothMap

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
    fold = (ii + jj) % 2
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
