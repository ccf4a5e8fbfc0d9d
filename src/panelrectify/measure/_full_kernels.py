"""numba kernels of the full-field deconvolution (:mod:`.deconvolve`): the separable footprints'
splat (the general ones take :func:`~._kernels.splat_blocks`) and the weighted gather with the
smoothness term fused in (two passes over the footprints per conjugate-gradient iteration), the neighbour preconditioner, the vector updates, the start, and
the footprints of a separable PSF as two factors per source.

Footprints are those of :mod:`.footprint` (``(N, K, K)`` float32 values, ``(N, 2)`` int64 camera
origins (x0, y0)), or ``gx``, ``gy`` ``(N, K)`` with ``values[i, l, k] = gy[i, l] gx[i, k]``;
``nb`` ``(N, 4)`` holds each source's four panel neighbours (``N`` where none). Windows wholly
inside the image take a path without per-pixel bounds tests, unrolled for 7×7.
"""

from __future__ import annotations

import math

from numba import njit, prange

__all__: list[str] = []

_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, inline="always")
def _smoothness(v, nb, i, lam):  # pragma: no cover
    """Source ``i``'s row of ``λ L v``: ``λ Σ (v_i − v_q)`` over its neighbours ``q`` (``N``: none)."""
    N = v.shape[0]
    s = 0.0
    for m in range(4):
        q = nb[i, m]
        if q < N:
            s += lam * (v[i] - v[q])
    return s


@njit(cache=True, parallel=True, fastmath=_FM)
def gather_smooth(vals, org, wimg, v, nb, lam, out):  # pragma: no cover
    """``out[i] = Σ F_i wimg + λ Σ_nb (v_i − v_nb)``: the normal operator's product with ``v``,
    ``wimg`` the splat of ``v`` times the weights; returns ``v · out``."""
    H, W = wimg.shape
    N = vals.shape[0]
    K = vals.shape[1]
    tot = 0.0
    for i in prange(N):
        x0 = org[i, 0]
        y0 = org[i, 1]
        s = 0.0
        inner = x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H
        if inner and K == 7:  # unrolled, as in splat_sep
            for l in range(7):
                yy = y0 + l
                s += (vals[i, l, 0] * wimg[yy, x0] + vals[i, l, 1] * wimg[yy, x0 + 1]
                      + vals[i, l, 2] * wimg[yy, x0 + 2] + vals[i, l, 3] * wimg[yy, x0 + 3]
                      + vals[i, l, 4] * wimg[yy, x0 + 4] + vals[i, l, 5] * wimg[yy, x0 + 5]
                      + vals[i, l, 6] * wimg[yy, x0 + 6])
        elif inner:
            for l in range(K):
                ri = wimg[y0 + l, x0:x0 + K]
                fv = vals[i, l]
                for k in range(K):
                    s += fv[k] * ri[k]
        else:
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                for k in range(K):
                    xx = x0 + k
                    if 0 <= xx < W:
                        s += vals[i, l, k] * wimg[yy, xx]
        if lam != 0.0:
            s += _smoothness(v, nb, i, lam)
        out[i] = s
        tot += v[i] * s
    return tot


@njit(cache=True, parallel=True, fastmath=_FM)
def weigh(img, w):  # pragma: no cover
    """``img *= w`` (rows in parallel)."""
    H, W = img.shape
    for y in prange(H):
        for x in range(W):
            img[y, x] *= w[y, x]


@njit(cache=True, parallel=True, fastmath=_FM)
def cg_step(x, r, p, Ap, alpha):  # pragma: no cover
    """``x += α p``, ``r −= α Ap``; returns ``r · r``."""
    b = 0.0
    for i in prange(x.shape[0]):
        x[i] += alpha * p[i]
        ri = r[i] - alpha * Ap[i]
        r[i] = ri
        b += ri * ri
    return b


