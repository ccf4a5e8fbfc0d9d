"""The compiled per-window kernels of the two centroid estimators of :mod:`.centroid`.

Each takes an ``(N, w, w)`` stack of windows and returns one row of numbers per window
(:func:`kernel_columns` names them). They are serial ``nogil`` loops over independent windows,
split over the cores by :func:`~panelrectify.threads.split_run` (the rule:
:mod:`panelrectify.threads`).
"""

from __future__ import annotations

import numba
import numpy as np

from .background import eval_background, ring_fit_stack

__all__ = ["kernel_columns", "threshold_kernel", "weighted_kernel", "window_ring"]


def kernel_columns(o: np.ndarray) -> dict[str, np.ndarray]:
    """The ``(N, 7)`` output of a centroid kernel as the dict :meth:`ThresholdCentroid.measure`
    returns (an 8th column: the window's background noise, DN, as ``noise``)."""
    extra = {"noise": o[:, 7]} if o.shape[1] > 7 else {}
    if o.shape[1] > 9:
        extra |= {"aperture_flux": o[:, 8], "aperture_px": o[:, 9]}
    return extra | {
        "x": o[:, 0],
        "y": o[:, 1],
        "flux": o[:, 2],
        "area": o[:, 3].astype(np.int64),
        "peak": o[:, 4],
        "background": o[:, 5],
        "code": o[:, 6].astype(np.int8),
    }



@numba.njit(cache=True, nogil=True, inline="always")
def window_ring(s, q, ring):  # type: ignore[no-untyped-def]
    """Fill ``ring`` (length ``4 (w - 1)``) with the border pixels of window ``q`` of the
    ``(N, w, w)`` stack ``s`` (numba; the background estimate of every window statistic here)."""
    w = s.shape[1]
    m = 0
    for t in range(w):
        ring[m] = s[q, 0, t]
        ring[m + 1] = s[q, w - 1, t]
        m += 2
    for t in range(1, w - 1):
        ring[m] = s[q, t, 0]
        ring[m + 1] = s[q, t, w - 1]
        m += 2
    return ring



@numba.njit(cache=True, nogil=True)
def threshold_kernel(s, k):  # pragma: no cover - compiled
    """Per window: t = mean + k std; centroid of f where f >= t (paper eq. (3)-(5)).
    Columns: x, y (patch-local), flux (above the ring median), area, peak, background, code."""
    n, w, _ = s.shape
    out = np.full((n, 7), np.nan)
    ring = np.empty(4 * (w - 1))
    npx = w * w
    c = (w - 1) / 2.0
    for q in range(n):
        tot = 0.0
        peak = -np.inf
        for yy in range(w):
            for xx in range(w):
                v = s[q, yy, xx]
                tot += v
                if v > peak:
                    peak = v
        mu = tot / npx
        var = 0.0
        for yy in range(w):
            for xx in range(w):
                d = s[q, yy, xx] - mu
                var += d * d
        th = mu + k * np.sqrt(var / npx)
        window_ring(s, q, ring)
        bg = np.median(ring)
        S = 0.0
        Sx = 0.0
        Sy = 0.0
        area = 0
        flux = 0.0
        for yy in range(w):
            for xx in range(w):
                v = s[q, yy, xx]
                if v >= th:
                    S += v
                    Sx += v * (xx - c)
                    Sy += v * (yy - c)
                    area += 1
                    flux += v - bg
        out[q, 2] = flux
        out[q, 3] = area
        out[q, 4] = peak
        out[q, 5] = bg
        if S > 0:
            out[q, 0] = Sx / S + c
            out[q, 1] = Sy / S + c
            out[q, 6] = 0.0
        else:
            out[q, 6] = 3.0
    return out



@numba.njit(cache=True, nogil=True, inline="always")
def _subtract_background(s, k, quadratic, G, a, hw, ring, RX, RY, RV, coef):  # pragma: no cover
    """Window ``k`` less its background into ``G``: ``(bg, noise, peak above it, raw peak,
    flux)``."""
    w = s.shape[1]
    if quadratic:
        noise = ring_fit_stack(s, k, RX, RY, RV, coef)
        bg = coef[0]
    else:
        window_ring(s, k, ring)
        bg = np.median(ring)
        noise = 1.4826 * np.median(np.abs(ring - bg))
    pk = -np.inf
    raw = -np.inf
    flux = 0.0
    for yy in range(w):
        for xx in range(w):
            v = s[k, yy, xx]
            if quadratic:
                g = v - eval_background(coef, a[xx] / hw, a[yy] / hw)
            else:
                g = v - bg
            G[yy, xx] = g
            flux += g
            if v > raw:
                raw = v
            if g > pk:
                pk = g
    if not quadratic:
        pk = raw - bg
    return bg, noise, pk, raw, flux


@numba.njit(cache=True, nogil=True, inline="always")
def _half_maximum_start(G, a, pk):  # pragma: no cover - compiled
    """The start: sum, centroid sums and count of the pixels of ``G`` at or above half ``pk``."""
    w = G.shape[0]
    S0 = 0.0
    cx = 0.0
    cy = 0.0
    area = 0
    for yy in range(w):
        for xx in range(w):
            g = G[yy, xx]
            if g >= 0.5 * pk:
                S0 += g
                cx += g * a[xx]
                cy += g * a[yy]
                area += 1
    return S0, cx, cy, area


