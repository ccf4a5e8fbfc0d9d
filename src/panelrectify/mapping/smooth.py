"""Accuracy beyond the paper: a global lens model plus a smooth non-parametric residual.

:class:`ParametricMap` is a homography followed by OpenCV-style lens distortion (radial k1…k3, or
rational k1…k6 where the BIC asks for it, tangential p1 p2, thin prism s1…s4) about a fitted
centre, fitted to all dots by Levenberg–Marquardt with Huber weights.

:class:`SmoothMap` adds to it a C² residual field: a penalised (Whittaker / discrete P-spline)
smoother of the residuals on the dot grid, interpolated between dots by a tensor-product cubic
spline; penalty order (2…4) and strength are chosen by exact leave-one-dot-out cross-validation,
with "no residual field" as one candidate, so that it is never worse than the lens model alone
on a lens the model holds. Dots with large studentised residuals are rejected and reported.
:meth:`SmoothMap.map_uncertainty` propagates the dot noise linearly (checked by Monte Carlo).

Measured at full size (96×54 dots, pitch 40, simulator presets, dot noise 0.02 camera px; see
``python -m panelrectify.mapping._bench``): RMS map error inside the grid 0.0007–0.0009 panel px
on the lenses the model holds (paper, barrel, fisheye) and 0.0058 with a 0.3 px lens ripple
(mustache), against 0.015–0.040 for the per-cell bilinear map.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..errors import InvalidInputError
from ..pattern import DotGridSpec
from . import _grid
from .bilinear import newton_inverse
from .homography import FailedEstimation, Homography, as_points

__all__ = ["ParametricMap", "SmoothMap", "RejectedDot"]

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


class ParametricMap:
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
        self._dot_res: np.ndarray | None = None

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
        return cls._fit(spec, xy, measured, sig, radial=radial, f_scale=f_scale)

    @classmethod
    def _fit(cls, spec: DotGridSpec, xy: np.ndarray, measured: np.ndarray,
             sig: np.ndarray | None, *, radial: Radial, f_scale: float,
             theta0: np.ndarray | None = None, norm: dict[str, float] | None = None,
             ) -> "ParametricMap | FailedEstimation":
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
        r = np.full((spec.rows, spec.cols), np.nan)
        r[measured] = np.sqrt(((m(src) - dst) ** 2).sum(axis=1))
        m._dot_res = r
        return m

    # ------------------------------------------------------------------ evaluation
    def __call__(self, points: object) -> np.ndarray:
        """Camera (x, y) of panel points ``(N, 2)`` (x, y); defined everywhere (NaN in → NaN out)."""
        p = as_points(points)
        nm = self.norm
        pn = (p - [nm["ax"], nm["ay"]]) / nm["b"]
        return _lens_apply(self.theta, pn) * nm["f"] + [nm["cx"], nm["cy"]]

    def _eval_grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        X, Y = np.meshgrid(xs, ys)
        return self(np.stack([X.ravel(), Y.ravel()], axis=1)).reshape(len(ys), len(xs), 2)

    def _pn(self, p: np.ndarray) -> np.ndarray:
        nm = self.norm
        return (p - [nm["ax"], nm["ay"]]) / nm["b"]

    def jacobian(self, points: object) -> np.ndarray:
        """``(N, 2, 2)`` d(camera)/d(panel) at panel points ((x, y), not numpy axis order)."""
        _, _, Jp = _lens_jac(np.asarray(self.theta), self._pn(as_points(points)))
        return Jp * (self.norm["f"] / self.norm["b"])

    def theta_jacobian(self, points: object) -> np.ndarray:
        """``(N, 2, P)`` d(camera)/d(theta) at panel points, camera px per parameter unit."""
        _, Jt, _ = _lens_jac(np.asarray(self.theta), self._pn(as_points(points)))
        return Jt * self.norm["f"]

    def free_parameters(self) -> np.ndarray:
        """Bool mask of the parameters the fit adjusts."""
        return _free_mask(2 if self.radial == "rational" else 1)

    def inverse(self, points: object, *, tol: float = 1e-9, max_iter: int = 50) -> np.ndarray:
        """Panel (x, y) of camera points ``(N, 2)`` by damped Newton from the homography part."""
        q = as_points(points)
        return newton_inverse(self, self.jacobian, self._h_init(), q, tol=tol, max_iter=max_iter)

    def _h_init(self) -> Homography:
        """Homography fitted to the model on the dot grid (starting point of the inverse)."""
        if not hasattr(self, "_H0"):
            c = self.spec.dot_centers()
            Hm = _grid.fast_homography(c, self(c))
            self._H0 = Homography(np.eye(3) if Hm is None else Hm)
        return self._H0

    def residuals(self, src: object, dst: object) -> np.ndarray:
        """Euclidean ``|model(src) - dst|`` per point, camera px."""
        return np.sqrt(((self(src) - as_points(dst, "dst")) ** 2).sum(axis=1))

    def dot_residuals(self) -> np.ndarray | None:
        """``(rows, cols)`` in-sample residuals at the measured dots of the fit, camera px."""
        return None if self._dot_res is None else self._dot_res.copy()

    def dense_map(self, panel_shape: tuple[int, int], *, dtype: type = np.float32,
                  step: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera (x, y) of every panel pixel; ``valid`` where the measured grid supports it.

        Evaluated exactly on a coarse grid (every ``step`` px) and interpolated by a
        tensor-product cubic spline (error < 1e-5 px for lens-like maps, see the tests).
        """
        return _dense_via_coarse(self, self.measured, panel_shape, dtype, step)

    # ------------------------------------------------------------------ serialisation
    def to_arrays(self) -> dict[str, np.ndarray]:
        a = {"theta": np.array(self.theta)}
        if self.measured is not None:
            a["measured"] = self.measured.copy()
        return a

    def params(self) -> dict[str, Any]:
        return {"model": "ParametricMap", "version": 1, "radial": self.radial,
                "norm": dict(self.norm)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any],
                    spec: DotGridSpec) -> "ParametricMap":
        _check_params(params, "ParametricMap")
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


