"""The σ map of a :class:`~.smooth.SmoothMap` (:meth:`~SmoothMapUncertainty.map_uncertainty`): the
dot noise propagated through the lens fit and the smoother, the systematic and model terms measured
at calibration, and what filling missing dots costs. A mixin: :class:`~.smooth.SmoothMap` inherits
it and owns the attributes it reads (``spec``, ``lens``, ``z``'s grid, ``measured``, ``lam``,
``order``, ``weights``, ``sigma_hat``).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from ..errors import InvalidInputError
from ..io import as_points
from . import grid as _grid
from .smoother import GridSmoother, grid_smoother

__all__ = ["FILL_REACH", "SmoothMapUncertainty", "bracketed"]

#: the fill term is computed for missing dots with a measured dot within this many grid steps on
#: both sides along their row or column (a hole inside the grid); others stay invalid
FILL_REACH = 8


class SmoothMapUncertainty:
    """The uncertainty methods of :class:`~.smooth.SmoothMap` (see the module docstring)."""

    spec: Any
    lens: Any
    measured: np.ndarray
    lam: float
    order: int
    weights: np.ndarray | None
    sigma_hat: float
    sigma_systematic: np.ndarray | None
    sigma_model: np.ndarray | None
    noise_rel: np.ndarray | None
    _xs: np.ndarray
    _ys: np.ndarray
    _fill: np.ndarray | None
    _support: np.ndarray | None
    _unc: dict[str, Any] | None
    jacobian: Any  # SmoothMap.jacobian

    def _fill_var(self) -> np.ndarray | None:
        """``(rows, cols)``: the variance per axis (camera px²) that filling the missing dots adds
        to the residual field there, 0 at the measured dots; None when no dot is missing near a
        measured one or there is no residual field (λ = inf: the lens model alone, whose noise
        part covers a hole). Sets ``_fill_candidates``, the missing dots bracketed within
        ``FILL_REACH``.

        The smoother is the posterior mean of a Gaussian field with prior precision ``λ P / σ̂²``
        observed with noise σ̂ at the measured dots (Wahba's Bayesian reading of a penalised
        smoother, with λ chosen by cross-validation); its posterior variance at dot k is
        ``σ̂² [(W + λP)⁻¹]_kk``. The complete grid's, ``σ̂² h_kk``, is subtracted: what is left
        is what the missing dots cost, which grows with the distance to the nearest measured one.
        """
        if self._fill is None:
            from scipy.sparse.linalg import splu

            import scipy.sparse as sp

            miss = ~self.measured & bracketed(self.measured, FILL_REACH)
            fv = np.zeros(self.measured.shape)
            self._fill_candidates = miss
            if miss.any() and math.isfinite(self.lam):
                spec = self.spec
                sm = grid_smoother(spec.rows, spec.cols, spec.pitch_x, spec.pitch_y, self.order)
                w = np.where(self.measured, 1.0 if self.weights is None else self.weights, 0.0)
                A = sp.csc_array(sp.diags_array(w.ravel()) + self.lam * sm.penalty_matrix())
                k = np.flatnonzero(miss.ravel())
                E = np.zeros((A.shape[0], len(k)))
                E[k, np.arange(len(k))] = 1.0
                try:
                    post = splu(A).solve(E)[k, np.arange(len(k))]
                except RuntimeError:  # the measured dots do not pin the penalty's null space
                    post = np.full(len(k), np.inf)
                h = sm.leverage(self.lam).ravel()[k]
                fv.ravel()[k] = np.clip(post - h, 0.0, None) * self.sigma_hat**2
            self._fill = fv
        return self._fill if self._fill.any() else None

    # ------------------------------------------------------------------ uncertainty
    def set_error_terms(self, sigma_systematic: object = None, sigma_model: object = None,
                        noise_rel: object = None) -> None:
        """Attach the per-dot systematic and model terms of the σ map (camera px, per axis).

        Parameters
        ----------
        sigma_systematic : None or (rows, cols, 2) array_like of float
            1-σ per axis of the centre errors shared by neighbouring dots (measured by
            :func:`panelrectify.uncertainty.measure_systematics`); None: not estimated.
        sigma_model : None or (rows, cols) array_like of float
            1-σ per axis of the model's own error at the dots; None: not estimated.
        noise_rel : None or (rows, cols) array_like of float
            The dots' noise variance relative to its mean (the noise is not uniform: a dim,
            vignetted corner is noisier); the noise part then propagates it (exactly through the
            lens fit, locally through the smoother). None: uniform (:attr:`sigma_hat`).
        """
        rc = (self.spec.rows, self.spec.cols)
        checked = {}
        for name, v, shape in (("sigma_systematic", sigma_systematic, (*rc, 2)),
                               ("sigma_model", sigma_model, rc), ("noise_rel", noise_rel, rc)):
            a = None if v is None else np.array(v, dtype=np.float64)
            if a is not None and (a.shape != shape or not np.isfinite(a).all() or (a < 0).any()):
                raise InvalidInputError(
                    f"{name} must be finite and >= 0 with shape {shape}, got shape {a.shape}; "
                    f"pass None for a term that was not estimated")
            checked[name] = a
        for name, a in checked.items():  # all checked first: a bad call changes nothing
            setattr(self, name, a)
        self._unc = None
        self._terms: dict[str, Any] | None = None
        self._support = None  # the filled dots depend on the σ map

    @property
    def error_terms(self) -> tuple[str, ...]:
        """The parts of :meth:`map_uncertainty` this map carries: ``"noise"`` and, when measured
        at calibration, ``"systematic"`` and ``"model"``."""
        return ("noise",) + tuple(n for n, v in (("systematic", self.sigma_systematic),
                                                ("model", self.sigma_model),
                                                ("fill", self._fill_var())) if v is not None)

    def _terms_setup(self) -> dict[str, Any]:
        if self._terms is None:
            t: dict[str, Any] = {}
            if self.sigma_systematic is not None:
                t["systematic"] = _grid.GridSpline(self._xs, self._ys, self.sigma_systematic**2)
            if self.sigma_model is not None:
                m2 = self.sigma_model[:, :, None] ** 2
                t["model"] = _grid.GridSpline(self._xs, self._ys, np.concatenate([m2, m2], 2))
            fv = self._fill_var()
            if fv is not None:
                t["fill"] = _grid.GridSpline(self._xs, self._ys, np.stack([fv, fv], axis=2))
            self._terms = t
        return self._terms

    def _unc_setup(self) -> dict[str, Any]:
        if self._unc is not None:
            return self._unc
        spec = self.spec
        sm = grid_smoother(spec.rows, spec.cols, spec.pitch_x, spec.pitch_y, self.order)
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
        if self.noise_rel is not None:  # sandwich: Uᵀ diag(relative variance) U
            w2 = np.repeat(self.noise_rel[use], 2)
            self._unc["M"] = (U * w2[:, None]).T @ U
            self._unc["rel"] = _grid.GridSpline(self._xs, self._ys,
                                                np.repeat(self.noise_rel[:, :, None], 2, axis=2))
        return self._unc

    def map_uncertainty(self, where: object, *, units: Literal["panel", "camera"] = "panel",
                        per_axis: bool = False, step: int = 16,
                        part: Literal["total", "noise", "systematic", "model", "fill"] = "total"
                        ) -> np.ndarray:
        """Predicted 1-σ map error per axis: noise, systematic and model parts, or their total.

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
        part : {"total", "noise", "systematic", "model"}
            ``"noise"``: the dot noise propagated through the fit (below). ``"systematic"``:
            the centre errors shared by neighbouring dots (pixel phase, what is left of the
            illumination-gradient bias), which a smooth fit passes on whole: the per-dot 1-σ
            (:attr:`sigma_systematic`) interpolated between the dots. ``"model"``: the model's
            own error (:attr:`sigma_model`, from the leave-one-out gap), interpolated likewise.
            ``"fill"``: what the missing dots cost where the model fills them (the smoother's
            posterior variance beyond the complete grid's; :meth:`filled`), interpolated likewise.
            ``"total"``: the parts added in quadrature (the parts not estimated count as 0).
            A part this map does not carry (see :attr:`error_terms`) is NaN.

        Returns
        -------
        (H, W) or (N,) ndarray of float64, or (H, W, 2) / (N, 2) with ``per_axis``
            Predicted 1-σ per axis of the map at each pixel or point.

        Notes
        -----
        *Noise part.* With the smoothing fixed, the fit is linear in the dot positions ``y``: the lens fit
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

        *Systematic and model parts* are per-dot 1-σ fields interpolated by the cubic spline of
        the grid (their variances, clipped at 0); the total against the simulator's truth:
        ``docs/uncertainty.md``.
        """
        if units not in ("panel", "camera"):
            raise InvalidInputError(f"units must be 'panel' or 'camera', got {units!r}")
        if part not in ("total", "noise", "systematic", "model", "fill"):
            raise InvalidInputError(
                f"part must be 'total', 'noise', 'systematic', 'model' or 'fill', got {part!r}")
        if isinstance(where, tuple) and len(where) == 2 and all(
            isinstance(v, (int, np.integer)) for v in where
        ):
            h, w = _grid.check_panel_shape(where)
            if part != "total" and part not in self.error_terms:  # a part this map does not carry
                return np.full((h, w, 2) if per_axis else (h, w), np.nan)
            xs, ys = _grid.coarse_nodes(w, int(step)), _grid.coarse_nodes(h, int(step))
            X, Y = np.meshgrid(xs, ys)
            v = self._unc_points(np.stack([X.ravel(), Y.ravel()], axis=1), units, grid=(xs, ys),
                                 part=part)
            gs = _grid.GridSpline(xs, ys, v.reshape(len(ys), len(xs), 2))
            out = np.stack(gs.grid(np.arange(w, dtype=np.float64),
                                   np.arange(h, dtype=np.float64)), axis=-1)
        else:
            out = self._unc_points(as_points(where), units, part=part)
        if per_axis:
            return out
        return np.sqrt(0.5 * (out**2).sum(axis=-1))

    def uncertainty_parts(self, xs: np.ndarray, ys: np.ndarray) -> dict[str, np.ndarray]:
        """The σ map's total and each part this map carries (:attr:`error_terms`) on the tensor
        grid of panel points ``ys × xs``, panel px, the per-axis σ in quadrature (as
        :meth:`map_uncertainty` gives them part by part), flattened row-major: each part
        computed once and the magnification once, for a summary of all of them."""
        xs = np.asarray(xs, dtype=np.float64)
        ys = np.asarray(ys, dtype=np.float64)
        X, Y = np.meshgrid(xs, ys)
        p = np.stack([X.ravel(), Y.ravel()], axis=1)
        var = self._part_vars(p, (xs, ys), self.error_terms)
        mag2 = np.abs(np.linalg.det(self.jacobian(p)))[:, None]

        def quad(v: np.ndarray) -> np.ndarray:
            return np.sqrt(0.5 * (v / mag2).sum(axis=-1))

        out = {"total": quad(sum(var.values()))}
        out.update({name: quad(v) for name, v in var.items()})
        return out

    def _part_vars(self, p: np.ndarray, grid: tuple[np.ndarray, np.ndarray] | None,
                   parts: tuple[str, ...]) -> dict[str, np.ndarray]:
        """Per-axis variance (camera px²) at points ``p`` of each of ``parts`` this map carries,
        in the order noise, systematic, model, fill; with ``grid = (xs, ys)``, ``p`` is their
        meshgrid."""
        out = {"noise": self._noise_var(p, grid)} if "noise" in parts else {}
        for name, gs in self._terms_setup().items():
            if name in parts:
                v = (gs.points(p) if grid is None
                     else np.stack(gs.grid(grid[0], grid[1]), axis=-1).reshape(len(p), 2))
                out[name] = np.clip(v, 0.0, None)
        return out

    def _unc_points(self, p: np.ndarray, units: str,
                    grid: tuple[np.ndarray, np.ndarray] | None = None,
                    part: str = "total") -> np.ndarray:
        """Per-axis σ at points ``p``; with ``grid = (xs, ys)``, ``p`` is their meshgrid."""
        want = ("noise", "systematic", "model", "fill") if part == "total" else (part,)
        var = self._part_vars(p, grid, want)
        if part != "total" and part not in var:  # a part this map does not carry
            out = np.full((len(p), 2), np.nan)
        else:
            out = np.sqrt(sum(var.values(), np.zeros((len(p), 2))))
        if units == "panel":
            J = self.jacobian(p)
            out /= np.sqrt(np.abs(np.linalg.det(J)))[:, None]
        return out

    def _noise_var(self, p: np.ndarray, grid: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """Per-axis variance (camera px²) of the map from the dot noise at points ``p``."""
        u = self._unc_setup()
        sm: GridSmoother = u["sm"]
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
        rel = None
        if "rel" in u:
            rel = (u["rel"].points(p)[:, 0] if grid is None
                   else u["rel"].grid(grid[0], grid[1])[0].ravel())
            rel = np.clip(rel, 0.0, None)
        for c in range(2):
            a = G[:, c, :] @ u["VS"]
            if grid is None:
                b = u["SU"][c].points(p)
            else:
                b = np.stack(u["SU"][c].grid(grid[0], grid[1]), axis=-1).reshape(len(p), -1)
            if rel is None:
                out[:, c] = np.clip((a * a).sum(axis=1) - (b * b).sum(axis=1) + sv2, 0.0, None)
            else:  # the lens fit's sandwich exactly; the smoother's terms at the local level
                out[:, c] = np.clip(((a @ u["M"]) * a).sum(axis=1)
                                    + rel * (sv2 - (b * b).sum(axis=1)), 0.0, None)
        return out * self.sigma_hat**2


def bracketed(measured: np.ndarray, reach: int) -> np.ndarray:
    """``(rows, cols)`` bool: a measured dot lies within ``reach`` steps on both sides of the dot
    along its row, or along its column (a hole inside the grid, not the grid's edge beyond the
    last dots: that would be extrapolation)."""
    m = np.asarray(measured, dtype=bool)
    out = np.zeros_like(m)
    for axis in (0, 1):
        lo = np.zeros_like(m)
        hi = np.zeros_like(m)
        for k in range(1, reach + 1):
            lo |= np.roll(m, k, axis=axis) & (np.arange(m.shape[axis]) >= k).reshape(
                (-1, 1) if axis == 0 else (1, -1))
            hi |= np.roll(m, -k, axis=axis) & (np.arange(m.shape[axis]) < m.shape[axis] - k).reshape(
                (-1, 1) if axis == 0 else (1, -1))
        out |= lo & hi
    return out
