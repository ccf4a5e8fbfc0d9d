"""The ``"numba"`` backend: the exact fast path.

How it is fast
--------------
* The :class:`~panelrectify.rectify.Remapper` precomputes, once, an integer base index into the
  flattened camera image (the top-left pixel of each sample's 2×2 neighbourhood) and the exact
  float32 fractional offsets ``fx, fy`` (``x - floor(x)`` is exact in float32). Invalid pixels point
  at sample 0 with zero weights, so the inner loop has no branch; the remapper writes the fill
  value afterwards.
* The two horizontally adjacent pixels of each neighbourhood row are read with **one** unaligned
  integer load of twice the element width (``_load_pair``): two loads per
  output pixel instead of four. On the 2-core test machine this halves the time of the kernel;
  the scalar gathers, not arithmetic or memory bandwidth, are what cost.
* ``prange`` over output rows (numba's thread pool, ``nogil=True`` so I/O threads keep running).

Why it is exact
---------------
fastmath is off (no reassociation, no FMA contraction). Each sample is computed in float64 with
exactly the operations of the ``"reference"`` backend (``t = a + fx (b - a)``,
``u = c + fx (d - c)``, ``v = t + fy (u - t)``), so the float64 value is bit-identical to the
reference; the float32 output differs from it only by the final rounding to float32 (half an ulp:
≤ 1.22e-4 DN below 4096, i.e. for 12-bit data), and the uint16 output (``rint``, ties to even,
clipped to [0, 65535], NaN → 0) is bit-identical.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

__all__ = ["NumbaBackend"]


@intrinsic
def _load_pair(typingctx: Any, arr: Any, i: Any) -> Any:
    """``(arr[i], arr[i + 1])`` with one unaligned load.

    ``arr`` is 1-D contiguous with 1-, 2- or 4-byte items; ``i + 1`` must be in bounds.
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
def _to_u16(v: float) -> np.uint16:
    if not v >= 0.0:  # negative or NaN
        return np.uint16(0)
    if v > 65535.0:
        return np.uint16(65535)
    return np.uint16(np.rint(v))


@njit(cache=True, inline="always")
def _lerp2(a, b, p, q, gx, gy):  # type: ignore[no-untyped-def]
    """Bilinear blend in float64, in the reference's order (no FMA contraction)."""
    t = np.float64(a) + gx * (np.float64(b) - np.float64(a))
    u = np.float64(p) + gx * (np.float64(q) - np.float64(p))
    return t + gy * (u - t)


@njit(cache=True, inline="always")
def _sample_mono(flat, w, i, gx, gy):  # type: ignore[no-untyped-def]
    a, b = _load_pair(flat, i)
    p, q = _load_pair(flat, i + w)
    return _lerp2(a, b, p, q, np.float64(gx), np.float64(gy))


@njit(parallel=True, cache=True, nogil=True)
def _remap_mono_f32(flat, w, idx, fx, fy, out):  # type: ignore[no-untyped-def]
    for r in prange(idx.shape[0]):
        for c in range(idx.shape[1]):
            out[r, c] = np.float32(_sample_mono(flat, w, idx[r, c], fx[r, c], fy[r, c]))


@njit(parallel=True, cache=True, nogil=True)
def _remap_mono_u16(flat, w, idx, fx, fy, out):  # type: ignore[no-untyped-def]
    for r in prange(idx.shape[0]):
        for c in range(idx.shape[1]):
            out[r, c] = _to_u16(_sample_mono(flat, w, idx[r, c], fx[r, c], fy[r, c]))


@njit(parallel=True, cache=True, nogil=True)
def _remap_colour(flat, w, idx, fx, fy, out, to_int):  # type: ignore[no-untyped-def]
    # flat: (H*W, C) C-contiguous; out: (Hp, Wp, C) float32 or uint16 (to_int)
    nch = flat.shape[1]
    for r in prange(idx.shape[0]):
        for c in range(idx.shape[1]):
            i = idx[r, c]
            gx = np.float64(fx[r, c])
            gy = np.float64(fy[r, c])
            for k in range(nch):
                v = _lerp2(flat[i, k], flat[i + 1, k], flat[i + w, k], flat[i + w + 1, k], gx, gy)
                if to_int:
                    out[r, c, k] = _to_u16(v)
                else:
                    out[r, c, k] = v


class NumbaBackend:
    """The exact fast path (see the module docstring)."""

    name = "numba"

    def prepare(self, remapper: Any) -> None:
        return None

    def remap(self, remapper: Any, state: Any, image: np.ndarray, out: np.ndarray) -> None:
        hc, wc = remapper.camera_shape
        args = (remapper.base_index, remapper.frac_x, remapper.frac_y, out)
        if image.ndim == 2:
            flat = image.reshape(-1)
            kernel = _remap_mono_u16 if out.dtype == np.uint16 else _remap_mono_f32
            kernel(flat, wc, *args)
        else:
            _remap_colour(image.reshape(hc * wc, image.shape[2]), wc, *args, out.dtype == np.uint16)

    @staticmethod
    def threads() -> int:
        """Number of threads numba's parallel loops use."""
        return int(numba.get_num_threads())