def _check_params(params: dict[str, Any], model: str) -> None:
    if not isinstance(params, dict) or params.get("model") != model or params.get("version") != 1:
        got = params.get("model") if isinstance(params, dict) else type(params).__name__
        raise InvalidInputError(f"params describe {got!r}, expected {model!r} version 1")


def _num_jacobian(model: Any, p: np.ndarray, step: float) -> np.ndarray:
    J = np.empty((len(p), 2, 2))
    for c in range(2):
        d = np.zeros(2)
        d[c] = step
        J[:, :, c] = (model(p + d) - model(p - d)) / (2 * step)
    return J


def _coarse_nodes(n: int, step: int) -> np.ndarray:
    nodes = np.arange(0, n, step, dtype=np.float64)
    if nodes[-1] != n - 1:
        nodes = np.append(nodes, n - 1.0)
    if len(nodes) < 4:
        nodes = np.linspace(0, n - 1, 4)
    return nodes


def _dense_via_coarse(model: Any, support_of: np.ndarray | None, panel_shape: object,
                      dtype: type, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h, w = _grid.check_panel_shape(panel_shape)
    dtype = _grid.check_float_dtype(dtype)
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 1:
        raise InvalidInputError(f"step must be a positive integer (panel px), got {step!r}")
    xs, ys = _coarse_nodes(w, int(step)), _coarse_nodes(h, int(step))
    vals = model._eval_grid(xs, ys)
    gs = _grid.GridSpline(xs, ys, vals)
    spec = model.spec
    if support_of is None:
        cell_ok = np.ones((spec.rows - 1, spec.cols - 1), dtype=bool)
    else:
        cell_ok = _grid.cell_ok_from_support(_grid.support_mask(support_of))
    cx, _ = _grid.cell_index(np.arange(w), spec.origin_x, spec.pitch_x, spec.cols)
    cy, _ = _grid.cell_index(np.arange(h), spec.origin_y, spec.pitch_y, spec.rows)
    (mx, my), valid = gs.grid_masked(w, h, cell_ok, cy.astype(np.int64), cx.astype(np.int64),
                                     dtype)
    return mx, my, valid


# ====================================================================================== smoother
class _GridSmoother:
    """Whittaker smoother (discrete P-spline) on the ``rows × cols`` dot grid.

    Minimises ``Σ w_k |r_k - z_k|² + λ (|D_x^d Z|² + |D_y^d Z|² + Σ_m c_m (l_mᵀ z)²)`` with d-th
    order differences along rows and columns (scaled so that λ is per pitch of the finer axis).
    On the complete grid with unit weights the hat matrix ``S = (I + λP)⁻¹`` is diagonal in the
    Kronecker eigenbasis of the two 1-D penalties, so smoothing, leverages and traces cost two
    small matrix products.

    The row/column penalty alone leaves every tensor polynomial ``x^a y^b`` with a, b < d
    unpenalised, e.g. ``x⁵y⁵`` for d = 6, which lets the corners swing with the corner dots' noise.
    The terms ``l_m`` (the tensor products of discrete orthogonal polynomials of degrees a, b < d
    with a + b ≥ d, which are eigenvectors of both 1-D penalties) are therefore penalised like the
    lowest oscillating mode: the null space becomes the polynomials of total degree < d, as for a
    thin-plate penalty, and the eigenbasis is unchanged.
    """

    def __init__(self, rows: int, cols: int, pitch_x: float, pitch_y: float, order: int) -> None:
        self.rows, self.cols, self.order = rows, cols, order
        pref = min(pitch_x, pitch_y)
        self.Px = self._penalty(cols, order) * (pref / pitch_x) ** (2 * order)
        self.Py = self._penalty(rows, order) * (pref / pitch_y) ** (2 * order)
        self.ex, self.Ux = self._eig(self.Px, order)
        self.ey, self.Uy = self._eig(self.Py, order)
        self.E = self.ey[:, None] + self.ex[None, :]
        c = self.ex[order] + self.ey[order]
        modes = [(i, j) for i in range(order) for j in range(order) if i + j >= order]
        for i, j in modes:
            self.E[i, j] = c
        self.extra = modes
        self.extra_c = c
        self.Ux2, self.Uy2 = self.Ux**2, self.Uy**2
        self._P: sp.csc_array | None = None

    @staticmethod
    def _eig(P: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
        """Eigenpairs with the null space spanned by orthonormal polynomials of degree 0..d-1."""
        e, U = np.linalg.eigh(P)
        n = len(P)
        t = np.linspace(-1.0, 1.0, n)
        Q, _ = np.linalg.qr(np.vander(t, d, increasing=True))
        Q *= np.sign(Q[-1])[None, :]  # deterministic signs
        U = U.copy()
        U[:, :d] = Q
        e = np.clip(e, 0.0, None)
        e[:d] = 0.0
        return e, U

    @staticmethod
    def _penalty(n: int, d: int) -> np.ndarray:
        D = np.diff(np.eye(n), d, axis=0)
        return D.T @ D

    def gains(self, lam: float) -> np.ndarray:
        """Eigenvalues of the hat matrix; λ = inf means no residual field at all (S = 0)."""
        if math.isinf(lam):
            return np.zeros_like(self.E)
        return 1.0 / (1.0 + lam * self.E)

    def to_eig(self, R: np.ndarray) -> np.ndarray:
        """``(rows, cols, C)`` → eigen coefficients ``(rows, cols, C)``."""
        return np.einsum("bi,bac,aj->ijc", self.Uy, R, self.Ux, optimize=True)

    def from_eig(self, T: np.ndarray) -> np.ndarray:
        return np.einsum("bi,ijc,aj->bac", self.Uy, T, self.Ux, optimize=True)

    def smooth(self, R: np.ndarray, lam: float) -> np.ndarray:
        """Complete-grid, unit-weight smoothing of ``(rows, cols, C)``."""
        return self.from_eig(self.to_eig(R) * self.gains(lam)[:, :, None])

    def leverage(self, lam: float) -> np.ndarray:
        """``(rows, cols)`` diagonal of the complete-grid hat matrix."""
        return self.Uy2 @ self.gains(lam) @ self.Ux2.T

    def penalty_matrix(self) -> sp.csc_array:
        if self._P is None:
            Ix = sp.identity(self.cols, format="csr")
            Iy = sp.identity(self.rows, format="csr")
            P = sp.kron(Iy, sp.csr_array(self.Px)) + sp.kron(sp.csr_array(self.Py), Ix)
            self._P = sp.csc_array(P)
        return self._P

    def solve_weighted(self, R: np.ndarray, w: np.ndarray, lam: float) -> np.ndarray:
        """``(W + λP)⁻¹ W r`` for ``R (rows, cols, C)`` with per-dot weights ``w (rows, cols)``."""
        if math.isinf(lam):
            return np.zeros_like(R)
        if np.all(w == 1.0):
            return self.smooth(R, lam)
        n = self.rows * self.cols
        A = sp.diags_array(w.ravel()) + lam * self.penalty_matrix()
        rhs = (np.nan_to_num(R) * w[:, :, None]).reshape(n, -1)
        try:
            lu = splu(sp.csc_array(A))
        except RuntimeError:  # singular: the observed dots do not pin the penalty's null space
            lu = splu(sp.csc_array(A + 1e-9 * sp.identity(n)))
        x = lu.solve(rhs)
        if self.extra:
            # Woodbury for the low-rank extra penalty λ c L Lᵀ
            L = np.stack([np.outer(self.Uy[:, i], self.Ux[:, j]).ravel() for i, j in self.extra],
                         axis=1)
            AL = lu.solve(L)
            M = np.eye(L.shape[1]) / (lam * self.extra_c) + L.T @ AL
            x = x - AL @ np.linalg.solve(M, L.T @ x)
        return x.reshape(R.shape)


@functools.lru_cache(maxsize=32)
def _smoother(rows: int, cols: int, pitch_x: float, pitch_y: float, order: int) -> _GridSmoother:
    """Cached smoother (its eigendecomposition depends only on the grid and the order)."""
    return _GridSmoother(rows, cols, pitch_x, pitch_y, order)


def _choose_smoothing(smoothers: dict[int, _GridSmoother], R: np.ndarray, w: np.ndarray,
                      lams: np.ndarray) -> tuple[int, float, float]:
    """(order, λ, CV score) minimising the leave-one-dot-out error over the observed dots.

    λ = inf in ``lams`` (no residual field, the lens model alone; in the default candidates) lets
    the smoother add no noise on a lens the model holds.

    The leave-one-out residual of a linear smoother is ``(r_k - z_k) / (1 - h_kk)``; ``z`` and
    ``h`` are those of the complete grid with the missing dots imputed (``R`` holds the imputed
    values there, ``w`` is 0).
    """
    obs = w > 0
    best = (min(smoothers), math.inf, math.inf)
    if np.isinf(lams).any():
        # no residual field (the lens model alone): the LOO residual is r itself
        best = (min(smoothers), math.inf, float((w * (R**2).sum(axis=2))[obs].sum() / w[obs].sum()))
    for d, sm in smoothers.items():
        T = sm.to_eig(R)
        for lam in lams[np.isfinite(lams)]:
            g = sm.gains(lam)
            Z = sm.from_eig(T * g[:, :, None])
            h = sm.Uy2 @ g @ sm.Ux2.T
            e2 = ((R - Z) ** 2).sum(axis=2) / np.maximum(1.0 - h, 1e-6) ** 2
            cv = float((w * e2)[obs].sum() / w[obs].sum())
            if cv < best[2] * (1 - 1e-9):
                best = (d, float(lam), cv)
    return best


@dataclass(frozen=True)
class RejectedDot:
    """A dot left out of the fit: grid index ``(i, j)``, flat index ``k``, residual (camera px).

    Also a read-only mapping (``dict(r)`` gives ``i, j, k, residual, reason``) for JSON reports.
    """

    i: int
    j: int
    k: int
    residual: float
    threshold: float = float("nan")

    @property
    def reason(self) -> str:
        return (f"residual {self.residual:.3g} camera px against the smooth map exceeds the "
                f"rejection threshold {self.threshold:.3g} px")

    def keys(self) -> tuple[str, ...]:
        return ("i", "j", "k", "residual", "reason")

    def __getitem__(self, key: str) -> Any:
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)


_LAMBDAS = 10.0 ** np.arange(-3.0, 10.01, 0.25)


class SmoothMap:
    """Global lens model plus a C² non-parametric residual: panel (x, y) → camera (x, y).

    ``model(p) = G(p) + s(p)``: ``G`` a robust :class:`ParametricMap` fitted to all dots; ``s``
    a tensor-product cubic spline through the values ``z`` of a penalised smoother of the
    residuals ``r = camera - G(panel)`` on the dot grid, with penalty order and strength chosen by
    leave-one-dot-out cross-validation.

    Examples
    --------
    >>> from panelrectify.pattern import DotGridSpec
    >>> spec = DotGridSpec.for_panel(width=640, height=480, pitch=40, dot=3)
    >>> p = spec.dot_centers()
    >>> cam = (1.27 * p + 2e-5 * p**2 + 3.0).reshape(spec.rows, spec.cols, 2)
    >>> m = SmoothMap.from_estimate(spec, cam)
    >>> q = np.array([[100.5, 200.25]])
    >>> bool(np.abs(m(q) - (1.27 * q + 2e-5 * q**2 + 3.0)).max() < 1e-4)
    True
    >>> bool(np.abs(m.inverse(m(q)) - q).max() < 1e-6)
    True

    Notes
    -----
    *Smoother.* ``z = argmin Σ w_k |r_k - z_k|² + λ (|D_x^d z|² + |D_y^d z|²)`` over all dots of
    the grid (missing dots have ``w = 0`` and are filled by the penalty), d ∈ ``orders``. With
    every dot present and equal weights the hat matrix is diagonal in the Kronecker eigenbasis
    of the 1-D penalties, which makes exact leave-one-out CV over a λ grid cheap; with missing
    dots or per-dot sigma the CV uses that complete-grid hat matrix with the missing residuals
    imputed (two passes) and the final fit is a sparse direct solve.

    *Robustness.* The lens fit uses a Huber loss; after the smoother, dots with a large
    studentised residual are rejected and everything is refitted without them. They are listed in
    :attr:`rejected` (:class:`RejectedDot`: index, residual, reason; ``dict(r)`` for a JSON
    report) and counted in the ``repr``; no warning is issued (the caller reports them).

    *Uncertainty.* For fixed smoothing the map is linear in the dot positions; see
    :meth:`map_uncertainty`.

    *Evaluation.* ``__call__`` evaluates exactly (float64); :meth:`dense_map` evaluates exactly
    on a coarse grid (every ``step`` panel px) and interpolates with a cubic spline, which costs
    < 1e-5 px (tested).
    """

    def __init__(self, spec: DotGridSpec, lens: ParametricMap, z: np.ndarray, *,
                 order: int, lam: float, measured: np.ndarray, sigma_hat: float,
                 weights: np.ndarray | None = None, rejected: tuple[RejectedDot, ...] = (),
                 cv_score: float = float("nan"), sigma_given: bool = False) -> None:
        self.spec = _grid.check_spec(spec)
        self.lens = lens
        self.z = np.array(z, dtype=np.float64)
        if self.z.shape != (spec.rows, spec.cols, 2) or not np.isfinite(self.z).all():
            raise InvalidInputError(
                f"z must be finite with shape {(spec.rows, spec.cols, 2)}, got {self.z.shape}"
            )
        self.order = int(order)
        self.lam = float(lam)
        self.measured = np.asarray(measured, dtype=bool).copy()
        if self.measured.shape != (spec.rows, spec.cols):
            raise InvalidInputError(
                f"measured must have shape {(spec.rows, spec.cols)}, got {self.measured.shape}"
            )
        self.sigma_hat = float(sigma_hat)
        self.sigma_given = bool(sigma_given)
        self.weights = None if weights is None else np.asarray(weights, dtype=np.float64).copy()
        self.rejected = tuple(rejected)
        self.cv_score = float(cv_score)
        x0, y0, _, _ = spec.grid_bounds()
        self._xs = x0 + spec.pitch_x * np.arange(spec.cols)
        self._ys = y0 + spec.pitch_y * np.arange(spec.rows)
        self._spline = _grid.GridSpline(self._xs, self._ys, self.z)
        self._unc: dict[str, Any] | None = None

    # ------------------------------------------------------------------ estimation
    @classmethod
    def from_estimate(
        cls,
        spec: DotGridSpec,
        camera_xy: object,
        *,
        sigma: object = None,
        radial: Radial = "auto",
        orders: tuple[int, ...] = (2, 3, 4),
        lambdas: object = None,
        reject_sigma: float = 6.0,
        reject_floor: float = 0.05,
        max_reject_rounds: int = 3,
    ) -> "SmoothMap | FailedEstimation":
        """Fit the lens model and the residual smoother to measured dot positions.

        Parameters
        ----------
        spec : DotGridSpec
            The pattern; dot ``(i, j)`` has panel centre ``spec.dot_centers()[j * cols + i]``.
        camera_xy : (rows, cols, 2) array_like of float
            Camera (x, y) per dot ((x, y), not numpy axis order), NaN where not found. Not
            modified.
        sigma : None, float or (rows, cols) array_like of float
            Per-dot 1-σ position noise (camera px, per axis). Weights the fits (``1/σ²``) and
            sets the noise level of :meth:`map_uncertainty`; by default the noise is estimated
            from the residuals.
        radial : {"auto", "rational", "polynomial"}
            Radial term of the lens model (see :class:`ParametricMap`).
        orders : tuple of int
            Difference orders of the roughness penalty to choose from (2: cubic-spline-like,
            3: quintic-like).
        lambdas : None or 1-D array_like of float
            Penalty strengths to choose from (default ``10**arange(-3, 10.01, 0.25)`` and
            ``inf``; ``inf`` means no residual field, the lens model alone).
        reject_sigma, reject_floor : float
            A dot is rejected when its studentised residual exceeds ``reject_sigma · σ̂`` (σ̂ the
            per-axis scale from the median; at 6σ a Gaussian dot is falsely rejected with
            probability 1.5e-8) and its residual exceeds ``reject_floor`` camera px.
        max_reject_rounds : int
            Rounds of rejection and refit.

        Returns
        -------
        SmoothMap or FailedEstimation
            Failure when fewer than 30 dots are measured, the measured dots span fewer than 4
            rows or columns, or the lens fit fails.
        """
        xy, measured, sig = _grid.check_dot_grid(spec, camera_xy, sigma)
        if radial not in ("auto", "rational", "polynomial"):
            raise InvalidInputError(f"radial must be 'auto', 'rational' or 'polynomial', got {radial!r}")
        orders = tuple(int(o) for o in orders)
        if not orders or any(o not in range(1, 7) for o in orders):
            raise InvalidInputError(f"orders must be a non-empty tuple of 1..6, got {orders!r}")
        lams = _LAMBDAS if lambdas is None else np.asarray(lambdas, dtype=np.float64).ravel()
        if lams.size == 0 or not (lams > 0).all():  # NaN fails too
            raise InvalidInputError(
                "lambdas must be a non-empty array of positive numbers (inf: no residual field)"
            )
        if lambdas is None:
            lams = np.append(lams, math.inf)
        if not reject_sigma > 0 or not reject_floor >= 0:
            raise InvalidInputError(
                f"reject_sigma must be > 0 and reject_floor >= 0, got {reject_sigma!r}, "
                f"{reject_floor!r}"
            )
        n = int(measured.sum())
        if n == 0:
            return FailedEstimation("all dots are missing (NaN): nothing to fit a map to")
        nr, nc = int(measured.any(axis=1).sum()), int(measured.any(axis=0).sum())
        if n < 30 or nr < 4 or nc < 4 or spec.rows < 4 or spec.cols < 4:
            return FailedEstimation(
                f"a smooth map needs at least 30 measured dots spanning 4 rows and 4 columns; "
                f"got {n} dots in {nr} rows and {nc} columns of a {spec.cols}x{spec.rows} grid"
            )
        if sig is None:
            w_dot = measured.astype(np.float64)
        else:
            s2 = np.where(measured, sig, np.inf) ** 2
            w_dot = np.where(measured, np.nanmin(s2[measured]) / s2, 0.0)
        smoothers = {d: _smoother(spec.rows, spec.cols, spec.pitch_x, spec.pitch_y, d)
                     for d in orders if min(spec.rows, spec.cols) > d + 1}
        if not smoothers:
            return FailedEstimation(f"the grid is too small for penalty orders {orders}")
        src = spec.dot_centers().reshape(spec.rows, spec.cols, 2)
        use = measured.copy()
        rejected: list[RejectedDot] = []
        lens: ParametricMap | FailedEstimation = ParametricMap._fit(
            spec, xy, use, sig, radial=radial, f_scale=1.0)
        if not lens:
            return lens
        for _round in range(max_reject_rounds + 1):
            w = np.where(use, w_dot, 0.0)
            R = np.zeros_like(xy)
            R[use] = xy[use] - lens(src[use])
            if use.all() and np.all(w == 1.0):
                d, lam, cv = _choose_smoothing(smoothers, R, w, lams)
                Z = smoothers[d].smooth(R, lam)
            else:
                d, lam, cv = _choose_smoothing(smoothers, R, w, lams)
                Z = smoothers[d].solve_weighted(R, w, lam)
                R_imp = np.where(use[:, :, None], R, Z)
                d, lam, cv = _choose_smoothing(smoothers, R_imp, w, lams)
                Z = smoothers[d].solve_weighted(R, w, lam)
            # studentised residuals: var(r - z) = σ² [(I - S)²]_kk = σ² (1 - 2 h_kk + (S²)_kk)
            sm_d = smoothers[d]
            g_d = sm_d.gains(lam)
            var_f = 1.0 - 2.0 * (sm_d.Uy2 @ g_d @ sm_d.Ux2.T) + sm_d.Uy2 @ (g_d**2) @ sm_d.Ux2.T
            e_raw = np.sqrt(((R - Z) ** 2).sum(axis=2))
            e = e_raw * np.sqrt(np.where(use, w_dot, 0.0) / np.maximum(var_f, 1e-3))
            sig_e = float(np.median(e[use])) / math.sqrt(2 * math.log(2))
            bad = use & (e > reject_sigma * sig_e) & (e_raw > reject_floor)
            thr = np.maximum(reject_sigma * sig_e * np.sqrt(np.maximum(var_f, 1e-3)
                                                            / np.maximum(w_dot, 1e-300)),
                             reject_floor)
            if not bad.any() or _round == max_reject_rounds:
                break
            for j, i in np.argwhere(bad):
                rejected.append(RejectedDot(int(i), int(j), int(j * spec.cols + i),
                                            float(e_raw[j, i]), float(thr[j, i])))
            use &= ~bad
            lens2 = ParametricMap._fit(spec, xy, use, sig, radial=radial, f_scale=1.0,
                                       theta0=np.asarray(lens.theta), norm=lens.norm)
            if lens2:
                lens = lens2
        # noise estimate: residual sum of squares over its degrees of freedom (complete-grid)
        sm = smoothers[d]
        g = sm.gains(lam)
        frac = use.sum() / use.size
        dof = (2 * (use.sum() - frac * (2 * g.sum() - (g**2).sum()))
               - lens.free_parameters().sum())
        rss = float((w * ((R - Z) ** 2).sum(axis=2))[use].sum())
        sigma_hat = math.sqrt(rss / max(dof, 1.0))
        if sig is not None:
            sigma_hat = float(np.sqrt(np.mean(sig[use] ** 2)))
        warn_rej = tuple(rejected)
        return cls(spec, lens, Z, order=d, lam=lam, measured=use, sigma_hat=sigma_hat,
                   weights=None if sig is None else w_dot, rejected=warn_rej, cv_score=cv,
                   sigma_given=sig is not None)

    # ------------------------------------------------------------------ evaluation
    def __call__(self, points: object) -> np.ndarray:
        """Camera (x, y) of panel points ``(N, 2)`` (x, y), float64; defined everywhere."""
        p = as_points(points)
        out = self.lens(p)
        ok = np.isfinite(p).all(axis=1)
        out[ok] += self._spline.points(p[ok])
        return out

    def _eval_grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        v = self.lens._eval_grid(xs, ys)
        sx, sy = self._spline.grid(xs, ys)
        v[:, :, 0] += sx
        v[:, :, 1] += sy
        return v

    def residual_field(self, points: object) -> np.ndarray:
        """The non-parametric part ``s(p)`` alone, camera px ``(N, 2)``."""
        return self._spline.points(as_points(points))

    def jacobian(self, points: object, *, step: float = 1e-3) -> np.ndarray:
        """``(N, 2, 2)`` d(camera)/d(panel): analytic lens part + central-difference residual."""
        p = as_points(points)
        J = self.lens.jacobian(p)
        for c in range(2):
            dlt = np.zeros(2)
            dlt[c] = step
            J[:, :, c] += (self._spline.points(p + dlt) - self._spline.points(p - dlt)) / (2 * step)
        return J

    def inverse(self, points: object, *, tol: float = 1e-9, max_iter: int = 50) -> np.ndarray:
        """Panel (x, y) of camera points ``(N, 2)`` (x, y), by damped Newton's method.

        Starts from the inverse of a homography fitted to the model; NaN where it does not
        converge to ``tol`` camera px.
        """
        q = as_points(points)
        return newton_inverse(self, self.jacobian, self.lens._h_init(), q, tol=tol,
                              max_iter=max_iter)

    def residuals(self, src: object, dst: object) -> np.ndarray:
        """Euclidean ``|model(src) - dst|`` per point, camera px."""
        return np.sqrt(((self(src) - as_points(dst, "dst")) ** 2).sum(axis=1))

    def dot_residuals(self, camera_xy: object) -> np.ndarray:
        """``(rows, cols)`` residuals (camera px) of ``camera_xy`` against the model at the dots.

        In-sample when ``camera_xy`` is what the model was fitted to.
        """
        xy, measured, _ = _grid.check_dot_grid(self.spec, camera_xy)
        r = np.full(measured.shape, np.nan)
        pts = self.spec.dot_centers()[measured.ravel()]
        r[measured] = self.residuals(pts, xy[measured])
        return r

    def dense_map(self, panel_shape: tuple[int, int], *, dtype: type = np.float32,
                  step: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The inverse map for resampling: camera (x, y) of every panel pixel centre.

        Parameters
        ----------
        panel_shape : (int, int)
            ``(height, width)``; pixel ``(row y, col x)`` has panel centre (x, y).
        dtype : numpy float dtype
            Output dtype of the maps (float32 for OpenCV ``remap``).
        step : int
            Coarse-grid spacing (panel px) of the exact evaluation that the cubic spline
            interpolates.

        Returns
        -------
        map_x, map_y : (H, W) ndarray of ``dtype``
            Camera x and y, NaN where ``valid`` is False.
        valid : (H, W) ndarray of bool
            False where the pixel's cell (outer cells extended to the border) has a corner dot
            that is missing and not bracketed by measured dots (see
            :func:`~panelrectify.mapping._grid.support_mask`), e.g. a border row out of view.
        """
        return _dense_via_coarse(self, self.measured, panel_shape, dtype, step)

    def valid_points(self, points: object) -> np.ndarray:
        """``(N,)`` bool: the points lie where the measured grid supports the map."""
        cell_ok = _grid.cell_ok_from_support(_grid.support_mask(self.measured))
        return _grid.points_valid(self.spec, cell_ok, as_points(points))

    # ------------------------------------------------------------------ uncertainty
    def _unc_setup(self) -> dict[str, Any]:
        if self._unc is not None:
            return self._unc
        spec = self.spec
        sm = _smoother(spec.rows, spec.cols, spec.pitch_x, spec.pitch_y, self.order)
        g = sm.gains(self.lam)
        use = self.measured
        free = self.lens.free_parameters()
        src = spec.dot_centers().reshape(spec.rows, spec.cols, 2)[use]
        J = self.lens.theta_jacobian(src)[:, :, free]  # (n, 2, p)
        if self.weights is not None:
            J = J * np.sqrt(self.weights[use])[:, None, None]
        Jf = J.reshape(-1, J.shape[2])
        # thin SVD via the small normal matrix (a tall threaded SVD can stall on a busy machine)
        ev, V = np.linalg.eigh(Jf.T @ Jf)
        keep = ev > 1e-12 * ev[-1]
        s = np.sqrt(ev[keep])
        Vt = V[:, keep].T
        U = (Jf @ V[:, keep]) / s
        r = len(s)
        Un = U.reshape(len(src), 2, r)
        SU = []
        for c in range(2):
            F = np.zeros((spec.rows, spec.cols, r))
            F[use] = Un[:, c, :]
            SU.append(_grid.GridSpline(self._xs, self._ys, sm.smooth(F, self.lam)))
        self._unc = {"sm": sm, "g2": g**2, "SU": SU, "VS": Vt.T / s, "free": free}
        return self._unc

    def map_uncertainty(self, where: object, *, units: Literal["panel", "camera"] = "panel",
                        per_axis: bool = False, step: int = 16) -> np.ndarray:
        """Predicted 1-σ map error per axis from the dot noise, by linear propagation.

        Parameters
        ----------
        where : (H, W) tuple of int, or (N, 2) array_like of float
            A panel shape (``(height, width)``; evaluated on a coarse grid every ``step`` px
            and interpolated) or panel points (x, y).
        units : {"panel", "camera"}
            ``"camera"``: camera px; ``"panel"``: divided by the local magnification
            ``sqrt|det J|`` of the model (the convention for map errors).
        per_axis : bool
            Return σ of the mapped x and y separately (last axis of length 2) instead of their
            quadrature mean ``sqrt((σx² + σy²) / 2)``.
        step : int
            Coarse-grid spacing (panel px) for a panel shape.

        Returns
        -------
        (H, W) or (N,) ndarray of float64, or (H, W, 2) / (N, 2) with ``per_axis``
            Predicted 1-σ per axis of the map at each pixel or point.

        Notes
        -----
        With the smoothing fixed, the fit is linear in the dot positions ``y``: the lens fit
        (linearised, ``δθ = V Σ⁻¹ Uᵀ δy`` from the SVD of its Jacobian ``J = U Σ Vᵀ`` at the dots)
        plus the smoother ``S`` of the remaining residuals. For axis c at point p,

            δm_c(p) = g_pᵀ δθ + v_pᵀ S (δy_c - J_c δθ),

        with ``g_p`` the lens Jacobian at p and ``v_p`` the cubic-spline interpolation weights
        onto the dots. For white noise σ this gives
        ``var = σ² (|a|² - |b|² + |S v_p|²)`` with ``a = Σ⁻¹ Vᵀ g_p``, ``b = (S U_c)ᵀ v_p``;
        ``|S v_p|²`` is exact and cheap in the Kronecker eigenbasis of the penalty. σ is
        :attr:`sigma_hat` (estimated from the residuals, or the RMS of the given sigma).
        Approximations: the complete-grid, unit-weight ``S`` stands for the weighted one (missing
        dots make the true uncertainty slightly larger near them); the robust weights and the
        choice of λ itself are not propagated. Checked against Monte Carlo in the tests.
        """
        if units not in ("panel", "camera"):
            raise InvalidInputError(f"units must be 'panel' or 'camera', got {units!r}")
        if isinstance(where, tuple) and len(where) == 2 and all(
            isinstance(v, (int, np.integer)) for v in where
        ):
            h, w = _grid.check_panel_shape(where)
            xs, ys = _coarse_nodes(w, int(step)), _coarse_nodes(h, int(step))
            X, Y = np.meshgrid(xs, ys)
            v = self._unc_points(np.stack([X.ravel(), Y.ravel()], axis=1), units, grid=(xs, ys))
            gs = _grid.GridSpline(xs, ys, v.reshape(len(ys), len(xs), 2))
            out = np.stack(gs.grid(np.arange(w, dtype=np.float64),
                                   np.arange(h, dtype=np.float64)), axis=-1)
        else:
            out = self._unc_points(as_points(where), units)
        if per_axis:
            return out
        return np.sqrt(0.5 * (out**2).sum(axis=-1))

    def _unc_points(self, p: np.ndarray, units: str,
                    grid: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Per-axis σ at points ``p``; with ``grid = (xs, ys)``, ``p`` is their meshgrid."""
        u = self._unc_setup()
        sm: _GridSmoother = u["sm"]
        out = np.empty((len(p), 2))
        if grid is None:
            vx = _grid.interp_operator(self._xs, p[:, 0]) @ sm.Ux  # (N, cols)
            vy = _grid.interp_operator(self._ys, p[:, 1]) @ sm.Uy  # (N, rows)
            sv2 = np.einsum("ni,ij,nj->n", vy**2, u["g2"], vx**2, optimize=True)
        else:  # separable: one small matrix product
            vx = _grid.interp_operator(self._xs, grid[0]) @ sm.Ux
            vy = _grid.interp_operator(self._ys, grid[1]) @ sm.Uy
            sv2 = ((vy**2) @ u["g2"] @ (vx**2).T).ravel()
        G = self.lens.theta_jacobian(p)[:, :, u["free"]]  # (N, 2, p)
        for c in range(2):
            a = G[:, c, :] @ u["VS"]
            if grid is None:
                b = u["SU"][c].points(p)
            else:
                b = np.stack(u["SU"][c].grid(grid[0], grid[1]), axis=-1).reshape(len(p), -1)
            out[:, c] = np.clip((a * a).sum(axis=1) - (b * b).sum(axis=1) + sv2, 0.0, None)
        out = np.sqrt(out) * self.sigma_hat
        if units == "panel":
            J = self.jacobian(p)
            out /= np.sqrt(np.abs(np.linalg.det(J)))[:, None]
        return out

    # ------------------------------------------------------------------ serialisation
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for a pickle-free ``.npz``."""
        a = {"theta": np.array(self.lens.theta), "z": self.z.copy(),
             "measured": self.measured.copy()}
        if self.weights is not None:
            a["weights"] = self.weights.copy()
        if self.rejected:
            a["rejected"] = np.array([[r.i, r.j, r.k, r.residual, r.threshold]
                                      for r in self.rejected])
        return a

    def params(self) -> dict[str, Any]:
        """JSON-able parameters."""
        return {"model": "SmoothMap", "version": 1, "order": self.order,
                "lam": self.lam if math.isfinite(self.lam) else None,
                "sigma_hat": self.sigma_hat, "sigma_given": self.sigma_given,
                "cv_score": self.cv_score if math.isfinite(self.cv_score) else None,
                "lens": self.lens.params()}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any],
                    spec: DotGridSpec) -> "SmoothMap":
        """Rebuild from :meth:`to_arrays` / :meth:`params` and the pattern spec."""
        _check_params(params, "SmoothMap")
        try:
            lens = ParametricMap.from_arrays({"theta": arrays["theta"],
                                              "measured": arrays["measured"]},
                                             params["lens"], spec)
            rej = tuple(RejectedDot(int(r[0]), int(r[1]), int(r[2]), float(r[3]), float(r[4]))
                        for r in np.asarray(arrays.get("rejected", np.zeros((0, 5)))))
            lam = math.inf if params["lam"] is None else float(params["lam"])
            return cls(spec, lens, arrays["z"], order=params["order"], lam=lam,
                       measured=arrays["measured"], sigma_hat=params["sigma_hat"],
                       weights=arrays.get("weights"), rejected=rej,
                       cv_score=params.get("cv_score") or float("nan"),
                       sigma_given=params.get("sigma_given", False))
        except KeyError as exc:
            raise InvalidInputError(f"SmoothMap arrays/params lack {exc}") from None

    def __repr__(self) -> str:
        s = self.spec
        return (f"SmoothMap({s.cols}x{s.rows} dots, {int(self.measured.sum())} used, "
                f"{len(self.rejected)} rejected; lens {self.lens.radial}; residual smoother "
                f"order {self.order}, lambda {self.lam:.3g}; sigma_hat {self.sigma_hat:.3g} px)")
