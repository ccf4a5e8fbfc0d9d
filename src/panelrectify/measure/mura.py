"""Mura: the panel's low-frequency luminance relative to its mean, and its summary statistics.

:func:`mura_map` is the flux with defects replaced by their local median, smoothed by a
NaN-aware Gaussian (σ = 8 panel px by default) and divided by the mean over measured pixels.
:func:`mura_stats` gives the uniformity (min / max of the map), its extremes and RMS, and the
standard deviation of the relative flux averaged over ``n × n`` blocks at a few scales.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from .defects import LOCAL_WINDOW

__all__ = ["mura_map", "mura_stats", "SCALES"]

#: block sides (panel px) at which mura_stats gives the standard deviation
SCALES = (1, 4, 16, 64)


def _clean(flux: np.ndarray, defects: Sequence[dict[str, Any]] | None, window: int) -> np.ndarray:
    f = np.array(flux, dtype=np.float32)  # a copy
    if defects:
        from .defects import local_median_at

        xy = np.array([[d["x"], d["y"]] for d in defects], np.int64)
        f[xy[:, 1], xy[:, 0]] = local_median_at(f, xy, window)
    return f


def mura_map(flux: np.ndarray, *, defects: Sequence[dict[str, Any]] | None = None,
             sigma_px: float = 8.0, window: int = LOCAL_WINDOW) -> np.ndarray:
    """Low-frequency map of ``flux`` relative to the panel mean, float32, NaN where flux is NaN.

    >>> f = np.ones((64, 80), np.float32); f[:, 40:] = 1.1
    >>> m = mura_map(f)
    >>> round(float(m[32, 5]), 3), round(float(m[32, 75]), 3)
    (0.952, 1.048)
    """
    import cv2

    if flux.ndim != 2:
        raise InvalidInputError(f"flux must be an (H, W) map, got shape {flux.shape}")
    if not sigma_px > 0:
        raise InvalidInputError(f"sigma_px must be > 0, got {sigma_px!r}")
    f = _clean(flux, defects, window)
    ok = np.isfinite(f)
    if not ok.any():
        return np.full(f.shape, np.nan, np.float32)
    mean = float(f[ok].mean())
    w = ok.astype(np.float32)
    num = cv2.GaussianBlur(np.where(ok, f, 0).astype(np.float32), (0, 0), sigma_px,
                           borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(w, (0, 0), sigma_px, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(all="ignore"):
        m = num / (den * np.float32(mean))
    m[~ok] = np.nan
    return m.astype(np.float32)


def _block_std(rel: np.ndarray, n: int) -> float:
    H, W = rel.shape
    h, w = H // n * n, W // n * n
    if h == 0 or w == 0:
        return float("nan")
    b = rel[:h, :w].reshape(h // n, n, w // n, n)
    ok = np.isfinite(b).all(axis=(1, 3))  # whole blocks only
    if not ok.any():
        return float("nan")
    means = b.mean(axis=(1, 3))[ok]
    return float(means.std())


def mura_stats(flux: np.ndarray, mura: np.ndarray, *, defects: Sequence[dict[str, Any]] | None = None,
               scales: Sequence[int] = SCALES, window: int = LOCAL_WINDOW) -> dict[str, Any]:
    """Summary of the mura (JSON-able): uniformity, extremes, RMS, std at ``scales``.

    ``uniformity`` is min / max of the low-frequency map (1 = perfectly uniform);
    ``std_at_scale[str(n)]`` the standard deviation of the relative flux (defects replaced by their
    local median) averaged over ``n × n`` blocks; all relative to the panel mean.
    """
    ok = np.isfinite(mura)
    if not ok.any():
        return {"measured_pixels": 0}
    f = _clean(flux, defects, window)
    fm = np.isfinite(f)
    rel = f / float(f[fm].mean()) - 1.0
    m = mura[ok]
    return {
        "measured_pixels": int(ok.sum()),
        "uniformity": float(m.min() / m.max()),
        "min": float(m.min()),
        "max": float(m.max()),
        "rms": float(np.sqrt(np.mean((m - 1.0) ** 2))),
        "std_at_scale": {str(int(n)): _block_std(rel, int(n)) for n in scales},
    }