@numba.njit(cache=True, nogil=True, inline="always")
def _newton(G, a, cx, cy, sigma, n_iter, wx, wy, rx0, rx1, rx2):  # pragma: no cover - compiled
    """``n_iter`` Newton steps of the Gaussian-weighted centroid from ``(cx, cy)``:
    ``(cx, cy, code)``, code 3.0 where the weights hold no signal."""
    w = G.shape[0]
    s2 = sigma * sigma
    inv2 = 0.5 / s2
    code = 0.0
    for _ in range(n_iter):
        for t in range(w):
            d = a[t] - cx
            wx[t] = np.exp(-inv2 * d * d)
            d = a[t] - cy
            wy[t] = np.exp(-inv2 * d * d)
        for yy in range(w):
            r0 = 0.0
            r1 = 0.0
            r2 = 0.0
            for xx in range(w):
                g = G[yy, xx] * wx[xx]
                d = a[xx] - cx
                r0 += g
                r1 += g * d
                r2 += g * d * d
            rx0[yy] = r0
            rx1[yy] = r1
            rx2[yy] = r2
        S = 0.0
        Sx = 0.0
        Sxx = 0.0
        Sy = 0.0
        Syy = 0.0
        for yy in range(w):
            d = a[yy] - cy
            S += wy[yy] * rx0[yy]
            Sx += wy[yy] * rx1[yy]
            Sxx += wy[yy] * rx2[yy]
            Sy += wy[yy] * d * rx0[yy]
            Syy += wy[yy] * d * d * rx0[yy]
        if not S > 0:
            code = 3.0
            break
        m1x = Sx / S
        m1y = Sy / S
        m2x = min(max(Sxx / S - m1x * m1x, 0.0), 0.8 * s2)
        m2y = min(max(Syy / S - m1y * m1y, 0.0), 0.8 * s2)
        fx = min(max(s2 / (s2 - m2x), 1.0), 5.0)
        fy = min(max(s2 / (s2 - m2y), 1.0), 5.0)
        cx = min(max(cx + fx * m1x, -w), w)
        cy = min(max(cy + fy * m1y, -w), w)
    return cx, cy, code


@numba.njit(cache=True, nogil=True, inline="always")
def _aperture(G, a, cx, cy, sigma):  # pragma: no cover - compiled
    """The flux inside 2.5 sigma of the centre, and its pixel count (the dust test's flux: less
    of the background's noise and curvature than the whole window's)."""
    w = G.shape[0]
    ra2 = (2.5 * sigma) ** 2
    ap = 0.0
    nap = 0
    for yy in range(w):
        for xx in range(w):
            if (a[xx] - cx) ** 2 + (a[yy] - cy) ** 2 <= ra2:
                ap += G[yy, xx]
                nap += 1
    return ap, nap


@numba.njit(cache=True, nogil=True)
def weighted_kernel(s, sigma, n_iter, lim, quadratic):  # pragma: no cover - compiled
    """Per window: background (the ring's median, or with ``quadratic`` the robust quadratic
    surface of :mod:`.background`), half-maximum start, Newton-iterated Gaussian-weighted
    centroid. Columns: x, y (patch-local), flux, area, peak, background (at the window centre),
    code, noise, aperture flux, aperture pixels."""
    n, w, _ = s.shape
    out = np.full((n, 10), np.nan)
    ring = np.empty(4 * (w - 1))
    RX = np.empty(4 * (w - 1))
    RY = np.empty(4 * (w - 1))
    RV = np.empty(4 * (w - 1))
    coef = np.zeros(6)
    G = np.empty((w, w))
    a = np.arange(w) - (w - 1) / 2.0
    hw = (w - 1) / 2.0
    wx = np.empty(w)
    wy = np.empty(w)
    rx0 = np.empty(w)
    rx1 = np.empty(w)
    rx2 = np.empty(w)
    for k in range(n):
        bg, noise, pk, raw, flux = _subtract_background(s, k, quadratic, G, a, hw, ring, RX, RY,
                                                        RV, coef)
        out[k, 7] = noise
        S0, cx, cy, area = _half_maximum_start(G, a, pk)
        out[k, 2] = flux
        out[k, 3] = area
        out[k, 4] = raw
        out[k, 5] = bg
        if not (pk > 1e-9 * (abs(bg) + 1.0) and S0 > 0):  # (rounding of a flat window: no dot)
            out[k, 6] = 3.0
            continue
        cx, cy, code = _newton(G, a, cx / S0, cy / S0, sigma, n_iter, wx, wy, rx0, rx1, rx2)
        if code == 0.0 and (abs(cx) > lim or abs(cy) > lim):
            code = 4.0
        out[k, 6] = code
        if code == 0.0:
            out[k, 0] = cx + (w - 1) / 2.0
            out[k, 1] = cy + (w - 1) / 2.0
            out[k, 8], out[k, 9] = _aperture(G, a, cx, cy, sigma)
    return out
