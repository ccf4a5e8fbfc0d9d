"""Plane-lens models of one photographed printed target: target plane (x, y) → camera (x, y).

:class:`LensPlaneModel` is a homography then radial distortion about a free centre (the pinhole
+ Brown model of one view of a plane); :class:`LensSplineModel` adds a thin-plate-spline
correction for paper that is not flat. Both follow :class:`~panelrectify.mapping.PanelToCamera`;
they are fitted to point pairs, like :class:`~panelrectify.mapping.Homography`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..io import as_points
from .homography import Homography
from .protocol import FailedEstimation, PanelToCamera, check_params, newton_inverse, numeric_jacobian

__all__ = ["LensPlaneModel", "LensSplineModel"]

#: central-difference step of the Jacobians, in target units (the targets' pitches are mm to cm)
_JAC_STEP = 1e-4


class LensPlaneModel(PanelToCamera):
    """Target plane → camera: a homography followed by radial lens distortion about a free centre.

    ``u = H(X)``; ``q = (u - c) / f0``; ``p = c + f0 q (1 + k1 r² + k2 r⁴ + k3 r⁶)``, ``r = |q|``,
    with ``f0`` a fixed scale (half the diagonal of the points' bounding box). This is the pinhole
    + Brown radial model of one view of a plane, with the focal length absorbed in ``H``. Fitted by
    :func:`scipy.optimize.least_squares` (Levenberg-Marquardt) from a DLT start, in normalised
    coordinates so that every parameter is of order 1.

    >>> X = np.stack(np.meshgrid(np.arange(10.0), np.arange(8.0)), -1).reshape(-1, 2)
    >>> m = LensPlaneModel(np.diag([30.0, 30.0, 1.0]), (150.0, 100.0), (-0.1, 0.0, 0.0), 200.0)
    >>> fit = LensPlaneModel.from_estimate(X, m(X))
    >>> bool(fit.residuals(X, m(X)).max() < 1e-6), bool(np.abs(fit.inverse(m(X)) - X).max() < 1e-6)
    (True, True)
    """

    def __init__(self, H: np.ndarray, centre: tuple[float, float], k: tuple[float, float, float],
                 f0: float) -> None:
        H = np.asarray(H, dtype=np.float64)
        self.H = H / H[2, 2]
        self.centre = np.asarray(centre, dtype=np.float64)
        self.k = np.asarray(k, dtype=np.float64)
        self.f0 = float(f0)

    @staticmethod
    def _project(H: np.ndarray, c: np.ndarray, k: np.ndarray, f0: float, X: np.ndarray) -> np.ndarray:
        w = X[:, 0] * H[2, 0] + X[:, 1] * H[2, 1] + H[2, 2]
        u = np.stack([(X[:, 0] * H[0, 0] + X[:, 1] * H[0, 1] + H[0, 2]) / w,
                      (X[:, 0] * H[1, 0] + X[:, 1] * H[1, 1] + H[1, 2]) / w], axis=1)
        q = (u - c) / f0
        r2 = (q**2).sum(axis=1)
        g = 1 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]))
        return c + f0 * q * g[:, None]

    def __call__(self, panel_xy: object) -> np.ndarray:
        """Camera (x, y) ``(N, 2)`` of target points ``(N, 2)`` (x, y)."""
        return self._project(self.H, self.centre, self.k, self.f0, as_points(panel_xy))

    @classmethod
    def from_estimate(cls, src: object, dst: object, *, centre: tuple[float, float] | None = None,
                      radial_terms: int = 3) -> "LensPlaneModel | FailedEstimation":
        """Least-squares fit of ``dst ≈ model(src)``; ``src`` target (x, y), ``dst`` camera (x, y).

        ``centre`` is the start of the distortion centre (default: the points' mean);
        ``radial_terms`` 0 to 3 (0: a plain homography). Returns :class:`FailedEstimation` with
        fewer than 10 points or degenerate (collinear) ones.
        """
        from scipy.optimize import least_squares

        nk = int(radial_terms)
        if not 0 <= nk <= 3:
            raise InvalidInputError(f"radial_terms must be 0 to 3, got {radial_terms!r}")
        X, Y = as_points(src, "src"), as_points(dst, "dst")
        ok = np.isfinite(X).all(1) & np.isfinite(Y).all(1)
        X, Y = X[ok], Y[ok]
        if len(X) < 10:
            return FailedEstimation(f"a lens-plane model needs at least 10 points, got {len(X)}")
        # normalise both sides: Xn = (X - mx) / sx, Yn = (Y - my) / f0
        mx, sx = X.mean(axis=0), float(np.ptp(X, axis=0).max()) or 1.0
        my, f0 = Y.mean(axis=0), float(np.hypot(*np.ptp(Y, axis=0))) / 2 or 1.0
        Xn, Yn = (X - mx) / sx, (Y - my) / f0
        H0 = Homography.from_estimate(Xn, Yn)
        if not H0:
            return FailedEstimation("the points are degenerate (collinear); no start homography")
        c0 = np.zeros(2) if centre is None else (np.asarray(centre, np.float64) - my) / f0
        # with no radial term the centre is not identifiable: a plain homography
        p0 = np.concatenate([H0.matrix.ravel()[:8], c0, np.zeros(nk)]) if nk else \
            H0.matrix.ravel()[:8].copy()

        def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            k = np.zeros(3)
            k[:nk] = p[10:]
            return np.append(p[:8], 1.0).reshape(3, 3), (p[8:10] if nk else c0), k

        def fun(p: np.ndarray) -> np.ndarray:
            H, c, k = unpack(p)
            return (cls._project(H, c, k, 1.0, Xn) - Yn).ravel()

        res = least_squares(fun, p0, method="lm", xtol=1e-10, ftol=1e-10, max_nfev=150)
        Hn, cn, k = unpack(res.x)
        # back to pixels: Y = my + f0 Yn, Xn = (X - mx) / sx
        Ty = np.array([[f0, 0, my[0]], [0, f0, my[1]], [0, 0, 1.0]])
        Tx = np.array([[1 / sx, 0, -mx[0] / sx], [0, 1 / sx, -mx[1] / sx], [0, 0, 1.0]])
        return cls(Ty @ Hn @ Tx, tuple(my + f0 * cn), tuple(k), f0)

    def jacobian(self, panel_xy: object) -> np.ndarray:
        """``(N, 2, 2)`` d(camera)/d(target), central differences."""
        return numeric_jacobian(self, as_points(panel_xy), _JAC_STEP)

    def inverse(self, camera_xy: object, *, tol: float = 1e-9, max_iter: int = 50) -> np.ndarray:
        """Target (x, y) of camera points, by damped Newton from the homography part."""
        return newton_inverse(self, self.jacobian, Homography(self.H), as_points(camera_xy),
                              tol=tol, max_iter=max_iter)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``H`` (3, 3), ``centre`` (2,), ``k`` (3,)."""
        return {"H": self.H.copy(), "centre": self.centre.copy(), "k": self.k.copy()}

    def params(self) -> dict[str, Any]:
        """Model, version and the scale ``f0``."""
        return {"model": "LensPlaneModel", "version": 1, "f0": self.f0}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any],
                    spec: object = None) -> "LensPlaneModel":
        """Rebuild from :meth:`to_arrays` and :meth:`params`."""
        check_params(params, "LensPlaneModel")
        try:
            return cls(arrays["H"], tuple(arrays["centre"]), tuple(arrays["k"]), params["f0"])
        except KeyError as exc:
            raise InvalidInputError(f"LensPlaneModel arrays/params lack {exc}") from None

    def __repr__(self) -> str:
        return (f"LensPlaneModel(centre=({self.centre[0]:.1f}, {self.centre[1]:.1f}), "
                f"k=({self.k[0]:.4g}, {self.k[1]:.4g}, {self.k[2]:.4g}), f0={self.f0:.1f})")


