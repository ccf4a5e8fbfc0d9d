"""The residual smoother of :class:`~panelrectify.mapping.SmoothMap`: a Whittaker smoother on the dot grid.

:class:`GridSmoother` (penalised differences along rows and columns, diagonal in a Kronecker
eigenbasis) and :func:`choose_smoothing` (exact leave-one-dot-out cross-validation of order and λ).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

__all__ = ["GridSmoother", "choose_smoothing", "grid_smoother"]


class GridSmoother:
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
        """``(rows, cols, C)`` → eigen coefficients ``(rows, cols, C)``: ``Uyᵀ R_c Ux`` per channel
        (two matrix products; half the time of the equivalent ``einsum``, whose path search each
        call cost as much as the products)."""
        return np.stack([self.Uy.T @ R[:, :, c] @ self.Ux for c in range(R.shape[2])], axis=2)

    def from_eig(self, T: np.ndarray) -> np.ndarray:
        """Eigen coefficients ``(rows, cols, C)`` → values: ``Uy T_c Uxᵀ`` per channel."""
        return np.stack([self.Uy @ T[:, :, c] @ self.Ux.T for c in range(T.shape[2])], axis=2)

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
def grid_smoother(rows: int, cols: int, pitch_x: float, pitch_y: float, order: int) -> GridSmoother:
    """Cached smoother (its eigendecomposition depends only on the grid and the order)."""
    return GridSmoother(rows, cols, pitch_x, pitch_y, order)


def choose_smoothing(smoothers: dict[int, GridSmoother], R: np.ndarray, w: np.ndarray,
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
    finite = lams[np.isfinite(lams)]
    wsum = w[obs].sum()
    for d, sm in smoothers.items():
        T = sm.to_eig(R)
        # every λ at once: the gains (L, rows, cols), the smoothed fields and the leverages by
        # stacked matrix products (one Python step per order instead of one per λ)
        G = 1.0 / (1.0 + finite[:, None, None] * sm.E[None, :, :])
        e = np.zeros(G.shape)
        for c in range(R.shape[2]):
            Zc = sm.Uy @ (T[None, :, :, c] * G) @ sm.Ux.T
            e += (R[None, :, :, c] - Zc) ** 2
        H = sm.Uy2 @ G @ sm.Ux2.T
        e2 = e / np.maximum(1.0 - H, 1e-6) ** 2
        cvs = (w[None] * e2)[:, obs].sum(axis=1) / wsum
        for lam, cv in zip(finite, cvs):
            if cv < best[2] * (1 - 1e-9):
                best = (d, float(lam), float(cv))
    return best

