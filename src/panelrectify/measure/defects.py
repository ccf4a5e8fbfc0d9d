"""Pixel defects: dead, dim and bright panel pixels relative to their local median.

A pixel's ``relative`` is its flux over the median of the measured pixels in the ``window × window``
(default 15 × 15) neighbourhood around it; dead below 0.2, dim below 0.85, bright above 1.15 by
default (:class:`DefectThresholds`). Candidates are found against a fast reference (block
medians, bilinearly interpolated) and then judged on the exact local median.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["DefectThresholds", "find_defects", "local_reference", "local_median_at", "DEFECT_KINDS",
           "LOCAL_WINDOW"]

#: The kinds of pixel defect, in the order reports list them.
DEFECT_KINDS: tuple[str, ...] = ("dead", "dim", "bright")
#: Side of the local median every defect and mura figure is relative to, panel px.
LOCAL_WINDOW = 15


@dataclass(frozen=True)
class DefectThresholds:
    """Thresholds on ``relative`` (flux over the local median) and the median's window.

    >>> DefectThresholds().kind(0.5), DefectThresholds().kind(1.2), DefectThresholds().kind(1.0)
    ('dim', 'bright', None)
    """

    dead: float = 0.2
    dim: float = 0.85
    bright: float = 1.15
    window: int = LOCAL_WINDOW

    def __post_init__(self) -> None:
        if not (0 <= self.dead < self.dim < 1 < self.bright):
            raise InvalidInputError(
                f"defect thresholds must satisfy 0 <= dead < dim < 1 < bright, got dead={self.dead}, "
                f"dim={self.dim}, bright={self.bright}"
            )
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 3 \
                or self.window % 2 == 0:
            raise InvalidInputError(f"defect window must be an odd int >= 3, got {self.window!r}")

    def kind(self, relative: float) -> str | None:
        if relative < self.dead:
            return "dead"
        if relative < self.dim:
            return "dim"
        if relative > self.bright:
            return "bright"
        return None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _block_medians(flux: np.ndarray, b: int) -> np.ndarray:
    """NaN-aware median of each ``b × b`` block (partial blocks padded with NaN); NaN if empty."""
    H, W = flux.shape
    nh, nw = -(-H // b), -(-W // b)
    pad = np.full((nh * b, nw * b), np.nan, np.float32)
    pad[:H, :W] = flux
    blocks = pad.reshape(nh, b, nw, b).transpose(0, 2, 1, 3).reshape(nh, nw, b * b)
    s = np.sort(blocks, axis=2)  # NaN sort last
    n = np.isfinite(blocks).sum(axis=2)
    lo = np.take_along_axis(s, np.maximum((n - 1) // 2, 0)[..., None], axis=2)[..., 0]
    hi = np.take_along_axis(s, np.maximum(n // 2, 0)[..., None], axis=2)[..., 0]
    med = 0.5 * (lo + hi)
    med[n == 0] = np.nan
    return med


def local_reference(flux: np.ndarray, window: int = LOCAL_WINDOW) -> np.ndarray:
    """A fast smooth local median: ``window``-block medians interpolated bilinearly, float32.

    Matches the exact sliding median to well under a percent where the flux varies slowly (mura);
    used to pick candidates, which :func:`local_median_at` then judges exactly.
    """
    import cv2

    H, W = flux.shape
    med = _block_medians(flux, window)
    fill = np.nanmedian(med) if np.isfinite(med).any() else 1.0
    med = np.where(np.isfinite(med), med, fill).astype(np.float32)
    nh, nw = med.shape
    up = cv2.resize(med, (nw * window, nh * window), interpolation=cv2.INTER_LINEAR)
    return up[:H, :W]


def local_median_at(flux: np.ndarray, xy: np.ndarray, window: int = LOCAL_WINDOW) -> np.ndarray:
    """Exact NaN-aware median of the ``window × window`` neighbourhood of each panel (x, y), ``(K,)``.

    NaN where the neighbourhood holds no measured pixel. Vectorised (sorted patches), in chunks.
    """
    r = window // 2
    out = np.full(len(xy), np.nan)
    if len(xy) == 0:
        return out
    pad = np.pad(flux.astype(np.float32), r, constant_values=np.nan)
    d = np.arange(-r, r + 1)
    step = 65536
    for a in range(0, len(xy), step):
        p = xy[a:a + step]
        ys = p[:, 1, None, None] + r + d[None, :, None]
        xs = p[:, 0, None, None] + r + d[None, None, :]
        s = np.sort(pad[ys, xs].reshape(len(p), -1), axis=1)  # NaN sort last
        n = np.isfinite(s).sum(axis=1)
        lo = np.take_along_axis(s, np.maximum((n - 1) // 2, 0)[:, None], axis=1)[:, 0]
        hi = np.take_along_axis(s, np.maximum(n // 2, 0)[:, None], axis=1)[:, 0]
        m = 0.5 * (lo.astype(np.float64) + hi)
        m[n == 0] = np.nan
        out[a:a + step] = m
    return out


def find_defects(
    flux: np.ndarray,
    *,
    thresholds: DefectThresholds | None = None,
    sigma: np.ndarray | None = None,
    min_snr: float = 5.0,
) -> list[dict[str, Any]]:
    """Dead, dim and bright pixels of a flux map, as ``defects.json`` lists them.

    >>> f = np.ones((40, 50), np.float32); f[10, 20] = 0.0; f[30, 7] = 1.4
    >>> [(d["x"], d["y"], d["kind"]) for d in find_defects(f)]
    [(20, 10, 'dead'), (7, 30, 'bright')]

    Parameters
    ----------
    flux : (H_panel, W_panel) ndarray of float
        Measured flux, NaN where not measured (never a defect, never part of a median).
    thresholds : DefectThresholds, optional
    sigma : (H_panel, W_panel) ndarray, optional
        1-σ of ``flux``; a pixel counts only if it is ``min_snr`` σ beyond the threshold's side of 1
        (``|flux − median| > min_snr · σ``), so that unmeasurable noisy pixels are not reported.

    Returns
    -------
    list of dict
        ``{"x": int, "y": int, "kind": "dead" | "dim" | "bright", "relative": float}`` in panel
        pixels, row-major order (by y, then x).
    """
    th = DefectThresholds() if thresholds is None else thresholds
    f = np.asarray(flux, dtype=np.float32)
    if f.ndim != 2:
        raise InvalidInputError(f"flux must be an (H, W) map, got shape {f.shape}")
    ref = local_reference(f, th.window)
    with np.errstate(all="ignore"):
        rel = f / ref
    margin = 1.1  # the fast reference is within a few % of the exact median
    cand = np.isfinite(rel) & ((rel < th.dim * margin) | (rel > th.bright / margin))
    ys, xs = np.nonzero(cand)
    xy = np.stack([xs, ys], axis=1)
    med = local_median_at(f, xy, th.window)
    vals = f[ys, xs].astype(np.float64)
    with np.errstate(all="ignore"):
        r = vals / med
    ok = np.isfinite(r) & (med > 0)
    kind = np.full(len(r), "", dtype="<U6")
    kind[ok & (r > th.bright)] = "bright"
    kind[ok & (r < th.dim)] = "dim"
    kind[ok & (r < th.dead)] = "dead"
    keep = kind != ""
    if sigma is not None:
        s = np.asarray(sigma, np.float64)[ys, xs]
        keep &= ~(np.isfinite(s) & (np.abs(vals - med) < min_snr * s))
    return [{"x": int(xs[k]), "y": int(ys[k]), "kind": str(kind[k]), "relative": float(r[k])}
            for k in np.nonzero(keep)[0]]
