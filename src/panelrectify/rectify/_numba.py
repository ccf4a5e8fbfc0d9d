"""The ``"numba"`` backend: the exact fast path, for a :class:`~panelrectify.rectify.CompactMap`
(:meth:`NumbaBackend.remap_compact`, kernels in ``_compact_kernels``) and for a dense-map
:class:`~panelrectify.rectify.Remapper` (:meth:`NumbaBackend.remap`, below).

How the dense-map path is fast
------------------------------
* The :class:`~panelrectify.rectify.Remapper` precomputes, once, an integer base index into the
  flattened camera image (the top-left pixel of each sample's 2×2 neighbourhood) and the exact
  float32 fractional offsets ``fx, fy`` (``x - floor(x)`` is exact in float32). Invalid pixels point
  at sample 0 with zero weights, so the inner loop has no branch; the remapper writes the fill
  value afterwards.
* The two horizontally adjacent pixels of each neighbourhood row are read with **one** unaligned
  integer load of twice the element width (``load_pair``): two loads per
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
from numba import njit, prange

from ._pixel import lerp2, load_pair, to_u16

__all__ = ["NumbaBackend"]


@njit(cache=True, inline="always")
def _sample_mono(flat, w, i, gx, gy):  # type: ignore[no-untyped-def]
    a, b = load_pair(flat, i)
    p, q = load_pair(flat, i + w)
    return lerp2(a, b, p, q, np.float64(gx), np.float64(gy))


@njit(parallel=True, cache=True, nogil=True)
def _remap_mono_f32(flat, w, idx, fx, fy, out):  # type: ignore[no-untyped-def]
    for r in prange(idx.shape[0]):
        for c in range(idx.shape[1]):
            out[r, c] = np.float32(_sample_mono(flat, w, idx[r, c], fx[r, c], fy[r, c]))


@njit(parallel=True, cache=True, nogil=True)
def _remap_mono_u16(flat, w, idx, fx, fy, out):  # type: ignore[no-untyped-def]
    for r in prange(idx.shape[0]):
        for c in range(idx.shape[1]):
            out[r, c] = to_u16(_sample_mono(flat, w, idx[r, c], fx[r, c], fy[r, c]))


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
                v = lerp2(flat[i, k], flat[i + 1, k], flat[i + w, k], flat[i + w + 1, k], gx, gy)
                if to_int:
                    out[r, c, k] = to_u16(v)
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

    def remap_compact(self, cmap: Any, image: np.ndarray, out: np.ndarray, fill: float) -> None:
        """Rectify through a :class:`~panelrectify.rectify.CompactMap`: the map is evaluated in the
        kernel, row by row, and ``fill`` written outside its spans."""
        from ._compact_kernels import rectify

        hc, wc = cmap.camera_shape
        nch = 1 if image.ndim == 2 else image.shape[2]
        sp = cmap.spans
        dst = out if out.flags.c_contiguous else np.empty(out.shape, out.dtype)
        rectify(image.reshape(hc * wc, nch), hc, wc, *cmap.kernel_args(), sp.ptr, sp.spans,
                dst.reshape(out.shape[0], out.shape[1], nch), fill, out.dtype == np.uint16)
        if dst is not out:
            out[...] = dst

    @staticmethod
    def threads() -> int:
        """Number of threads numba's parallel loops use."""
        return int(numba.get_num_threads())
