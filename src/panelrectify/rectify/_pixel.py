"""The per-pixel math every rectify kernel shares: one exact bilinear sample, one cubic patch row.

These are the small jitted functions a GPU kernel mirrors line for line (``docs/backends.md``):

* :func:`sample_mono` — the exact bilinear value at camera (x, y), float64, in the reference's order;
* :func:`lerp2` — the blend of four neighbours (for colour, per channel);
* :func:`to_u16` — rounding to uint16 (ties to even, clipped, NaN → 0);
* :func:`patch_xy` — the map at one panel point from its cell's bicubic patch (:func:`row_poly`
  restricts a patch to a panel row, :func:`cubic` evaluates it along the row);
* :func:`load_pair`, :func:`load_quad`, :func:`prefetch` — wide loads and a cache hint (LLVM);
  :func:`u64_as_f64` — a bit cast.

numba keys a cached kernel on its own source file only: after editing this file, touch the files
whose kernels inline it (``_compact_kernels.py``, ``_numba.py``) or their cache keeps old code.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["cubic", "lerp2", "load_pair", "load_quad", "patch_xy", "prefetch", "row_poly", "sample_mono",
           "to_u16", "u64_as_f64"]


@intrinsic
def load_pair(typingctx: Any, arr: Any, i: Any) -> Any:
    """``(arr[i], arr[i + 1])`` with one unaligned load.

    ``arr`` is 1-D contiguous with 1-, 2- or 4-byte items; ``i + 1`` must be in bounds. Reading the
    two horizontal neighbours with one integer load of twice the width halves the gathers.
    """
    if not (
        isinstance(arr, types.Array)
        and arr.ndim == 1
        and isinstance(i, types.Integer)
        and arr.dtype.bitwidth in (8, 16, 32)
    ):
        return None
    sig = types.UniTuple(arr.dtype, 2)(arr, i)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        elem = context.get_data_type(signature.args[0].dtype)
        bits = signature.args[0].dtype.bitwidth
        # one integer load of twice the element width (little-endian: element i in the low half);
        # faster than a <2 x T> vector load + extractelement, which LLVM lowers poorly here
        wide = ir.IntType(2 * bits)
        ptr = builder.bitcast(builder.gep(ary.data, [idx]), wide.as_pointer())
        v = builder.load(ptr, align=bits // 8)
        lo = builder.trunc(v, ir.IntType(bits))
        hi = builder.trunc(builder.lshr(v, ir.Constant(wide, bits)), ir.IntType(bits))
        if not isinstance(elem, ir.IntType):
            lo, hi = builder.bitcast(lo, elem), builder.bitcast(hi, elem)
        return context.make_tuple(builder, signature.return_type, [lo, hi])

    return sig, codegen


@njit(cache=True, inline="always")
def to_u16(v: float) -> np.uint16:
    """Round to the nearest integer (ties to even), clip to [0, 65535]; NaN → 0 (branch-free)."""
    v = np.rint(v)
    v = v if v >= 0.0 else 0.0  # also NaN
    v = v if v <= 65535.0 else 65535.0
    return np.uint16(v)


@njit(cache=True, inline="always")
def lerp2(a, b, p, q, gx, gy):  # type: ignore[no-untyped-def]
    """Bilinear blend in float64, in the reference's order (no FMA contraction).

    ``t = a + gx (b - a)``, ``u = p + gx (q - p)``, ``v = t + gy (u - t)``: ``a, b`` the top pair,
    ``p, q`` the bottom pair, ``gx, gy`` the fractional offsets in [0, 1].
    """
    t = np.float64(a) + gx * (np.float64(b) - np.float64(a))
    u = np.float64(p) + gx * (np.float64(q) - np.float64(p))
    return t + gy * (u - t)


@njit(cache=True, inline="always")
def sample_mono(flat, w, xmax, ymax, x, y):  # type: ignore[no-untyped-def]
    """Exact bilinear value of the flattened ``(H·W,)`` image at camera (x, y), float64.

    ``xmax = W - 2``, ``ymax = H - 2``. The caller guarantees ``0 <= x <= W - 1`` and
    ``0 <= y <= H - 1`` (the valid spans do), where truncation is ``floor``; the top-left
    neighbour is clamped anyway, so a position off by rounding can never read outside the image.
    """
    x0 = min(max(np.int64(x), 0), xmax)
    y0 = min(max(np.int64(y), 0), ymax)
    i = y0 * w + x0
    a, b = load_pair(flat, i)
    p, q = load_pair(flat, i + w)
    return lerp2(a, b, p, q, x - np.float64(x0), y - np.float64(y0))


@njit(cache=True, inline="always")
def cubic(b0, b1, b2, b3, t):  # type: ignore[no-untyped-def]
    """``b0 + t (b1 + t (b2 + t b3))`` (Horner, float64, no FMA contraction)."""
    return b0 + t * (b1 + t * (b2 + t * b3))


@njit(cache=True, inline="always")
def row_poly(coef, j, i, c, ty):  # type: ignore[no-untyped-def]
    """Cell ``(j, i)``'s polynomial for coordinate ``c`` restricted to one panel row
    (``ty = y - oy[j]``): ``(b0, b1, b2, b3)`` with value ``b0 + b1 t + b2 t² + b3 t³`` at
    ``t = x - ox[i]``."""
    k = coef[j, i, c]  # (4, 4): k[p, q] multiplies t**p ty**q
    return (cubic(k[0, 0], k[0, 1], k[0, 2], k[0, 3], ty), cubic(k[1, 0], k[1, 1], k[1, 2], k[1, 3], ty),
            cubic(k[2, 0], k[2, 1], k[2, 2], k[2, 3], ty), cubic(k[3, 0], k[3, 1], k[3, 2], k[3, 3], ty))


@njit(cache=True, inline="always")
def patch_xy(coef, ox, oy, j, i, x, y):  # type: ignore[no-untyped-def]
    """Camera (x, y) of panel point (x, y) in cell ``(j, i)``: the whole per-pixel map evaluation.

    A GPU kernel computes exactly this per thread (cell from ``col_cell``/``row_cell``), then
    :func:`sample_mono`. The CPU kernels evaluate the same expression, vectorised along rows.
    """
    ty = y - oy[j]
    t = x - ox[i]
    a0, a1, a2, a3 = row_poly(coef, j, i, 0, ty)
    e0, e1, e2, e3 = row_poly(coef, j, i, 1, ty)
    return cubic(a0, a1, a2, a3, t), cubic(e0, e1, e2, e3, t)


@intrinsic
def load_quad(typingctx: Any, arr: Any, i: Any, w: Any) -> Any:
    """The 2×2 neighbourhood ``arr[i], arr[i+1], arr[i+w], arr[i+w+1]`` of a 1-D uint16 image
    packed into one uint64 (low to high), with two unaligned 32-bit loads."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.dtype == types.uint16
            and isinstance(i, types.Integer) and isinstance(w, types.Integer)):
        return None
    sig = types.uint64(arr, i, w)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        wid = context.cast(builder, args[2], signature.args[2], types.intp)
        i32, i64 = ir.IntType(32), ir.IntType(64)
        top = builder.bitcast(builder.gep(ary.data, [idx]), i32.as_pointer())
        bot = builder.bitcast(builder.gep(ary.data, [builder.add(idx, wid)]), i32.as_pointer())
        a = builder.zext(builder.load(top, align=2), i64)
        b = builder.zext(builder.load(bot, align=2), i64)
        return builder.or_(a, builder.shl(b, ir.Constant(i64, 32)))

    return sig, codegen


@intrinsic
def prefetch(typingctx: Any, arr: Any, i: Any) -> Any:
    """Hint the cache to fetch ``arr[i]``'s line (``llvm.prefetch``, read, high locality)."""
    if not (isinstance(arr, types.Array) and isinstance(i, types.Integer)):
        return None
    sig = types.void(arr, i)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        from numba.core import cgutils

        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        ptr = builder.bitcast(builder.gep(ary.data, [idx]), ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [ptr.type, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        builder.call(fn, [ptr, i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def u64_as_f64(typingctx: Any, v: Any) -> Any:
    """The float64 whose bits are the uint64 ``v`` (a bit cast, no conversion; vectorises)."""
    if not (isinstance(v, types.Integer) and v.bitwidth == 64):
        return None
    sig = types.float64(v)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen
