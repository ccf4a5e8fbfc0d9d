"""numba kernels of the frame preparation: the mean of a stack of frames and the per-tile mean and
variance of photon transfer, each in one parallel pass over the pixels."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__: list[str] = []


@njit(cache=True, parallel=True)
def mean_of(stack, out):  # pragma: no cover
    """``out = mean(stack, axis=0)`` (float32 out, accumulated in float64), rows in parallel;
    ``stack`` ``(n, H, W)`` of any real dtype."""
    n, H, W = stack.shape
    for y in prange(H):
        for x in range(W):
            s = 0.0
            for k in range(n):
                s += stack[k, y, x]
            out[y, x] = s / n


@njit(cache=True, parallel=True)
def pair_tile_stats(a, b, dark, mask, t, mean, var, ok):  # pragma: no cover
    """Per ``t × t`` tile ``(j, i)`` of a flat pair: ``mean`` of ``(a + b)/2 − dark`` and the
    variance (ddof 1) of ``a − b``, in float64; ``ok`` where every pixel of the tile is in
    ``mask``. Tiles past the last whole one are not read."""
    nty, ntx = mean.shape
    m = t * t
    for j in prange(nty):
        for i in range(ntx):
            s = 0.0
            sd = 0.0
            sd2 = 0.0
            good = True
            for y in range(j * t, j * t + t):
                for x in range(i * t, i * t + t):
                    if not mask[y, x]:
                        good = False
                    av = float(a[y, x])
                    bv = float(b[y, x])
                    s += 0.5 * (av + bv) - dark[y, x]
                    d = av - bv
                    sd += d
                    sd2 += d * d
            mean[j, i] = s / m
            var[j, i] = (sd2 - sd * sd / m) / (m - 1)
            ok[j, i] = good


@njit(cache=True, parallel=True)
def view_sum_and_clipped(c, sel, hot, sat):  # pragma: no cover
    """``(Σ c over sel, count of pixels >= sat that are not hot)`` in one pass, rows in parallel."""
    H, W = c.shape
    s = np.zeros(H)
    n = np.zeros(H, np.int64)
    for y in prange(H):
        a = 0.0
        k = 0
        for x in range(W):
            v = c[y, x]
            if sel[y, x]:
                a += v
            if v >= sat and not hot[y, x]:
                k += 1
        s[y] = a
        n[y] = k
    return s.sum(), n.sum()


@njit(cache=True, parallel=True)
def corrected(c, dark, inv, out):  # pragma: no cover
    """``out = (c − dark) · inv`` in float32, rows in parallel."""
    H, W = c.shape
    for y in prange(H):
        for x in range(W):
            out[y, x] = (np.float32(c[y, x]) - dark[y, x]) * inv[y, x]