@njit(cache=True, parallel=True, fastmath=_FM)
def precondition(r, sp, nb, c, z):  # pragma: no cover
    """``z = D (I − c N) D r`` with ``D = diag(sp)`` (``sp``: the inverse square root of the
    normal operator's diagonal) and ``N`` the sum over the four panel neighbours (``nb``);
    returns ``r · z``. Symmetric, and positive definite for ``0 <= c < 1/4``: on the whole grid
    its symbol is ``1 − 2c (cos ω_x + cos ω_y) >= 1 − 4c``, and a grid with holes takes a
    principal submatrix."""
    N = r.shape[0]
    tot = 0.0
    for i in prange(N):
        s = 0.0
        for m in range(4):
            q = nb[i, m]
            if q < N:
                s += sp[q] * r[q]
        zi = sp[i] * (sp[i] * r[i] - c * s)
        z[i] = zi
        tot += r[i] * zi
    return tot


@njit(cache=True, parallel=True, fastmath=_FM)
def cg_direction(p, z, beta):  # pragma: no cover
    """``p = z + β p``."""
    for i in prange(p.shape[0]):
        p[i] = z[i] + beta * p[i]


@njit(cache=True, parallel=True)
def neighbours(grid, jj, ii, nb, deg):  # pragma: no cover
    """``nb[i]``: the indices in ``grid`` (``(rows, cols)``, −1 where no source) of source ``i``'s
    left, right, upper and lower neighbour, ``N`` where none; ``deg[i]`` their count."""
    N = jj.shape[0]
    rows, cols = grid.shape
    for i in prange(N):
        j = jj[i]
        c = ii[i]
        d = 0
        for m in range(4):
            y = j + (1 if m == 3 else 0) - (1 if m == 2 else 0)
            x = c + (1 if m == 1 else 0) - (1 if m == 0 else 0)
            q = N
            if 0 <= y < rows and 0 <= x < cols and grid[y, x] >= 0:
                q = grid[y, x]
                d += 1
            nb[i, m] = q
        deg[i] = d


@njit(cache=True, parallel=True, fastmath=_FM)
def gather_start(vals, org, img, ones, w, b, a1, diag):  # pragma: no cover
    """In one pass over the footprints: ``b = Fᵀ W img`` (the right-hand side), ``a1 = Fᵀ W ones``
    (``ones`` the splat of 1: the row sums of ``Fᵀ W F``) and ``diag = Σ F² w``."""
    H, W = img.shape
    N = vals.shape[0]
    K = vals.shape[1]
    for i in prange(N):
        x0 = org[i, 0]
        y0 = org[i, 1]
        s = 0.0
        m = 0.0
        d = 0.0
        if x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H:
            for l in range(K):
                rc = img[y0 + l, x0:x0 + K]
                ro = ones[y0 + l, x0:x0 + K]
                rw = w[y0 + l, x0:x0 + K]
                fv = vals[i, l]
                for k in range(K):
                    fw = fv[k] * rw[k]
                    s += fw * rc[k]
                    m += fw * ro[k]
                    d += fw * fv[k]
        else:
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                for k in range(K):
                    xx = x0 + k
                    if 0 <= xx < W:
                        fw = vals[i, l, k] * w[yy, xx]
                        s += fw * img[yy, xx]
                        m += fw * ones[yy, xx]
                        d += fw * vals[i, l, k]
        b[i] = s
        a1[i] = m
        diag[i] = d


# ------------------------------------------------------------------ separable footprints
# A separable PSF's footprint is gy[i, l] · gx[i, k] (each factor summing to 1): 2K numbers per
# source instead of K², read by the same splat and gathers.


@njit(cache=True, parallel=True, fastmath=_FM)
def eval_factors(px, py, u, v, R, O, H, W, gx, gy, org, inside):  # pragma: no cover
    """Footprints of sources at camera ``(px, py)`` from a separable PSF table ``T = u vᵀ``
    (``u`` along y, ``v`` along x, ``(2R + 1)·O + 1`` samples each) as the factors ``gx``, ``gy``
    ``(N, K)`` (``vals[i, l, k] = gy[i, l] gx[i, k]``, each factor summing to 1): the values
    :func:`~._kernels.eval_footprints` gives on that table (a bilinear blend of separable phases
    is the product of the two axes' linear blends, renormalised); origins, and the fraction of
    the light inside the ``H × W`` frame."""
    N = px.shape[0]
    K = 2 * R + 1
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
        x0 = int(cx) - R
        y0 = int(cy) - R
        sx = 0.0
        sy = 0.0
        ix_in = 0.0
        iy_in = 0.0
        for k in range(K):
            a = (1.0 - fx) * v[k * O + ix] + fx * v[k * O + ix + 1]
            b = (1.0 - fy) * u[k * O + iy] + fy * u[k * O + iy + 1]
            gx[i, k] = a
            gy[i, k] = b
            sx += a
            sy += b
            if 0 <= x0 + k < W:
                ix_in += a
            if 0 <= y0 + k < H:
                iy_in += b
        ivx = 1.0 / sx if sx > 0 else 0.0
        ivy = 1.0 / sy if sy > 0 else 0.0
        for k in range(K):
            gx[i, k] *= ivx
            gy[i, k] *= ivy
        org[i, 0] = x0
        org[i, 1] = y0
        inside[i] = ix_in * ivx * iy_in * ivy


