"""numba-cuda kernels of the ``"cuda"`` backend: the compact map evaluated per thread, bilinear exact.

One thread per panel pixel (``cuda.grid(2)`` = column, row). Each device function mirrors its
CPU twin in ``_pixel.py`` line for line — same float64 operations in the same order — so that the
camera positions, the 2×2 neighbourhoods and the float64 sample are bit-identical to the
``"numba"`` backend's:

* :func:`cubic` ↔ ``_pixel.cubic`` (Horner), :func:`row_poly` ↔ ``_pixel.row_poly``,
  :func:`patch_xy` ↔ ``_pixel.patch_xy``;
* :func:`lerp2` ↔ ``_pixel.lerp2``, :func:`to_u16` ↔ ``_pixel.to_u16``; the kernel's index and
  fractions ↔ ``_compact_kernels._positions``.

No FMA contraction: libNVVM contracts ``a * b + c`` into one ``fma`` by default (its ``-fma=1``;
numba-cuda's ``fastmath=False`` does not turn that off and ``cuda.jit`` has no option that does).
Every product here is therefore :func:`mul`, libdevice's ``__nv_dmul_rn`` (``mul.rn.f64``: a
multiply with an explicit rounding modifier, which the PTX ISA has the optimizer treat
conservatively, i.e. leave unfused), and the additions are plain. Under the CUDA
simulator (``NUMBA_ENABLE_CUDASIM=1``) libdevice has no implementation, so :func:`mul` is the
Python product of two float64 (also one IEEE rounding) and :func:`rint` is ``numpy.rint``.
Texture fetches are not used: CUDA's hardware bilinear filter keeps 8 fractional bits of weight.
"""

from __future__ import annotations

import numpy as np
from numba import cuda
from numba.core import config

__all__ = ["BLOCK", "SIMULATED", "cubic", "lerp2", "mul", "patch_xy", "rectify", "rint", "row_poly",
           "to_u16"]

SIMULATED = bool(config.ENABLE_CUDASIM)
BLOCK = (64, 4)  # threads per block (columns, rows): 256, a warp's 32 neighbours along a row

if SIMULATED:
    def mul(a, b):  # type: ignore[no-untyped-def]
        """``a * b`` rounded once (the simulator runs Python: no contraction possible)."""
        return a * b

    rint = np.rint
else:  # pragma: no cover - needs a GPU
    from numba.cuda.libdevice import dmul_rn as mul
    from numba.cuda.libdevice import rint


@cuda.jit(device=True)
def cubic(b0, b1, b2, b3, t):  # type: ignore[no-untyped-def]
    """``b0 + t (b1 + t (b2 + t b3))`` (Horner, float64, products never fused)."""
    return b0 + mul(t, b1 + mul(t, b2 + mul(t, b3)))


@cuda.jit(device=True)
def row_poly(coef, j, i, c, ty):  # type: ignore[no-untyped-def]
    """Cell ``(j, i)``'s polynomial for coordinate ``c`` restricted to the row ``ty = y - oy[j]``:
    ``(b0, b1, b2, b3)``, the coefficients of ``t**0 … t**3`` (``t = x - ox[i]``)."""
    return (cubic(coef[j, i, c, 0, 0], coef[j, i, c, 0, 1], coef[j, i, c, 0, 2], coef[j, i, c, 0, 3], ty),
            cubic(coef[j, i, c, 1, 0], coef[j, i, c, 1, 1], coef[j, i, c, 1, 2], coef[j, i, c, 1, 3], ty),
            cubic(coef[j, i, c, 2, 0], coef[j, i, c, 2, 1], coef[j, i, c, 2, 2], coef[j, i, c, 2, 3], ty),
            cubic(coef[j, i, c, 3, 0], coef[j, i, c, 3, 1], coef[j, i, c, 3, 2], coef[j, i, c, 3, 3], ty))


@cuda.jit(device=True)
def patch_xy(coef, ox, oy, j, i, x, y):  # type: ignore[no-untyped-def]
    """Camera (x, y) of panel point (x, y) in cell ``(j, i)``."""
    ty = y - oy[j]
    t = x - ox[i]
    a0, a1, a2, a3 = row_poly(coef, j, i, 0, ty)
    e0, e1, e2, e3 = row_poly(coef, j, i, 1, ty)
    return cubic(a0, a1, a2, a3, t), cubic(e0, e1, e2, e3, t)


@cuda.jit(device=True)
def lerp2(a, b, p, q, gx, gy):  # type: ignore[no-untyped-def]
    """``t = a + gx (b - a)``, ``u = p + gx (q - p)``, ``t + gy (u - t)`` in float64."""
    t = np.float64(a) + mul(gx, np.float64(b) - np.float64(a))
    u = np.float64(p) + mul(gx, np.float64(q) - np.float64(p))
    return t + mul(gy, u - t)


@cuda.jit(device=True)
def to_u16(v):  # type: ignore[no-untyped-def]
    """Round to the nearest integer (ties to even), clip to [0, 65535]; NaN → 0."""
    v = rint(v)
    v = v if v >= 0.0 else 0.0  # also NaN
    v = v if v <= 65535.0 else 65535.0
    return np.uint16(v)


@cuda.jit(cache=True)
def rectify(image, hc, wc, coef, ox, oy, col_cell, row_cell, ptr, spans, out, fill_out,
            to_int):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """``out[r, c, :]``: the bilinear sample at the patch position where column ``c`` lies in one
    of row ``r``'s spans, else ``fill_out``. ``image`` ``(hc * wc, C)``, ``out`` ``(H, W, C)``
    float32, or uint16 with ``to_int`` (``fill_out`` then already rounded)."""
    c, r = cuda.grid(2)
    hp, wp, nch = out.shape
    if r >= hp or c >= wp:
        return
    inside = False
    for s in range(ptr[r], ptr[r + 1]):
        inside = inside or (spans[s, 0] <= c and c < spans[s, 1])
    if not inside:
        for ch in range(nch):
            out[r, c, ch] = fill_out
        return
    x, y = patch_xy(coef, ox, oy, row_cell[r], col_cell[c], np.float64(c), np.float64(r))
    x0 = min(max(np.int64(x), 0), wc - 2)
    y0 = min(max(np.int64(y), 0), hc - 2)
    gx = x - np.float64(x0)
    gy = y - np.float64(y0)
    q = y0 * wc + x0
    for ch in range(nch):
        v = lerp2(image[q, ch], image[q + 1, ch], image[q + wc, ch], image[q + wc + 1, ch], gx, gy)
        if to_int:
            out[r, c, ch] = to_u16(v)
        else:
            out[r, c, ch] = v
