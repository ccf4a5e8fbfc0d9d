"""The background under a dot: a robust quadratic surface fitted to its window's border.

The window's outer one-pixel ring is fitted by ``b(x, y) = c0 + c1 X + c2 Y + c3 X² + c4 XY +
c5 Y²`` (``X, Y`` the offsets from the window centre over the half width, for conditioning) by
iteratively reweighted least squares with Tukey's biweight (scale: 1.4826 × the median absolute
residual), so that a glare band's slope and curvature under the dot are followed and a few bright
ring pixels (a neighbour's flank, a hot pixel) or the minority side of a step crossing the ring do
not pull the fit. The robust residual scale is the window's noise. Used by the weighted centroid,
the window checks of the growth and the ePSF (``docs/detection.md``, "Background").
"""

from __future__ import annotations

import numba
import numpy as np

from ..threads import split_run

__all__ = ["N_COEF", "eval_background", "fit_ring", "flux_variance_factor", "window_background"]

N_COEF = 6
_TUKEY_C = 4.685


@numba.njit(cache=True, nogil=True)
def fit_ring(X, Y, V, n, coef):  # pragma: no cover - compiled
    """Fit the robust quadratic to ``n`` points ``(X, Y, V)``; fill ``coef`` (6,); return the
    robust residual scale (1.4826 MAD of the final residuals). A plane (``coef[3:] = 0``) where
    fewer than 12 points."""
    npar = 6 if n >= 12 else 3
    w = np.ones(n)
    r = np.empty(n)
    A = np.zeros((6, 6))
    b = np.zeros(6)
    f = np.empty(6)
    scale = 0.0
    for it in range(6):
        for a in range(npar):
            b[a] = 0.0
            for c in range(npar):
                A[a, c] = 0.0
        for k in range(n):
            x = X[k]
            y = Y[k]
            f[0] = 1.0
            f[1] = x
            f[2] = y
            f[3] = x * x
            f[4] = x * y
            f[5] = y * y
            wk = w[k]
            for a in range(npar):
                fa = wk * f[a]
                b[a] += fa * V[k]
                for c in range(a, npar):
                    A[a, c] += fa * f[c]
        for a in range(npar):
            for c in range(a):
                A[a, c] = A[c, a]
        sol = np.linalg.solve(A[:npar, :npar], b[:npar])
        for a in range(6):
            coef[a] = sol[a] if a < npar else 0.0
        for k in range(n):
            x = X[k]
            y = Y[k]
            r[k] = V[k] - (coef[0] + coef[1] * x + coef[2] * y + coef[3] * x * x
                           + coef[4] * x * y + coef[5] * y * y)
        scale = 1.4826 * np.median(np.abs(r[:n]))
        if scale <= 0.0:
            break
        cut = _TUKEY_C * scale
        for k in range(n):
            u = r[k] / cut
            w[k] = (1.0 - u * u) ** 2 if abs(u) < 1.0 else 0.0
    return scale


@numba.njit(cache=True, nogil=True, inline="always")
def eval_background(coef, x, y):  # pragma: no cover - compiled
    """The fitted background at scaled window coordinates (x, y)."""
    return coef[0] + coef[1] * x + coef[2] * y + coef[3] * x * x + coef[4] * x * y + coef[5] * y * y


@numba.njit(cache=True, nogil=True)
def ring_fit_stack(s, q, X, Y, V, coef):  # pragma: no cover - compiled
    """Fit the background of window ``q`` of the ``(N, w, w)`` stack ``s`` from its border; the
    scaled coordinates of pixel (yy, xx) are ``((xx - h) / h, (yy - h) / h)``, ``h = (w - 1) / 2``."""
    w = s.shape[1]
    h = (w - 1) / 2.0
    m = 0
    for t in range(w):
        for yy in (0, w - 1):
            X[m] = (t - h) / h
            Y[m] = (yy - h) / h
            V[m] = s[q, yy, t]
            m += 1
    for t in range(1, w - 1):
        for xx in (0, w - 1):
            X[m] = (xx - h) / h
            Y[m] = (t - h) / h
            V[m] = s[q, t, xx]
            m += 1
    return fit_ring(X, Y, V, m, coef)


@numba.njit(cache=True, nogil=True)
def _stack_kernel(s):  # pragma: no cover - compiled
    """Per window: the fitted background surface and the noise, ``((N, w, w), (N,))``."""
    n, w, _ = s.shape
    h = (w - 1) / 2.0
    out = np.empty_like(s)
    noise = np.empty(n)
    for q in range(n):
        X = np.empty(4 * (w - 1))
        Y = np.empty(4 * (w - 1))
        V = np.empty(4 * (w - 1))
        coef = np.zeros(6)
        noise[q] = ring_fit_stack(s, q, X, Y, V, coef)
        for yy in range(w):
            for xx in range(w):
                out[q, yy, xx] = eval_background(coef, (xx - h) / h, (yy - h) / h)
    return out, noise


def window_background(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The fitted background of every window of an ``(N, w, w)`` stack (``w >= 3``).

    >>> yy, xx = np.mgrid[0:11, 0:11]
    >>> win = 100 + 3.0 * xx - 0.2 * (yy - 4.0) ** 2
    >>> win[4:7, 4:7] += 1000                       # the dot: inside, not on the border
    >>> bg, noise = window_background(win[None])
    >>> bool(np.allclose(bg[0], 100 + 3.0 * xx - 0.2 * (yy - 4.0) ** 2))
    True

    Returns ``(background (N, w, w) float64, noise (N,) float64)``: the surface fitted to each
    window's border (see the module docstring) and the robust scale of its residuals.
    """
    s = np.ascontiguousarray(np.asarray(stack, dtype=np.float64))
    if s.ndim == 2:
        s = s[None]
    if not len(s):
        return np.empty_like(s), np.empty(0)
    return split_run(_stack_kernel, len(s), (s,), (0,))


def flux_variance_factor(w: int) -> float:
    """Variance of the window sum of the fitted background, per unit pixel-noise variance.

    The flux of a ``w × w`` window, ``Σ (f − b)``, has the noise variance ``σ² (w² + v)``:
    ``w²`` from the pixels, ``v = sᵀ (FᵀF)⁻¹ s`` from the least-squares surface (``F`` the
    quadratic's design matrix on the border, ``s`` its columns summed over the window).

    >>> round(flux_variance_factor(13) / 13**2)  # the surface's error dominates a large window
    15
    """
    h = (w - 1) / 2.0
    t = (np.arange(w) - h) / h
    yy, xx = np.meshgrid(t, t, indexing="ij")
    border = np.zeros((w, w), bool)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True

    def design(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        cols = [np.ones_like(x), x, y, x * x, x * y, y * y] if border.sum() >= 12 else [np.ones_like(x), x, y]
        return np.stack(cols, axis=-1)

    F = design(xx[border], yy[border])
    s_ = design(xx.ravel(), yy.ravel()).sum(axis=0)
    return float(s_ @ np.linalg.solve(F.T @ F, s_))
