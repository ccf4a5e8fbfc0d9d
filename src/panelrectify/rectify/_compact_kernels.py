"""numba kernels that evaluate a :class:`~panelrectify.rectify.CompactMap` where the pixels are.

A panel row is processed in chunks of at most ``CH`` pixels, in three passes over small buffers
that stay in the L1 cache:

0. per row, every cell's bicubic patch restricted to the row (:func:`_row_polys`: the values of
   :func:`~._pixel.row_poly`, vectorised over the cells);
1. *positions* — cell by cell, the row polynomial evaluated at every pixel (:func:`~._pixel.cubic`,
   float64 Horner, no FMA contraction) and turned into the flat index of the 2×2 neighbourhood and
   the fractional offsets. Independent per pixel, so LLVM vectorises it (AVX2/AVX-512);
2. *gather* — the four neighbours of each pixel (one 64-bit word per pixel for uint16 images), the
   lines prefetched during pass 1;
3. *blend* — the float64 bilinear blend in the reference's order, rounded once to the output
   dtype; vectorised.

Measured on the 2-core test machine (``docs/backends.md``): forward differences along the row
(three additions per coordinate and pixel, an obvious first design) are a loop-carried chain that
cannot be vectorised and ran 2.4× slower than this; direct evaluation also has no drift to
re-anchor. Every kernel computes positions with the same expression, so the sample spans found by
:func:`inside_runs` are exactly the pixels the rectify kernels find inside.

Arguments shared by all kernels (the compact form's arrays, see ``docs/backends.md``):
``rcoef (ncy, 2, 4, 4, ncx) float64`` (``CompactMap.row_coef``), ``ox (ncx,)``, ``oy (ncy,)``
float64 cell origins, ``colx (W,) float64`` the panel columns 0, 1, … as floats,
``col_start (ncx + 1,) int64`` first panel column of each cell column, ``col_cell (W,) int64``
and ``row_cell (H,) int64`` the cell of each panel column / row, ``ptr (H + 1,) int64`` and
``spans (n, 2) int64`` the CSR list of ``[lo, hi)`` column spans of each row.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from ._pixel import cubic, lerp2, load_pair, load_quad, prefetch, to_u16, u64_as_f64

__all__ = ["dense_rows", "inside_runs", "rectify"]

CH = 464  # pixels per chunk: ~14 KB of buffers (not a multiple of 4 KB: no 4K aliasing)
RB = 8  # panel rows per parallel task


@njit(cache=True, inline="always")
def _row_polys(rcoef, j, ty, rp):  # pragma: no cover - compiled
    """Every cell's polynomials restricted to one panel row (``ty = y - oy[j]``), into ``rp (8,
    ncx)``: ``rp[4 c + p, i]`` is the coefficient of ``t**p`` of coordinate ``c`` in cell ``(j, i)``
    (the values of :func:`~._pixel.row_poly`, bit for bit). One loop over the cells per term,
    vectorised: evaluated cell by cell in scalar code it cost ~40 % of the position pass."""
    k = rcoef[j]  # (2, 4, 4, ncx)
    for c in range(2):
        for p in range(4):
            k0, k1, k2, k3 = k[c, p, 0], k[c, p, 1], k[c, p, 2], k[c, p, 3]
            dst = rp[4 * c + p]
            for i in range(dst.shape[0]):
                dst[i] = cubic(k0[i], k1[i], k2[i], k3[i], ty)


@njit(cache=True, inline="always")
def _cell(rp, ox, i):  # pragma: no cover - compiled
    """Cell ``i``'s row polynomials ``a0…a3`` (x), ``b0…b3`` (y) and its origin ``ox[i]``."""
    return rp[0, i], rp[1, i], rp[2, i], rp[3, i], rp[4, i], rp[5, i], rp[6, i], rp[7, i], ox[i]


@njit(cache=True, inline="always")
def _row_positions(rp, ox, colx, col_start, col_cell, lo, hi, xs, ys, base):  # pragma: no cover
    """Camera (x, y) of pixels ``[lo, hi)`` of one row into ``xs[k - base]``, ``ys[k - base]``:
    cell by cell, the row polynomials ``rp`` (:func:`_row_polys`) evaluated per pixel
    (vectorised)."""
    k = lo
    while k < hi:
        i = col_cell[k]
        ke = min(hi, col_start[i + 1])
        a0, a1, a2, a3, b0, b1, b2, b3, o = _cell(rp, ox, i)
        cx = colx[k:ke]
        m0 = np.uint64(k - base)  # unsigned offsets: no negative-index fix-up in the vector loop
        for m in range(np.uint64(ke - k)):
            t = cx[m] - o  # the column as float64 from a table: no int -> float conversion
            xs[m0 + m] = cubic(a0, a1, a2, a3, t)
            ys[m0 + m] = cubic(b0, b1, b2, b3, t)
        k = ke


