"""The global lens model: a homography plus OpenCV-style distortion, fitted robustly to every dot.

:class:`ParametricMap` is a homography followed by radial k1…k3 (rational k1…k6 where the BIC asks
for it), tangential p1 p2 and thin-prism s1…s4 distortion about a fitted centre, fitted by
Levenberg–Marquardt with Huber weights. :class:`~panelrectify.mapping.SmoothMap` builds on it.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from ..errors import InvalidInputError
from ..io import as_points
from ..pattern import DotGridSpec
from . import grid as _grid
from .homography import Homography
from .protocol import FailedEstimation, PanelToCamera, check_params, newton_inverse

__all__ = ["ParametricMap", "Radial"]

Radial = Literal["auto", "rational", "polynomial"]

# parameter layout of the lens model: H (8, h33 = 1) | centre (2) | k1..k6 | p1 p2 | s1..s4
_NH, _NC, _NK, _NP, _NS = 8, 2, 6, 2, 4
_IK = _NH + _NC
_IP = _IK + _NK
_IS = _IP + _NP
_NTHETA = _IS + _NS


def _lens_apply(theta: np.ndarray, pn: np.ndarray) -> np.ndarray:
    """Normalised panel (N, 2) → normalised camera (N, 2) under parameters ``theta``."""
    h = theta[:_NH]
    x, y = pn[:, 0], pn[:, 1]
    w = h[6] * x + h[7] * y + 1.0
    qx = (h[0] * x + h[1] * y + h[2]) / w
    qy = (h[3] * x + h[4] * y + h[5]) / w
    dx = qx - theta[_NH]
    dy = qy - theta[_NH + 1]
    r2 = dx * dx + dy * dy
    k = theta[_IK:_IP]
    num = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]))
    den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]))
    rad = num / den
    p1, p2 = theta[_IP], theta[_IP + 1]
    s = theta[_IS:]
    ux = dx * rad + 2 * p1 * dx * dy + p2 * (r2 + 2 * dx * dx) + r2 * (s[0] + s[1] * r2)
    uy = dy * rad + p1 * (r2 + 2 * dy * dy) + 2 * p2 * dx * dy + r2 * (s[2] + s[3] * r2)
    return np.stack([ux + theta[_NH], uy + theta[_NH + 1]], axis=1)


def _lens_jac(theta: np.ndarray, pn: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value ``(N, 2)``, d/dtheta ``(N, 2, P)`` and d/d(normalised panel) ``(N, 2, 2)``."""
    h = theta[:_NH]
    x, y = pn[:, 0], pn[:, 1]
    w = h[6] * x + h[7] * y + 1.0
    qx = (h[0] * x + h[1] * y + h[2]) / w
    qy = (h[3] * x + h[4] * y + h[5]) / w
    cx, cy = theta[_NH], theta[_NH + 1]
    dx, dy = qx - cx, qy - cy
    r2 = dx * dx + dy * dy
    k = theta[_IK:_IP]
    num = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]))
    den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]))
    rad = num / den
    dnum = k[0] + r2 * (2 * k[1] + 3 * k[2] * r2)
    dden = k[3] + r2 * (2 * k[4] + 3 * k[5] * r2)
    drad = (dnum * den - num * dden) / (den * den)
    p1, p2 = theta[_IP], theta[_IP + 1]
    s = theta[_IS:]
    ux = dx * rad + 2 * p1 * dx * dy + p2 * (r2 + 2 * dx * dx) + r2 * (s[0] + s[1] * r2)
    uy = dy * rad + p1 * (r2 + 2 * dy * dy) + 2 * p2 * dx * dy + r2 * (s[2] + s[3] * r2)
    n = len(x)
    val = np.stack([ux + cx, uy + cy], axis=1)
    sx = s[0] + 2 * s[1] * r2
    sy = s[2] + 2 * s[3] * r2
    Jd = np.empty((n, 2, 2))
    Jd[:, 0, 0] = rad + 2 * dx * dx * drad + 2 * p1 * dy + 6 * p2 * dx + 2 * sx * dx
    Jd[:, 0, 1] = 2 * dx * dy * drad + 2 * p1 * dx + 2 * p2 * dy + 2 * sx * dy
    Jd[:, 1, 0] = 2 * dx * dy * drad + 2 * p1 * dx + 2 * p2 * dy + 2 * sy * dx
    Jd[:, 1, 1] = rad + 2 * dy * dy * drad + 6 * p1 * dy + 2 * p2 * dx + 2 * sy * dy
    Jt = np.zeros((n, 2, _NTHETA))
    # homography: dq/dh, then through Jd
    dq = np.zeros((n, 2, _NH))
    dq[:, 0, 0], dq[:, 0, 1], dq[:, 0, 2] = x / w, y / w, 1 / w
    dq[:, 1, 3], dq[:, 1, 4], dq[:, 1, 5] = x / w, y / w, 1 / w
    dq[:, 0, 6], dq[:, 0, 7] = -qx * x / w, -qx * y / w
    dq[:, 1, 6], dq[:, 1, 7] = -qy * x / w, -qy * y / w
    Jt[:, :, :_NH] = np.einsum("nij,njk->nik", Jd, dq)
    Jt[:, :, _NH : _NH + 2] = np.eye(2)[None] - Jd
    r4 = r2 * r2
    r6 = r4 * r2
    for m, rp in enumerate((r2, r4, r6)):
        Jt[:, 0, _IK + m] = dx * rp / den
        Jt[:, 1, _IK + m] = dy * rp / den
        Jt[:, 0, _IK + 3 + m] = -dx * num * rp / (den * den)
        Jt[:, 1, _IK + 3 + m] = -dy * num * rp / (den * den)
    Jt[:, 0, _IP], Jt[:, 1, _IP] = 2 * dx * dy, r2 + 2 * dy * dy
    Jt[:, 0, _IP + 1], Jt[:, 1, _IP + 1] = r2 + 2 * dx * dx, 2 * dx * dy
    Jt[:, 0, _IS], Jt[:, 0, _IS + 1] = r2, r4
    Jt[:, 1, _IS + 2], Jt[:, 1, _IS + 3] = r2, r4
    Jq = np.empty((n, 2, 2))
    Jq[:, 0, 0] = (h[0] - qx * h[6]) / w
    Jq[:, 0, 1] = (h[1] - qx * h[7]) / w
    Jq[:, 1, 0] = (h[3] - qy * h[6]) / w
    Jq[:, 1, 1] = (h[4] - qy * h[7]) / w
    Jp = np.einsum("nij,njk->nik", Jd, Jq)
    return val, Jt, Jp