class LensSplineModel(PanelToCamera):
    """A :class:`LensPlaneModel` plus a thin-plate-spline correction on the dot grid.

    The lens model takes the camera; the spline (:class:`scipy.interpolate.RBFInterpolator`,
    thin-plate kernel, in target coordinates) takes what a flat-target model cannot: a sheet of
    paper that is not quite flat. Its smoothing is chosen by 5-fold cross-validation over the
    fitted dots. The spline is rebuilt from the training points and their lens residuals, which
    is what :meth:`to_arrays` keeps.
    """

    def __init__(self, lens: LensPlaneModel, points: np.ndarray, residuals: np.ndarray,
                 smoothing: float, radial_terms: int) -> None:
        from scipy.interpolate import RBFInterpolator

        self.lens, self.smoothing = lens, float(smoothing)
        self.radial_terms = int(radial_terms)
        self.points = np.asarray(points, dtype=np.float64)
        self.lens_residuals = np.asarray(residuals, dtype=np.float64)
        self.spline = RBFInterpolator(self.points, self.lens_residuals,
                                      kernel="thin_plate_spline", smoothing=self.smoothing)

    @classmethod
    def from_estimate(cls, src: object, dst: object, *,
                      smoothings: tuple[float, ...] = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 1e3),
                      radial_terms: tuple[int, ...] = (0, 1, 2, 3),
                      ) -> "LensSplineModel | FailedEstimation":
        """Fit to ``src`` target (x, y) → ``dst`` camera (x, y), both ``(N, 2)``.

        The number of radial terms (0: a plain homography) and the spline's smoothing are both
        chosen by 5-fold cross-validation over the given points (seeded, so repeatable).
        Returns :class:`FailedEstimation` when a lens-plane fit fails (too few or degenerate points).
        """
        from scipy.interpolate import RBFInterpolator

        X, Y = as_points(src, "src"), as_points(dst, "dst")
        fold = np.random.default_rng(0).permutation(len(X)) % 5
        best = None
        for nk in radial_terms:
            err = np.zeros(len(smoothings))
            for f in range(5):
                t = fold != f
                lens = LensPlaneModel.from_estimate(X[t], Y[t], radial_terms=nk)
                if not lens:
                    return lens
                R = Y[t] - lens(X[t])
                Rv = Y[~t] - lens(X[~t])
                for n, sm in enumerate(smoothings):
                    rb = RBFInterpolator(X[t], R, kernel="thin_plate_spline", smoothing=sm)
                    err[n] += float(((rb(X[~t]) - Rv) ** 2).sum())
            n = int(np.argmin(err))
            if best is None or err[n] < best[0]:
                best = (err[n], nk, smoothings[n])
        _, nk, sm = best
        lens = LensPlaneModel.from_estimate(X, Y, radial_terms=nk)
        if not lens:
            return lens
        return cls(lens, X, Y - lens(X), sm, nk)

    def __call__(self, panel_xy: object) -> np.ndarray:
        """Camera (x, y) ``(N, 2)`` of target points ``(N, 2)`` (x, y)."""
        p = as_points(panel_xy)
        return self.lens(p) + self.spline(p)

    def jacobian(self, panel_xy: object) -> np.ndarray:
        """``(N, 2, 2)`` d(camera)/d(target), central differences."""
        return numeric_jacobian(self, as_points(panel_xy), _JAC_STEP)

    def inverse(self, camera_xy: object, *, tol: float = 1e-9, max_iter: int = 50) -> np.ndarray:
        """Target (x, y) of camera points, by damped Newton from the lens' homography."""
        return newton_inverse(self, self.jacobian, Homography(self.lens.H), as_points(camera_xy),
                              tol=tol, max_iter=max_iter)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The lens' arrays (prefixed ``lens_``) and the spline's training points and values."""
        out = {f"lens_{k}": v for k, v in self.lens.to_arrays().items()}
        out.update(spline_points=self.points.copy(), spline_values=self.lens_residuals.copy())
        return out

    def params(self) -> dict[str, Any]:
        """Model, version, smoothing, radial terms and the lens' parameters."""
        return {"model": "LensSplineModel", "version": 1, "smoothing": self.smoothing,
                "radial_terms": self.radial_terms, "lens": self.lens.params()}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any],
                    spec: object = None) -> "LensSplineModel":
        """Rebuild from :meth:`to_arrays` and :meth:`params`."""
        check_params(params, "LensSplineModel")
        try:
            lens = LensPlaneModel.from_arrays(
                {k[len("lens_"):]: v for k, v in arrays.items() if k.startswith("lens_")},
                params["lens"])
            return cls(lens, arrays["spline_points"], arrays["spline_values"],
                       params["smoothing"], params["radial_terms"])
        except KeyError as exc:
            raise InvalidInputError(f"LensSplineModel arrays/params lack {exc}") from None

    def __repr__(self) -> str:
        return (f"LensSplineModel({self.lens!r}, radial_terms={self.radial_terms}, "
                f"smoothing={self.smoothing:g})")