@njit(cache=True, inline="always")
def _positions(rp, ox, colx, col_start, col_cell, c, e, xmax, ymax, wc, idx, fx,
               fy):  # pragma: no cover
    """Pass 1 for pixels ``[c, e)`` of one row: ``idx[m]`` (flat index of the top-left neighbour,
    int32), ``fx[m]``, ``fy[m]`` (fractional offsets) for ``m = k - c``; the positions of
    :func:`_row_positions`, bit for bit, turned into samples in the same loop."""
    fxmax, fymax, fwc = np.float64(xmax), np.float64(ymax), np.float64(wc)
    k = c
    while k < e:
        i = col_cell[k]
        ke = min(e, col_start[i + 1])
        a0, a1, a2, a3, b0, b1, b2, b3, o = _cell(rp, ox, i)
        cx = colx[k:ke]
        m0 = np.uint64(k - c)
        for m in range(np.uint64(ke - k)):
            t = cx[m] - o
            x = cubic(a0, a1, a2, a3, t)
            y = cubic(b0, b1, b2, b3, t)
            # floor and clamp in float64 and the flat index y0·W + x0 in float64 (exact below
            # 2**31), then one float64 -> int32 conversion: float64 <-> int64 conversions have no
            # AVX2 instruction (AVX-512DQ only) and kept this loop scalar on AVX2 CPUs. No clamp
            # at 0: inside the spans x, y >= 0 (found with these very positions by inside_runs)
            x0 = min(np.floor(x), fxmax)
            y0 = min(np.floor(y), fymax)
            idx[m0 + m] = np.int32(y0 * fwc + x0)
            fx[m0 + m] = x - x0
            fy[m0 + m] = y - y0
        k = ke


def _new_buffer(flat):  # type: ignore[no-untyped-def]  # pragma: no cover - replaced by overload
    raise NotImplementedError


@overload(_new_buffer)
def _new_buffer_impl(flat):  # type: ignore[no-untyped-def]
    if flat.dtype == types.uint16:  # one word per pixel: the whole 2×2 neighbourhood
        return lambda flat: np.empty((1, CH), np.uint64)
    return lambda flat: np.empty((4, CH), flat.dtype)


_MAGIC = np.uint64(0x4330000000000000)  # the bits of 2**52: 2**52 + v for v < 2**32 in the mantissa
_TWO52 = 4503599627370496.0


def _gather_blend(flat, wc, idx, fx, fy, n, buf, orow, c, to_int):  # type: ignore  # pragma: no cover
    raise NotImplementedError


@overload(_gather_blend)
def _gather_blend_impl(flat, wc, idx, fx, fy, n, buf, orow, c, to_int):  # type: ignore
    """Passes 2 and 3 for ``n`` pixels: ``orow[c + m]`` from ``idx``, ``fx``, ``fy``."""
    if flat.dtype == types.uint16:
        def quad(flat, wc, idx, fx, fy, n, buf, orow, c, to_int):  # type: ignore[no-untyped-def]
            q = buf[0]
            for m in range(n):
                q[m] = load_quad(flat, np.int64(idx[m]), wc)
            base = np.uint64(c)
            mask = np.uint64(0xFFFF)
            for m in range(np.uint64(n)):
                v = q[m]
                # each 16-bit value to float64 without a conversion instruction: OR it into the
                # mantissa of 2**52 and subtract 2**52 (exact); int64 -> float64 has no AVX2
                # instruction, and narrowing the lanes to int32 first cost shuffles
                t = lerp2(u64_as_f64((v & mask) | _MAGIC) - _TWO52,
                          u64_as_f64(((v >> np.uint64(16)) & mask) | _MAGIC) - _TWO52,
                          u64_as_f64(((v >> np.uint64(32)) & mask) | _MAGIC) - _TWO52,
                          u64_as_f64((v >> np.uint64(48)) | _MAGIC) - _TWO52, fx[m], fy[m])
                if to_int:
                    orow[base + m] = to_u16(t)
                else:
                    orow[base + m] = t

        return quad

    def pairs(flat, wc, idx, fx, fy, n, buf, orow, c, to_int):  # type: ignore[no-untyped-def]
        a, b, p, q = buf[0], buf[1], buf[2], buf[3]
        for m in range(n):
            i = np.int64(idx[m])
            a[m], b[m] = load_pair(flat, i)
            p[m], q[m] = load_pair(flat, i + wc)
        base = np.uint64(c)
        for m in range(np.uint64(n)):
            t = lerp2(a[m], b[m], p[m], q[m], fx[m], fy[m])
            if to_int:
                orow[base + m] = to_u16(t)
            else:
                orow[base + m] = t

    return pairs


