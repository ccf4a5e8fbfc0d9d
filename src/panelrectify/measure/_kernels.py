"""numba kernels of the estimator: a frame's lit pixels, footprints from the PSF tables, splat,
weights and χ², the weighted gathers (the normal equations' matvec and diagonal), the conjugate
gradients' vector steps, the stuck-pixel search's nearest pixels, and the oversampled footprint
(ePSF) accumulation.

Footprints are ``(N, K, K)`` float32 values with integer camera origins ``(N, 2)`` (x0, y0): value
``[i, l, k]`` is the fraction of source ``i``'s light in camera pixel ``(x0 + k, y0 + l)``.
Sources come in rows of ascending camera y; the splat cuts them into blocks of whole rows and
runs the even blocks in parallel, then the odd ones (two parallel regions per splat: each launch
costs a thread wake-up, dear on a loaded machine), blocks chosen so that no two of one pass touch
the same camera row.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, uint64

__all__: list[str] = []

#: fast-math without the no-NaN/no-inf assumptions (the kernels test for NaN)
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, parallel=True, fastmath=_FM)
def eval_footprints(px, py, poly, psum, tile, R, O, H, W, vals, org, inside):  # pragma: no cover
    """Footprints of sources at camera ``(px, py)`` from polyphase tile tables
    ``poly[ty, tx, iy, ix, l, k] = T[l·O + iy, k·O + ix]`` (``(nty, ntx, O+1, O+1, K, K)``) and
    their block sums ``psum`` (``(nty, ntx, O+1, O+1)``).

    Bilinear in the sub-pixel phase (a blend of four contiguous K×K blocks), renormalised so that
    each window sums to 1 (the blend of the block sums); ``inside`` is the fraction of that light
    inside the ``H × W`` frame.
    """
    N = px.shape[0]
    K = 2 * R + 1
    nty = poly.shape[0]
    ntx = poly.shape[1]
    for i in prange(N):
        x = px[i]
        y = py[i]
        cx = math.floor(x + 0.5)
        cy = math.floor(y + 0.5)
        ux = (0.5 - (x - cx)) * O
        uy = (0.5 - (y - cy)) * O
        ix = min(max(int(math.floor(ux)), 0), O - 1)
        iy = min(max(int(math.floor(uy)), 0), O - 1)
        fx = ux - ix
        fy = uy - iy
        tx = min(max(int(x // tile), 0), ntx - 1)
        ty = min(max(int(y // tile), 0), nty - 1)
        w00 = (1.0 - fy) * (1.0 - fx)
        w01 = (1.0 - fy) * fx
        w10 = fy * (1.0 - fx)
        w11 = fy * fx
        s = (w00 * psum[ty, tx, iy, ix] + w01 * psum[ty, tx, iy, ix + 1]
             + w10 * psum[ty, tx, iy + 1, ix] + w11 * psum[ty, tx, iy + 1, ix + 1])
        inv = 1.0 / s if s > 0 else 0.0
        a00 = np.float32(w00 * inv)
        a01 = np.float32(w01 * inv)
        a10 = np.float32(w10 * inv)
        a11 = np.float32(w11 * inv)
        P00 = poly[ty, tx, iy, ix]
        P01 = poly[ty, tx, iy, ix + 1]
        P10 = poly[ty, tx, iy + 1, ix]
        P11 = poly[ty, tx, iy + 1, ix + 1]
        for l in range(K):
            for k in range(K):
                vals[i, l, k] = a00 * P00[l, k] + a01 * P01[l, k] + a10 * P10[l, k] + a11 * P11[l, k]
        x0 = int(cx) - R
        y0 = int(cy) - R
        org[i, 0] = x0
        org[i, 1] = y0
        if x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H:
            inside[i] = 1.0 if s > 0 else 0.0
            continue
        ins = 0.0
        for l in range(max(-y0, 0), min(H - y0, K)):
            for k in range(max(-x0, 0), min(W - x0, K)):
                ins += vals[i, l, k]
        inside[i] = ins


@njit(cache=True, parallel=True, fastmath=_FM)
def splat_blocks(vals, org, flux, starts, blocks, out):  # pragma: no cover
    """``out += Σ flux[i] · footprint[i]`` over the sources ``starts[b]:starts[b + 1]`` of each
    block ``b`` in ``blocks``, blocks in parallel (the given blocks must not share camera rows)."""
    H, W = out.shape
    K = vals.shape[1]
    for j in prange(blocks.shape[0]):
        b = blocks[j]
        for i in range(starts[b], starts[b + 1]):
            f = flux[i]
            if f == 0.0 or not math.isfinite(f):
                continue
            x0 = org[i, 0]
            y0 = org[i, 1]
            if x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H:  # inside: unsigned indices
                ux = uint64(x0)
                for l in range(K):
                    uy = uint64(y0 + l)
                    for k in range(K):
                        out[uy, ux + uint64(k)] += f * vals[i, l, k]
                continue
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                for k in range(K):
                    xx = x0 + k
                    if 0 <= xx < W:
                        out[yy, xx] += f * vals[i, l, k]


@njit(cache=True, parallel=True)
def weights(model, flat, gain, read2, out):  # pragma: no cover
    """``out = 1 / variance``: ``flat² / (gain · max(model, 0) · flat + read²)``."""
    H, W = model.shape
    for y in prange(H):
        for x in range(W):
            m = model[y, x]
            if m < 0.0:
                m = 0.0
            f = flat[y, x]
            v = gain * m * f + read2
            out[y, x] = f * f / v if v > 0 else 0.0


@njit(cache=True, parallel=True, fastmath=_FM)
def weights_chi2(model, frame, flat, gain, read2, out):  # pragma: no cover
    """:func:`weights` and, in the same pass, χ² of ``frame`` against ``model``: ``(Σ w (c − M)²,
    count)`` over the pixels where the model is positive (branch-free, so that a row vectorises)."""
    H, W = model.shape
    s = np.zeros(H)
    c = np.zeros(H)
    for y in prange(H):
        a = np.float32(0.0)
        b = np.float32(0.0)
        for x in range(W):
            m = model[y, x]
            f = flat[y, x]
            v = np.float32(gain) * max(m, np.float32(0.0)) * f + np.float32(read2)
            wt = f * f / v if v > 0 else np.float32(0.0)
            out[y, x] = wt
            on = np.float32(1.0) if m > 0 else np.float32(0.0)
            d = frame[y, x] - m
            a += on * (d * d * wt)
            b += on
        s[y] = a
        c[y] = b
    return s.sum(), c.sum()


@njit(cache=True, parallel=True)
def zero(img):  # pragma: no cover
    """``img[...] = 0``, rows in parallel."""
    H, W = img.shape
    for y in prange(H):
        for x in range(W):
            img[y, x] = 0.0


@njit(cache=True, parallel=True)
def add_scaled(img, a, other):  # pragma: no cover
    """``img += a · other``, rows in parallel."""
    H, W = img.shape
    for y in prange(H):
        for x in range(W):
            img[y, x] += a * other[y, x]


@njit(cache=True, inline="always")
def _reaches(map_x, map_y, valid, y, x, lo_x, hi_x, lo_y, hi_y):  # pragma: no cover
    """Panel pixel ``(x, y)`` is valid and its camera position inside ``(lo, hi)`` in x and y: the
    one test :func:`lit_counts` counts and :func:`lit_fill` fills by (they must agree)."""
    return valid[y, x] and lo_x < map_x[y, x] < hi_x and lo_y < map_y[y, x] < hi_y


@njit(cache=True, parallel=True)
def lit_counts(map_x, map_y, valid, S, DY, DX, lo_x, hi_x, lo_y, hi_y, counts):  # pragma: no cover
    """Per lit panel row ``j`` (panel row ``DY + S·j``): how many lit pixels (columns ``DX + S·i``)
    are valid with their camera position inside ``(lo, hi)`` in x and y."""
    hp, wp = map_x.shape
    nj = counts.shape[0]
    for j in prange(nj):
        y = DY + S * j
        c = 0
        for x in range(DX, wp, S):
            if _reaches(map_x, map_y, valid, y, x, lo_x, hi_x, lo_y, hi_y):
                c += 1
        counts[j] = c


@njit(cache=True, parallel=True)
def lit_fill(map_x, map_y, valid, in_view, S, DY, DX, lo_x, hi_x, lo_y, hi_y, row_ptr, ys, xs, pos,
             view):  # pragma: no cover
    """The lit pixels :func:`lit_counts` counted, row by row from ``row_ptr``: panel ``ys``,
    ``xs``, camera ``pos`` and ``in_view``."""
    hp, wp = map_x.shape
    nj = row_ptr.shape[0] - 1
    for j in prange(nj):
        y = DY + S * j
        n = row_ptr[j]
        for x in range(DX, wp, S):
            if _reaches(map_x, map_y, valid, y, x, lo_x, hi_x, lo_y, hi_y):
                ys[n] = y
                xs[n] = x
                pos[n, 0] = map_x[y, x]
                pos[n, 1] = map_y[y, x]
                view[n] = in_view[y, x]
                n += 1


@njit(cache=True, parallel=True)
def dot(a, b):  # pragma: no cover
    """``a · b`` of two float64 vectors. Not BLAS: OpenBLAS's threads spin for a while after each
    call and took a core from the next numba kernel (a frame's gathers ran 2× slower)."""
    s = 0.0
    for i in prange(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(cache=True, parallel=True)
def cg_step(alpha, x, r, p, Ap, P):  # pragma: no cover
    """One conjugate-gradient update in one pass: ``x += α p``, ``r −= α Ap``; returns
    ``(r · P r, r · r)``."""
    rz = 0.0
    rr = 0.0
    for i in prange(x.shape[0]):
        x[i] += alpha * p[i]
        ri = r[i] - alpha * Ap[i]
        r[i] = ri
        rz += ri * P[i] * ri
        rr += ri * ri
    return rz, rr


@njit(cache=True, parallel=True)
def cg_direction(beta, p, r, P):  # pragma: no cover
    """``p = P r + β p``, in place."""
    for i in prange(p.shape[0]):
        p[i] = P[i] * r[i] + beta * p[i]


@njit(cache=True, parallel=True, fastmath=_FM)
def gather(vals, org, img, w, out):  # pragma: no cover
    """``out[i] = Σ F_i w img`` (the transpose of the splat, weighted): the full-field matvec's half."""
    H, W = img.shape
    N = vals.shape[0]
    K = vals.shape[1]
    for i in prange(N):
        x0 = org[i, 0]
        y0 = org[i, 1]
        s = 0.0
        if x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H:  # inside: unsigned indices
            ux = uint64(x0)
            for l in range(K):
                uy = uint64(y0 + l)
                for k in range(K):
                    s += vals[i, l, k] * w[uy, ux + uint64(k)] * img[uy, ux + uint64(k)]
            out[i] = s
            continue
        for l in range(K):
            yy = y0 + l
            if yy < 0 or yy >= H:
                continue
            for k in range(K):
                xx = x0 + k
                if 0 <= xx < W:
                    s += vals[i, l, k] * w[yy, xx] * img[yy, xx]
        out[i] = s


@njit(cache=True, parallel=True, fastmath=_FM)
def gather_normal(vals, org, frame, model, w, b, ax, diag):  # pragma: no cover
    """In one pass over the footprints: ``b = Fᵀ W frame`` (a solve's right-hand side), ``ax =
    Fᵀ W model`` (``A x`` for the fluxes the model was splatted from) and ``diag = Σ F² w`` (the
    normal equations' diagonal)."""
    H, W = frame.shape
    N = vals.shape[0]
    K = vals.shape[1]
    for i in prange(N):
        x0 = org[i, 0]
        y0 = org[i, 1]
        s = 0.0
        m = 0.0
        d = 0.0
        if x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H:  # inside: unsigned indices
            ux = uint64(x0)
            for l in range(K):
                uy = uint64(y0 + l)
                for k in range(K):
                    xu = ux + uint64(k)
                    f = vals[i, l, k]
                    fw = f * w[uy, xu]
                    s += fw * frame[uy, xu]
                    m += fw * model[uy, xu]
                    d += fw * f
        else:
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                for k in range(K):
                    xx = x0 + k
                    if 0 <= xx < W:
                        f = vals[i, l, k]
                        fw = f * w[yy, xx]
                        s += fw * frame[yy, xx]
                        m += fw * model[yy, xx]
                        d += fw * f
        b[i] = s
        ax[i] = m
        diag[i] = d


@njit(cache=True, parallel=True, fastmath=_FM)
def gather_diag(vals, org, w, diag):  # pragma: no cover
    """``diag = Σ F² w`` per source (the normal equations' diagonal)."""
    H, W = w.shape
    N = vals.shape[0]
    K = vals.shape[1]
    for i in prange(N):
        x0 = org[i, 0]
        y0 = org[i, 1]
        d = 0.0
        if x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H:  # inside: unsigned indices
            ux = uint64(x0)
            for l in range(K):
                uy = uint64(y0 + l)
                for k in range(K):
                    f = vals[i, l, k]
                    d += f * f * w[uy, ux + uint64(k)]
        else:
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                for k in range(K):
                    xx = x0 + k
                    if 0 <= xx < W:
                        f = vals[i, l, k]
                        d += f * f * w[yy, xx]
        diag[i] = d


@njit(cache=True, parallel=True)
def nearest_light(map_x, map_y, ok, low, H, W, near, m):  # pragma: no cover
    """Per panel pixel in ``ok``: ``near`` the flat index of the camera pixel nearest its mapped
    centre (clipped into the ``H × W`` frame) and ``m`` the light of ``low`` (a flat camera image)
    there; −1 and NaN elsewhere."""
    hp, wp = map_x.shape
    for y in prange(hp):
        for x in range(wp):
            if ok[y, x]:
                cx = min(max(np.rint(map_x[y, x]), 0.0), W - 1.0)
                cy = min(max(np.rint(map_y[y, x]), 0.0), H - 1.0)
                k = int(cy) * W + int(cx)
                near[y, x] = k
                m[y, x] = low[k]
            else:
                near[y, x] = -1
                m[y, x] = np.nan


@njit(cache=True, parallel=True)
def epsf_accumulate(px, py, vals, org, flux, frame, model, w, use, nx, ny, gx, gy, R, O, starts,
                    num, den):  # pragma: no cover
    """Oversampled footprint samples ``(c − M)/f + F`` at offset (camera pixel centre − source),
    weight ``f² w``, into the nearest ``1/O`` bin of the 4 field nodes around the source (bilinear
    field weights). ``num``, ``den`` ``(chunks, gy, gx, n, n)`` float64, one slab per chunk."""
    H, W = frame.shape
    K = vals.shape[1]
    n = num.shape[3]
    for ch in prange(starts.shape[0] - 1):
        for i in range(starts[ch], starts[ch + 1]):
            f = flux[i]
            if not use[i] or not (f > 0.0):
                continue
            x = px[i]
            y = py[i]
            tx = min(max(x / nx - 0.5, 0.0), gx - 1.0)
            ty = min(max(y / ny - 0.5, 0.0), gy - 1.0)
            jx = min(int(tx), max(gx - 2, 0))
            jy = min(int(ty), max(gy - 2, 0))
            ax = tx - jx
            ay = ty - jy
            jx1 = min(jx + 1, gx - 1)
            jy1 = min(jy + 1, gy - 1)
            x0 = org[i, 0]
            y0 = org[i, 1]
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                a = int(math.floor((yy - y + R + 0.5) * O + 0.5))
                if a < 0 or a >= n:
                    continue
                for k in range(K):
                    xx = x0 + k
                    if xx < 0 or xx >= W:
                        continue
                    b = int(math.floor((xx - x + R + 0.5) * O + 0.5))
                    if b < 0 or b >= n:
                        continue
                    r = (frame[yy, xx] - model[yy, xx]) / f + vals[i, l, k]
                    wt = f * f * w[yy, xx]
                    w00 = (1.0 - ax) * (1.0 - ay) * wt
                    w01 = ax * (1.0 - ay) * wt
                    w10 = (1.0 - ax) * ay * wt
                    w11 = ax * ay * wt
                    num[ch, jy, jx, a, b] += w00 * r
                    den[ch, jy, jx, a, b] += w00
                    num[ch, jy, jx1, a, b] += w01 * r
                    den[ch, jy, jx1, a, b] += w01
                    num[ch, jy1, jx, a, b] += w10 * r
                    den[ch, jy1, jx, a, b] += w10
                    num[ch, jy1, jx1, a, b] += w11 * r
                    den[ch, jy1, jx1, a, b] += w11
