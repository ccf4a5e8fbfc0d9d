"""The per-pixel noise floor the estimator is judged against: the Cramér–Rao bound of one panel
pixel's flux given its exact footprint and the per-camera-pixel variance of its capture (shot noise
of all the light there + read noise), its neighbours treated as known.

:func:`noise_floor` takes footprints in DN; :func:`panelrectify.evaluation.footprints.exact_footprints`
renders them with the simulator.
"""

from __future__ import annotations

import numba
import numpy as np

from ..errors import InvalidInputError

__all__ = ["noise_floor"]


@numba.njit(cache=True, parallel=True)
def _fisher(vals, org, var, out):  # pragma: no cover
    H, W = var.shape
    N, K = vals.shape[0], vals.shape[1]
    for i in numba.prange(N):
        s = 0.0
        for l in range(K):
            y = org[i, 1] + l
            if y < 0 or y >= H:
                continue
            for k in range(K):
                x = org[i, 0] + k
                if 0 <= x < W and var[y, x] > 0:
                    s += vals[i, l, k] * vals[i, l, k] / var[y, x]
        out[i] = s


def noise_floor(footprint_dn: np.ndarray, origin: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Relative 1-σ floor of each source's flux: ``1 / sqrt(Σ_q F_q² / var_q)``.

    >>> F = np.zeros((1, 3, 3)); F[0, 1, 1] = 100.0          # all the light in one pixel
    >>> float(noise_floor(F, np.array([[0, 0]]), np.full((3, 3), 100.0))[0])   # √100 / 100
    0.1

    Parameters
    ----------
    footprint_dn : (N, K, K) ndarray of float
        Each source's expected signal (DN of the corrected frame) in the window at ``origin``.
    origin : (N, 2) ndarray of int
        Camera (x, y) of each window's top-left pixel, (x, y), not numpy axis order.
    variance : (H_cam, W_cam) ndarray of float
        Per-camera-pixel variance of the capture (DN²), e.g. ``NoiseModel.variance(expected)``.

    Returns
    -------
    (N,) ndarray of float64
        ``σ_f / f``; inf where the window holds no signal.
    """
    F = np.ascontiguousarray(footprint_dn, dtype=np.float64)
    o = np.ascontiguousarray(origin, dtype=np.int64)
    v = np.ascontiguousarray(variance, dtype=np.float64)
    if F.ndim != 3 or F.shape[1] != F.shape[2] or o.shape != (len(F), 2) or v.ndim != 2:
        raise InvalidInputError(
            f"noise_floor needs footprints (N, K, K), origins (N, 2) and a 2-D variance, got "
            f"{F.shape}, {o.shape}, {v.shape}"
        )
    info = np.empty(len(F))
    _fisher(F, o, v, info)
    with np.errstate(divide="ignore"):
        return 1.0 / np.sqrt(info)