@njit(cache=True, parallel=True, fastmath=_FM)
def splat_sep(gx, gy, org, flux, starts, blocks, out):  # pragma: no cover
    """:func:`splat` of separable footprints."""
    H, W = out.shape
    K = gx.shape[1]
    for j in prange(blocks.shape[0]):
        b = blocks[j]
        for i in range(starts[b], starts[b + 1]):
            f = flux[i]
            if f == 0.0 or not math.isfinite(f):
                continue
            x0 = org[i, 0]
            y0 = org[i, 1]
            hx = gx[i]
            inner = x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H
            if inner and K == 7:  # unrolled: 40 % faster than the loop
                h0, h1, h2, h3, h4, h5, h6 = hx[0], hx[1], hx[2], hx[3], hx[4], hx[5], hx[6]
                for l in range(7):
                    fl = f * gy[i, l]
                    yy = y0 + l
                    out[yy, x0] += fl * h0
                    out[yy, x0 + 1] += fl * h1
                    out[yy, x0 + 2] += fl * h2
                    out[yy, x0 + 3] += fl * h3
                    out[yy, x0 + 4] += fl * h4
                    out[yy, x0 + 5] += fl * h5
                    out[yy, x0 + 6] += fl * h6
            elif inner:
                for l in range(K):
                    row = out[y0 + l, x0:x0 + K]
                    fl = f * gy[i, l]
                    for k in range(K):
                        row[k] += fl * hx[k]
            else:
                for l in range(K):
                    yy = y0 + l
                    if yy < 0 or yy >= H:
                        continue
                    fl = f * gy[i, l]
                    for k in range(K):
                        xx = x0 + k
                        if 0 <= xx < W:
                            out[yy, xx] += fl * hx[k]


@njit(cache=True, parallel=True, fastmath=_FM)
def gather_smooth_sep(gx, gy, org, wimg, v, nb, lam, out):  # pragma: no cover
    """:func:`gather_smooth` of separable footprints."""
    H, W = wimg.shape
    N = gx.shape[0]
    K = gx.shape[1]
    tot = 0.0
    for i in prange(N):
        x0 = org[i, 0]
        y0 = org[i, 1]
        hx = gx[i]
        s = 0.0
        inner = x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H
        if inner and K == 7:  # unrolled, as in splat_sep
            h0, h1, h2, h3, h4, h5, h6 = hx[0], hx[1], hx[2], hx[3], hx[4], hx[5], hx[6]
            for l in range(7):
                yy = y0 + l
                t = (h0 * wimg[yy, x0] + h1 * wimg[yy, x0 + 1] + h2 * wimg[yy, x0 + 2]
                     + h3 * wimg[yy, x0 + 3] + h4 * wimg[yy, x0 + 4] + h5 * wimg[yy, x0 + 5]
                     + h6 * wimg[yy, x0 + 6])
                s += gy[i, l] * t
        elif inner:
            for l in range(K):
                ri = wimg[y0 + l, x0:x0 + K]
                t = 0.0
                for k in range(K):
                    t += hx[k] * ri[k]
                s += gy[i, l] * t
        else:
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                t = 0.0
                for k in range(K):
                    xx = x0 + k
                    if 0 <= xx < W:
                        t += hx[k] * wimg[yy, xx]
                s += gy[i, l] * t
        if lam != 0.0:
            s += _smoothness(v, nb, i, lam)
        out[i] = s
        tot += v[i] * s
    return tot


