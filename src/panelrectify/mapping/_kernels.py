"""numba kernels of the dense-map hot path (private)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def rows_combine(T, idx, w, cell_ok, cy, cx, out, valid):  # pragma: no cover - compiled
    """``out[y, x] = Σ_t w[y, t] · T[idx[y] + t, x]`` where ``cell_ok[cy[y], cx[x]]``, else NaN.

    T (n, W) float64; idx (H,) int64; w (H, k) float64; cell_ok (a, b) bool; cy (H,), cx (W,) int64;
    out (H, W) float32/float64; valid (H, W) bool (written).
    """
    H, W = out.shape
    k = w.shape[1]
    nan = np.nan
    for y in range(H):
        a = idx[y]
        cyy = cy[y]
        for x in range(W):
            if cell_ok[cyy, cx[x]]:
                s = 0.0
                for t in range(k):
                    s += w[y, t] * T[a + t, x]
                out[y, x] = s
                valid[y, x] = True
            else:
                out[y, x] = nan
                valid[y, x] = False