def _robust_lm(theta: np.ndarray, free: np.ndarray, pn: np.ndarray, qn: np.ndarray,
               wts: np.ndarray, c: float, max_iter: int = 100) -> tuple[np.ndarray, float]:
    """Levenberg–Marquardt with iteratively reweighted Huber weights (scale ``c``) per dot."""
    theta = theta.copy()

    def evaluate(th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        val, Jt, _ = _lens_jac(th, pn)
        r = (val - qn) * wts[:, None]
        e = np.sqrt((r * r).sum(axis=1))
        om = np.where(e <= c, 1.0, c / np.maximum(e, 1e-300))
        rho = np.where(e <= c, 0.5 * e * e, c * e - 0.5 * c * c)
        return r, Jt[:, :, free] * wts[:, None, None], om, rho.sum()

    r, J, om, cost = evaluate(theta)
    n_res = r.size
    mu = 1e-3
    for _ in range(max_iter):
        Jf = J.reshape(-1, J.shape[2])
        ow = np.repeat(om, 2)
        A = Jf.T @ (Jf * ow[:, None])
        g = Jf.T @ (r.ravel() * ow)
        dA = np.diag(A).copy()
        dA[dA <= 0] = 1e-30
        accepted = False
        for _ in range(12):
            try:
                delta = -np.linalg.solve(A + mu * np.diag(dA), g)
            except np.linalg.LinAlgError:
                mu *= 10
                continue
            tn = theta.copy()
            tn[free] += delta
            rn, Jn, omn, costn = evaluate(tn)
            if np.isfinite(costn) and costn <= cost:
                accepted = True
                break
            mu *= 4
        if not accepted:  # no descent possible: at a minimum (to machine precision)
            break
        gain = cost - costn
        step = np.abs(delta).max()
        theta, r, J, om, cost = tn, rn, Jn, omn, costn
        mu = max(mu / 3, 1e-12)
        # stop when an iteration gains less than Δχ² = 0.1 (in units of the residual variance):
        # further creeping along the near-degenerate directions of a mild lens (distortion centre
        # vs tangential terms) changes the map by far less than the noise
        if gain < max(1e-9 * cost, 0.05 * cost / n_res) or step < 1e-13:
            break
    return theta, cost


def _free_mask(stage: int) -> np.ndarray:
    """Stage 0: H, centre, k1 k2; 1: + k3, p1 p2, s1…s4 (polynomial); 2: + k4…k6 (rational)."""
    free = np.zeros(_NTHETA, dtype=bool)
    free[: _NH + _NC] = True
    free[_IK : _IK + (2 if stage == 0 else 3)] = True
    if stage >= 1:
        free[_IP:] = True
    if stage >= 2:
        free[_IK + 3 : _IP] = True
    return free


class ParametricMap(PanelToCamera):
    """A homography plus parametric lens distortion, panel (x, y) → camera (x, y).

    ``camera = c0 + f · D(H(p̂))`` with normalised panel ``p̂ = (p - a) / b``, a homography ``H``
    to normalised pinhole camera coordinates, and OpenCV's distortion ``D`` about a fitted centre
    ``(cx, cy)``: rational radial ``(1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)``,
    tangential ``p1, p2`` and thin prism ``s1…s4`` (OpenCV's 14-coefficient model less the tilt,
    which a plane-to-plane homography already holds). ``radial="polynomial"`` fixes k4…k6 at 0.

    Examples
    --------
    >>> from panelrectify.pattern import DotGridSpec
    >>> spec = DotGridSpec.for_panel(width=640, height=480, pitch=40, dot=3)
    >>> cam = (1.27 * spec.dot_centers() + 3.0).reshape(spec.rows, spec.cols, 2)
    >>> m = ParametricMap.from_estimate(spec, cam)
    >>> bool(np.abs(m([[100.0, 200.0]]) - [[130.0, 257.0]]).max() < 1e-6)
    True
    """

    def __init__(self, spec: DotGridSpec, theta: np.ndarray, norm: dict[str, float], *,
                 radial: Literal["rational", "polynomial"] = "rational") -> None:
        self.spec = _grid.check_spec(spec)
        self.theta = np.array(theta, dtype=np.float64)
        if self.theta.shape != (_NTHETA,) or not np.isfinite(self.theta).all():
            raise InvalidInputError(
                f"theta must be {_NTHETA} finite values, got shape {self.theta.shape}"
            )
        self.theta.setflags(write=False)
        self.norm = {k: float(norm[k]) for k in ("ax", "ay", "b", "cx", "cy", "f")}
        self.radial = radial
        self.measured: np.ndarray | None = None
        self._start: Homography | None = None

    # ------------------------------------------------------------------ estimation
    @classmethod
    def from_estimate(
        cls,
        spec: DotGridSpec,
        camera_xy: object,
        *,
        sigma: object = None,
        radial: Radial = "auto",
        f_scale: float = 1.0,
    ) -> "ParametricMap | FailedEstimation":
        """Robust least-squares fit to every measured dot.

        Parameters
        ----------
        spec : DotGridSpec
        camera_xy : (rows, cols, 2) array_like of float
            Camera (x, y) per dot ((x, y), not numpy axis order), NaN where missing. Not modified.
        sigma : None, float or (rows, cols) array_like of float
            Per-dot 1-σ position noise, camera px; residuals are weighted by ``1/sigma``.
        radial : {"auto", "rational", "polynomial"}
            Rational k1…k6 or polynomial k1…k3 radial term; ``"auto"`` fits the polynomial and
            keeps the rational terms only where they lower the BIC (the fitted model's
            ``radial`` says which).
        f_scale : float
            Soft-L1 loss scale, camera px: residuals well above it count linearly, not squared.

        Returns
        -------
        ParametricMap or FailedEstimation
            Failure with fewer than 30 measured dots, or when the fit does not converge.
        """
        xy, measured, sig = _grid.check_dot_grid(spec, camera_xy, sigma)
        if radial not in ("auto", "rational", "polynomial"):
            raise InvalidInputError(
                f"radial must be 'auto', 'rational' or 'polynomial', got {radial!r}"
            )
        if not f_scale > 0:
            raise InvalidInputError(f"f_scale must be > 0 camera px, got {f_scale!r}")
        return cls.fit_dots(spec, xy, measured, sig, radial=radial, f_scale=f_scale)

    @classmethod
    def fit_dots(cls, spec: DotGridSpec, xy: np.ndarray, measured: np.ndarray,
                 sig: np.ndarray | None, *, radial: Radial, f_scale: float,
                 theta0: np.ndarray | None = None, norm: dict[str, float] | None = None,
                 ) -> "ParametricMap | FailedEstimation":
        """The fit of :meth:`from_estimate` on arrays already checked by ``check_dot_grid``.

        ``measured`` selects the dots used; ``theta0`` and ``norm`` (both from an earlier fit)
        restart the fit there, as :class:`~panelrectify.mapping.SmoothMap` does after rejecting
        dots.
        """
        n = int(measured.sum())
        if n == 0:
            return FailedEstimation("all dots are missing (NaN): nothing to fit a lens model to")
        if n < 30:
            return FailedEstimation(
                f"a lens model needs at least 30 measured dots, got {n} of {spec.n_dots}"
            )
        src = spec.dot_centers()[measured.ravel()]
        dst = xy.reshape(-1, 2)[measured.ravel()]
        if norm is None:
            x0, y0, x1, y1 = spec.grid_bounds()
            lo, hi = dst.min(axis=0), dst.max(axis=0)
            norm = {
                "ax": (x0 + x1) / 2, "ay": (y0 + y1) / 2,
                "b": 0.5 * math.hypot(x1 - x0, y1 - y0),
                "cx": float((lo[0] + hi[0]) / 2), "cy": float((lo[1] + hi[1]) / 2),
                "f": float(0.5 * math.hypot(*(hi - lo))),
            }
        pn = (src - [norm["ax"], norm["ay"]]) / norm["b"]
        qn = (dst - [norm["cx"], norm["cy"]]) / norm["f"]
        wts = np.ones(n) if sig is None else 1.0 / sig[measured]
        wts = wts / np.median(wts)
        if theta0 is None:
            Hm = _grid.fast_homography(pn, qn)
            if Hm is None:
                return FailedEstimation("the dots are degenerate (collinear or repeated)")
            H = Homography(Hm)
            theta0 = np.zeros(_NTHETA)
            theta0[:_NH] = H.matrix.ravel()[:8]
            c = H(np.zeros((1, 2)))[0]
            theta0[_NH : _NH + 2] = c
            theta, _ = _robust_lm(theta0, _free_mask(0), pn, qn, wts, f_scale / norm["f"])
        else:
            theta = np.array(theta0, dtype=np.float64)
        fs = f_scale / norm["f"]
        theta[_IK + 3 : _IP] = 0.0
        theta, cost = _robust_lm(theta, _free_mask(1), pn, qn, wts, fs)
        if radial in ("auto", "rational"):
            # the rational terms are nearly degenerate with k1…k3 on a mild lens: a few
            # iterations, kept only if they pay for themselves (BIC on the robust cost)
            th2, cost2 = _robust_lm(theta, _free_mask(2), pn, qn, wts, fs, max_iter=25)
            n_res = 2 * n
            bic_gain = (cost - cost2) / max(cost / n_res, 1e-300) - 1.5 * 3 * math.log(n_res)
            if radial == "rational" or bic_gain > 0:
                theta, radial = th2, "rational"
            else:
                radial = "polynomial"
        if not np.isfinite(theta).all():
            return FailedEstimation("the lens fit diverged (non-finite parameters)")
        m = cls(spec, theta, norm, radial=radial)
        m.measured = measured.copy()
        return m

    # ------------------------------------------------------------------ evaluation
    def __call__(self, panel_xy: object) -> np.ndarray:
        """Camera (x, y) of panel points ``(N, 2)`` (x, y); defined everywhere (NaN in → NaN out)."""
        p = as_points(panel_xy)
        nm = self.norm
        pn = (p - [nm["ax"], nm["ay"]]) / nm["b"]
        return _lens_apply(self.theta, pn) * nm["f"] + [nm["cx"], nm["cy"]]

    def eval_grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """``(len(ys), len(xs), 2)`` exact camera (x, y) on the tensor grid of panel ``xs`` × ``ys``."""
        X, Y = np.meshgrid(xs, ys)
        return self(np.stack([X.ravel(), Y.ravel()], axis=1)).reshape(len(ys), len(xs), 2)

    def _pn(self, p: np.ndarray) -> np.ndarray:
        nm = self.norm
        return (p - [nm["ax"], nm["ay"]]) / nm["b"]

    def jacobian(self, panel_xy: object) -> np.ndarray:
        """``(N, 2, 2)`` d(camera)/d(panel) at panel points ((x, y), not numpy axis order)."""
        _, _, Jp = _lens_jac(np.asarray(self.theta), self._pn(as_points(panel_xy)))
        return Jp * (self.norm["f"] / self.norm["b"])

    def theta_jacobian(self, panel_xy: object) -> np.ndarray:
        """``(N, 2, P)`` d(camera)/d(theta) at panel points, camera px per parameter unit."""
        _, Jt, _ = _lens_jac(np.asarray(self.theta), self._pn(as_points(panel_xy)))
        return Jt * self.norm["f"]

    def free_parameters(self) -> np.ndarray:
        """Bool mask of the parameters the fit adjusts."""
        return _free_mask(2 if self.radial == "rational" else 1)

    def inverse(self, camera_xy: object, *, tol: float = 1e-9, max_iter: int = 50) -> np.ndarray:
        """Panel (x, y) of camera points ``(N, 2)`` by damped Newton from the homography part."""
        q = as_points(camera_xy)
        return newton_inverse(self, self.jacobian, self.start_homography(), q, tol=tol,
                              max_iter=max_iter)

    def start_homography(self) -> Homography:
        """Homography fitted to the model on the dot grid (the start of :meth:`inverse`; cached)."""
        if self._start is None:
            c = self.spec.dot_centers()
            Hm = _grid.fast_homography(c, self(c))
            self._start = Homography(np.eye(3) if Hm is None else Hm)
        return self._start

    def dense_map(self, panel_shape: tuple[int, int], *, dtype: type = np.float32,
                  step: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera (x, y) of every panel pixel; ``valid`` where the measured grid supports it.

        Evaluated exactly on a coarse grid (every ``step`` px) and interpolated by a
        tensor-product cubic spline (error < 1e-5 px for lens-like maps, see the tests).
        """
        return _grid.dense_via_coarse(self, self.measured, panel_shape, dtype, step)

    # ------------------------------------------------------------------ serialisation
    def to_arrays(self) -> dict[str, np.ndarray]:
        """``theta`` and, once fitted, ``measured``."""
        a = {"theta": np.array(self.theta)}
        if self.measured is not None:
            a["measured"] = self.measured.copy()
        return a

    def params(self) -> dict[str, Any]:
        """Model, version, radial form and the normalisation of both coordinate frames."""
        return {"model": "ParametricMap", "version": 1, "radial": self.radial,
                "norm": dict(self.norm)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any],
                    spec: DotGridSpec) -> "ParametricMap":
        """Rebuild from :meth:`to_arrays` / :meth:`params` and the pattern spec."""
        check_params(params, "ParametricMap")
        try:
            m = cls(spec, arrays["theta"], params["norm"], radial=params["radial"])
        except KeyError as exc:
            raise InvalidInputError(f"ParametricMap arrays/params lack {exc}") from None
        if "measured" in arrays:
            meas = np.asarray(arrays["measured"], dtype=bool)
            if meas.shape != (spec.rows, spec.cols):
                raise InvalidInputError(
                    f"measured must have shape {(spec.rows, spec.cols)}, got {meas.shape}"
                )
            m.measured = meas.copy()
        return m

    def __repr__(self) -> str:
        k = self.theta[_IK:_IP]
        n = "?" if self.measured is None else int(self.measured.sum())
        return (f"ParametricMap(radial={self.radial!r}, k=[{', '.join(f'{v:.4g}' for v in k)}], "
                f"p=[{self.theta[_IP]:.3g}, {self.theta[_IP + 1]:.3g}], fitted to {n} dots)")