@njit(cache=True, parallel=True, fastmath=_FM)
def gather_start_sep(gx, gy, org, img, ones, w, b, a1, diag):  # pragma: no cover
    """:func:`gather_start` of separable footprints."""
    H, W = img.shape
    N = gx.shape[0]
    K = gx.shape[1]
    for i in prange(N):
        x0 = org[i, 0]
        y0 = org[i, 1]
        hx = gx[i]
        s = 0.0
        m = 0.0
        d = 0.0
        inner = x0 >= 0 and y0 >= 0 and x0 + K <= W and y0 + K <= H
        if inner and K == 7:  # unrolled, as in splat_sep
            h0, h1, h2, h3, h4, h5, h6 = hx[0], hx[1], hx[2], hx[3], hx[4], hx[5], hx[6]
            for l in range(7):
                yy = y0 + l
                gl = gy[i, l]
                w0 = h0 * w[yy, x0]
                w1 = h1 * w[yy, x0 + 1]
                w2 = h2 * w[yy, x0 + 2]
                w3 = h3 * w[yy, x0 + 3]
                w4 = h4 * w[yy, x0 + 4]
                w5 = h5 * w[yy, x0 + 5]
                w6 = h6 * w[yy, x0 + 6]
                s += gl * (w0 * img[yy, x0] + w1 * img[yy, x0 + 1] + w2 * img[yy, x0 + 2]
                           + w3 * img[yy, x0 + 3] + w4 * img[yy, x0 + 4] + w5 * img[yy, x0 + 5]
                           + w6 * img[yy, x0 + 6])
                m += gl * (w0 * ones[yy, x0] + w1 * ones[yy, x0 + 1] + w2 * ones[yy, x0 + 2]
                           + w3 * ones[yy, x0 + 3] + w4 * ones[yy, x0 + 4] + w5 * ones[yy, x0 + 5]
                           + w6 * ones[yy, x0 + 6])
                d += gl * gl * (w0 * h0 + w1 * h1 + w2 * h2 + w3 * h3 + w4 * h4 + w5 * h5 + w6 * h6)
        elif inner:
            for l in range(K):
                rc = img[y0 + l, x0:x0 + K]
                ro = ones[y0 + l, x0:x0 + K]
                rw = w[y0 + l, x0:x0 + K]
                gl = gy[i, l]
                ts = 0.0
                tm = 0.0
                td = 0.0
                for k in range(K):
                    hw = hx[k] * rw[k]
                    ts += hw * rc[k]
                    tm += hw * ro[k]
                    td += hw * hx[k]
                s += gl * ts
                m += gl * tm
                d += gl * gl * td
        else:
            for l in range(K):
                yy = y0 + l
                if yy < 0 or yy >= H:
                    continue
                gl = gy[i, l]
                for k in range(K):
                    xx = x0 + k
                    if 0 <= xx < W:
                        f = gl * hx[k]
                        fw = f * w[yy, xx]
                        s += fw * img[yy, xx]
                        m += fw * ones[yy, xx]
                        d += fw * f
        b[i] = s
        a1[i] = m
        diag[i] = d


@njit(cache=True, parallel=True, fastmath=_FM)
def cg_start(b, a1, diag, deg, lam, smooth, P, sp, x):  # pragma: no cover
    """The solve's start, in place: ``P`` the inverse diagonal ``1 / (diag + λ deg)`` (0 where
    ``diag`` is not positive: held), ``sp = sqrt(P)``, ``b`` zeroed where held, ``x = b / a1``
    (``smooth``) or ``b P``."""
    for i in prange(b.shape[0]):
        d = diag[i]
        p = 1.0 / max(d + lam * deg[i], 1e-30) if d > 0 else 0.0
        P[i] = p
        sp[i] = math.sqrt(p)
        bi = b[i] if p > 0 else 0.0
        b[i] = bi
        if smooth:
            x[i] = bi / a1[i] if a1[i] > 0 else 0.0
        else:
            x[i] = bi * p


@njit(cache=True, parallel=True, fastmath=_FM)
def residual(b, Ap, P, r):  # pragma: no cover
    """``r = b − Ap`` (0 where ``P`` is 0); returns ``(r · r, b · b)``."""
    rr = 0.0
    bb = 0.0
    for i in prange(b.shape[0]):
        ri = b[i] - Ap[i] if P[i] > 0 else 0.0
        r[i] = ri
        rr += ri * ri
        bb += b[i] * b[i]
    return rr, bb