@njit(parallel=True, cache=True, nogil=True)
def rectify(image, hc, wc, rcoef, ox, oy, colx, col_start, col_cell, row_cell, ptr, spans, out,
            fill, to_int):  # pragma: no cover - compiled
    """Rectify: ``out[r, c, :]`` is the bilinear sample at the patch position where ``c`` lies in
    one of row ``r``'s spans, else ``fill``. ``image`` is ``(hc * wc, C)`` with ``hc * wc < 2**31``,
    ``out`` ``(H, W, C)`` (mono: C = 1); ``to_int`` rounds to uint16 (``out`` uint16), else
    float32. One kernel for mono and colour halves the signatures to compile."""
    hp, wp, nch = out.shape
    ncx = rcoef.shape[-1]
    xmax, ymax = wc - 2, hc - 2
    fill_out = np.float64(to_u16(fill)) if to_int else fill
    if nch == 1:
        flat = image.reshape(hc * wc)
        out2 = out.reshape(hp, wp)
    else:  # unused placeholders of the same types
        flat = image[:1, 0].copy()
        out2 = out[:, :, 0].copy()
    for blk in prange((hp + RB - 1) // RB):
        idx = np.empty(CH, np.int32)
        fx = np.empty(CH)
        fy = np.empty(CH)
        rp = np.empty((8, ncx))
        buf = _new_buffer(flat)
        for r in range(blk * RB, min(hp, blk * RB + RB)):
            j = row_cell[r]
            _row_polys(rcoef, j, np.float64(r) - oy[j], rp)
            if nch > 1:
                _colour_row(image, wc, rp, ox, colx, col_start, col_cell, ptr, spans, r, xmax,
                            ymax, idx, fx, fy, out[r], fill_out, to_int)
                continue
            orow = out2[r]
            c = 0
            for s in range(ptr[r], ptr[r + 1]):
                lo, hi = spans[s, 0], spans[s, 1]
                for k in range(c, lo):
                    orow[k] = fill_out
                c = lo
                while c < hi:
                    e = min(hi, c + CH)
                    _positions(rp, ox, colx, col_start, col_cell, c, e, xmax, ymax, wc, idx, fx,
                               fy)
                    for m in range(0, e - c, 16):  # one line of uint16 covers ~25 panel px
                        prefetch(flat, idx[m])
                        prefetch(flat, idx[m] + wc)
                    _gather_blend(flat, wc, idx, fx, fy, e - c, buf, orow, c, to_int)
                    c = e
            for k in range(c, wp):
                orow[k] = fill_out


@njit(cache=True)
def _colour_row(image, wc, rp, ox, colx, col_start, col_cell, ptr, spans, r, xmax, ymax, idx, fx,
                fy, orow, fill_out, to_int):  # pragma: no cover - compiled
    """One row of :func:`rectify` for a colour image: ``orow (W, C)``."""
    nch = orow.shape[1]
    orow[:, :] = fill_out
    for s in range(ptr[r], ptr[r + 1]):
        c, hi = spans[s, 0], spans[s, 1]
        while c < hi:
            e = min(hi, c + CH)
            _positions(rp, ox, colx, col_start, col_cell, c, e, xmax, ymax, wc, idx, fx, fy)
            for m in range(e - c):
                q = np.int64(idx[m])
                for ch in range(nch):
                    v = lerp2(image[q, ch], image[q + 1, ch], image[q + wc, ch],
                              image[q + wc + 1, ch], fx[m], fy[m])
                    if to_int:
                        orow[c + m, ch] = to_u16(v)
                    else:
                        orow[c + m, ch] = v
            c = e


@njit(parallel=True, cache=True, nogil=True)
def dense_rows(rcoef, ox, oy, colx, col_start, col_cell, row_cell, ptr, spans, map_x, map_y,
               valid):  # pragma: no cover - compiled
    """The patch positions at every pixel of the spans (``map_x``, ``map_y``, float32 or float64;
    NaN and ``valid`` False elsewhere): the dense map, for export only."""
    hp, wp = map_x.shape
    for r in prange(hp):
        xs = np.full(wp, np.nan)
        ys = np.full(wp, np.nan)
        rp = np.empty((8, rcoef.shape[-1]))
        vr = valid[r]
        vr[:] = False
        j = row_cell[r]
        _row_polys(rcoef, j, np.float64(r) - oy[j], rp)
        for s in range(ptr[r], ptr[r + 1]):
            lo, hi = spans[s, 0], spans[s, 1]
            _row_positions(rp, ox, colx, col_start, col_cell, lo, hi, xs, ys, 0)
            vr[lo:hi] = True
        for k in range(wp):
            map_x[r, k] = xs[k]
            map_y[r, k] = ys[k]


@njit(cache=True, inline="always")
def _all_inside(xs, ys, lo, hi, xhi, yhi):  # pragma: no cover - compiled
    """Whether every position of ``[lo, hi)`` lies in ``[0, xhi] × [0, yhi]`` (NaN: no)."""
    bad = 0
    for k in range(np.uint64(lo), np.uint64(hi)):
        bad += not (xs[k] >= 0.0 and xs[k] <= xhi and ys[k] >= 0.0 and ys[k] <= yhi)
    return bad == 0


@njit(parallel=True, cache=True, nogil=True)
def inside_runs(rcoef, ox, oy, colx, col_start, col_cell, row_cell, ptr, spans, xhi, yhi, runs,
                counts):  # pragma: no cover - compiled
    """Per row ``r``, the runs of its support spans whose positions lie in ``[0, xhi] × [0, yhi]``:
    ``runs[r, :counts[r]]`` (``[lo, hi)`` pairs). A row with more runs than ``runs`` has room for
    gets ``counts[r] = -1`` (the caller retries with more room)."""
    hp = row_cell.shape[0]
    wp = col_cell.shape[0]
    room = runs.shape[1]
    for r in prange(hp):
        xs = np.empty(wp)
        ys = np.empty(wp)
        rp = np.empty((8, rcoef.shape[-1]))
        j = row_cell[r]
        _row_polys(rcoef, j, np.float64(r) - oy[j], rp)
        n = 0
        for s in range(ptr[r], ptr[r + 1]):
            lo, hi = spans[s, 0], spans[s, 1]
            _row_positions(rp, ox, colx, col_start, col_cell, lo, hi, xs, ys, 0)
            if _all_inside(xs, ys, lo, hi, xhi, yhi):  # the common case: one run, no scan
                if n < room:
                    runs[r, n, 0] = lo
                    runs[r, n, 1] = hi
                n += 1
                continue
            start = -1
            for k in range(lo, hi + 1):
                ins = k < hi and xs[k] >= 0.0 and xs[k] <= xhi and ys[k] >= 0.0 and ys[k] <= yhi
                if ins and start < 0:
                    start = k
                elif not ins and start >= 0:
                    if n < room:
                        runs[r, n, 0] = start
                        runs[r, n, 1] = k
                    n += 1
                    start = -1
        counts[r] = n if n <= room else -1


@njit(parallel=True, cache=True, nogil=True)
def area_rows(coef, ox, oy, col_cell, row_cell, ptr, spans, out):  # pragma: no cover - compiled
    """``|det J|`` of the patches (camera px² per panel px²) at every pixel of the spans, NaN
    elsewhere; ``coef`` ``(ncy, ncx, 2, 4, 4)``, ``coef[.., c, p, q]`` multiplying ``tx^p ty^q``."""
    hp, wp = out.shape
    for r in prange(hp):
        orow = out[r]
        orow[:] = np.nan
        j = row_cell[r]
        ty = np.float64(r) - oy[j]
        py0, py1, py2, py3 = 1.0, ty, ty * ty, ty * ty * ty
        dy1, dy2, dy3 = 1.0, 2.0 * ty, 3.0 * ty * ty
        for s in range(ptr[r], ptr[r + 1]):
            for k in range(spans[s, 0], spans[s, 1]):
                i = col_cell[k]
                tx = np.float64(k) - ox[i]
                px1, px2, px3 = tx, tx * tx, tx * tx * tx
                dx1, dx2, dx3 = 1.0, 2.0 * tx, 3.0 * tx * tx
                jj = np.zeros(4)  # d x/d u, d x/d v, d y/d u, d y/d v
                for c in range(2):
                    a = coef[j, i, c]
                    # d/du: sum over p >= 1 of p tx^(p-1) * sum_q a[p, q] ty^q
                    q1 = a[1, 0] * py0 + a[1, 1] * py1 + a[1, 2] * py2 + a[1, 3] * py3
                    q2 = a[2, 0] * py0 + a[2, 1] * py1 + a[2, 2] * py2 + a[2, 3] * py3
                    q3 = a[3, 0] * py0 + a[3, 1] * py1 + a[3, 2] * py2 + a[3, 3] * py3
                    jj[2 * c] = dx1 * q1 + dx2 * q2 + dx3 * q3
                    # d/dv: sum over q >= 1 of q ty^(q-1) * sum_p a[p, q] tx^p
                    r1 = a[0, 1] + a[1, 1] * px1 + a[2, 1] * px2 + a[3, 1] * px3
                    r2 = a[0, 2] + a[1, 2] * px1 + a[2, 2] * px2 + a[3, 2] * px3
                    r3 = a[0, 3] + a[1, 3] * px1 + a[2, 3] * px2 + a[3, 3] * px3
                    jj[2 * c + 1] = dy1 * r1 + dy2 * r2 + dy3 * r3
                orow[k] = abs(jj[0] * jj[3] - jj[1] * jj[2])
