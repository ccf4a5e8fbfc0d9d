"""Acceptance: the checks a window at a predicted dot position must pass to be a dot.

:func:`inspect_windows` measures one blob per window in one compiled pass (background and noise
from the window's border, peak, area, spread, centroid, flux, largest single-pixel spike);
:func:`guided_acceptance` and :func:`local_acceptance` turn that into accept/reject with a reason
per dot; :func:`check_seed_exposure` refuses captures whose dots are saturated or too dark.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from scipy.spatial import cKDTree

from ..threads import split_run
from ..errors import PatternNotFoundError
from ..mapping import Homography
from ..pattern import DotGridSpec
from .background import eval_background, fit_ring
from .blobs import Blobs

__all__ = ["Measure", "check_seed_exposure", "guided_acceptance", "inspect_windows",
           "local_acceptance", "ratio_text"]

#: ``measure(pred (n, 2), pitch (n,), ref_flux (n,), ref_area (n,), ij (n, 2)) -> (accept (n,),
#: xy (n, 2), flux, area, peak, reasons (list of (code, text) pairs), outside (n,))``
Measure = Callable[..., tuple[Any, ...]]


@numba.njit(cache=True, nogil=True, inline="always")
def _largest_spike(g, d2, r2, w):  # pragma: no cover - compiled
    """Largest excess of one pixel of ``g[:w, :w]`` within ``d2 <= r2`` over its 4 neighbours (a
    hot pixel stands out; a dot does not)."""
    spike = 0.0
    for yy in range(1, w - 1):
        for xx in range(1, w - 1):
            if d2[yy, xx] > r2:
                continue
            m4 = max(max(g[yy - 1, xx], g[yy + 1, xx]), max(g[yy, xx - 1], g[yy, xx + 1]))
            sp = g[yy, xx] - m4
            if sp > spike:
                spike = sp
    return spike


@numba.njit(cache=True, nogil=True)
def _inspect_kernel(img, px, py, radius, half_max, half_min):  # pragma: no cover - compiled
    n = px.shape[0]
    H, W = img.shape
    wm = 2 * half_max + 1
    out = np.full((n, 11), np.nan)
    RX = np.empty(4 * (wm - 1))
    RY = np.empty(4 * (wm - 1))
    RV = np.empty(4 * (wm - 1))
    coef = np.zeros(6)
    g = np.empty((wm, wm))
    d2 = np.empty((wm, wm))
    for k in range(n):
        out[k, 9] = 0.0
        if not (np.isfinite(px[k]) and np.isfinite(py[k])):
            continue
        cx = int(np.rint(px[k]))
        cy = int(np.rint(py[k]))
        # shrink the window at the image edge, down to half_min
        half = min(half_max, cx, cy, W - 1 - cx, H - 1 - cy)
        if half < half_min:
            continue
        w = 2 * half + 1
        out[k, 9] = 1.0
        # the background: robust quadratic surface through the window's border (.background)
        m = 0
        for t in range(w):
            for yy in (0, w - 1):
                RX[m] = (t - half) / half
                RY[m] = (yy - half) / half
                RV[m] = img[cy - half + yy, cx - half + t]
                m += 1
        for t in range(1, w - 1):
            for xx in (0, w - 1):
                RX[m] = (xx - half) / half
                RY[m] = (t - half) / half
                RV[m] = img[cy - half + t, cx - half + xx]
                m += 1
        noise = max(fit_ring(RX, RY, RV, m, coef), 0.5)
        ox = px[k] - cx
        oy = py[k] - cy
        r = min(radius[k], float(half))
        r2 = r * r
        re2 = max(r - 1.0, 0.0) ** 2
        peak = -np.inf
        raw = -np.inf
        for yy in range(w):
            for xx in range(w):
                v = float(img[cy - half + yy, cx - half + xx])
                bg = eval_background(coef, (xx - half) / half, (yy - half) / half)
                g[yy, xx] = v - bg
                dd = (xx - half - ox) ** 2 + (yy - half - oy) ** 2
                d2[yy, xx] = dd
                if dd <= r2:
                    if v - bg > peak:
                        peak = v - bg
                    if v > raw:
                        raw = v
        S = 0.0
        Sx = 0.0
        Sy = 0.0
        area = 0.0
        ux = 0.0
        uy = 0.0
        uxx = 0.0
        uyy = 0.0
        flux = 0.0
        edge = 0.0
        for yy in range(w):
            for xx in range(w):
                if d2[yy, xx] > r2:
                    continue
                v = g[yy, xx]
                if v >= 0.2 * peak:
                    flux += v
                if peak > 0 and v >= 0.5 * peak:
                    ax = xx - half
                    ay = yy - half
                    area += 1
                    S += v
                    Sx += v * ax
                    Sy += v * ay
                    ux += ax
                    uy += ay
                    uxx += ax * ax
                    uyy += ay * ay
                    if d2[yy, xx] > re2:
                        edge = 1.0
        out[k, 10] = _largest_spike(g, d2, r2, w)
        if area > 0 and S > 0:
            out[k, 0] = cx + Sx / S
            out[k, 1] = cy + Sy / S
            out[k, 5] = (uxx / area - (ux / area) ** 2) + (uyy / area - (uy / area) ** 2)
        out[k, 2] = peak
        out[k, 3] = area
        out[k, 4] = flux
        out[k, 6] = edge
        out[k, 7] = peak / noise
        out[k, 8] = raw
    return out


def inspect_windows(
    img: np.ndarray, pred: np.ndarray, radius: np.ndarray, half: int, half_min: int | None = None
) -> dict[str, np.ndarray]:
    """Acceptance measurements of one blob per window, one compiled pass over all windows.

    In a ``(2 half + 1)²`` window at each rounded prediction: background and noise from the outer
    ring (median, MAD; the window shrinks to no less than ``half_min`` at the image edge), the
    peak inside a circle of ``radius`` px about the prediction, the
    pixels above half the peak (area, spread, centroid, touching the circle's edge), the flux
    above a fifth of the peak, and the largest excess of one pixel over its 4 neighbours.
    """
    p = np.ascontiguousarray(pred, dtype=np.float64)
    hm = int(half) if half_min is None else int(min(half_min, half))
    o = split_run(_inspect_kernel, len(p), (img, p[:, 0].copy(), p[:, 1].copy(),
                  np.ascontiguousarray(radius, np.float64), int(half), hm), (1, 2, 3),
                  min_items=16)
    return {
        "xy": o[:, :2],
        "peak": o[:, 2],
        "area": o[:, 3],
        "flux": o[:, 4],
        "spread": o[:, 5],
        "edge": o[:, 6] > 0,
        "snr": o[:, 7],
        "raw_peak": o[:, 8],
        "inside": o[:, 9] > 0,
        "spike": o[:, 10],
        "noise": np.where(o[:, 7] > 0, o[:, 2] / np.where(o[:, 7] > 0, o[:, 7], 1.0), np.nan),
    }


def ratio_text(v: float) -> str:
    """A ratio as reasons print it: ``0.41x``."""
    return f"{v:.2f}x"


def guided_acceptance(img: np.ndarray, half: int, half_min: int, min_snr: float = 5.0) -> Measure:
    """The window checks of guided growth, as the ``measure`` callback of
    :func:`~panelrectify.detection.lattice.grow_rings`.

    A window at each prediction must hold one compact blob whose peak stands ``min_snr`` times out
    of the noise, that does not touch the window edge, lies within 0.3 local pitch of the
    prediction, holds no single-pixel spike beyond what the dots accepted so far show (the
    callback remembers them), and has flux and area within a factor of 3 of the reference.
    """
    spikes: list[np.ndarray] = []  # spike / peak of accepted dots: what a clean dot looks like

    def measure(p, pitch, rf, ra, ij):
        radius = np.clip(0.42 * np.where(np.isfinite(pitch), pitch, 2 * half), 2.0, half)
        r = inspect_windows(img, p, radius, half, half_min)
        n = len(p)
        reasons = [("", "")] * n
        acc = np.ones(n, bool)
        outside = ~r["inside"]
        off = np.hypot(*(r["xy"] - p).T)
        with np.errstate(invalid="ignore", divide="ignore"):
            fr = r["flux"] / rf
            arr = r["area"] / ra
            sratio = r["spike"] / r["peak"]
        seen = np.concatenate(spikes) if spikes else np.zeros(0)
        ref = float(np.percentile(seen, 95)) if len(seen) >= 20 else 0.6
        checks = [
            (outside, "window", "window leaves the image"),
            (r["snr"] < min_snr, "no-signal", "no dot: peak under 5x the noise"),
            (r["edge"], "window", "blob touches the window edge (neighbour or stray light)"),
            (r["spread"] > 2.0 * r["area"] / (2 * np.pi) + 1.0, "window", "more than one blob in the window"),
            (~(off <= 0.3 * np.where(np.isfinite(pitch), pitch, np.inf)), "window", "blob far from prediction"),
            ((sratio > ref + 0.15) & (r["spike"] > 10 * r["noise"]), "window",
             "a single-pixel spike in the window (hot pixel?)"),
            (np.isfinite(fr) & ((fr < 1 / 3) | (fr > 3)), "flux", ""),
            (np.isfinite(arr) & ((arr < 1 / 3) | (arr > 3)), "area", ""),
        ]
        for bad, code, text in checks:
            new = bad & acc
            for k in np.flatnonzero(new):
                if code == "flux":
                    reasons[k] = (code, f"flux {ratio_text(fr[k])} its neighbours'")
                elif code == "area":
                    reasons[k] = (code, f"area {ratio_text(arr[k])} its neighbours'")
                else:
                    reasons[k] = (code, text)
            acc &= ~bad
        spikes.append(sratio[acc & np.isfinite(sratio)])
        return acc, r["xy"], r["flux"], r["area"], r["raw_peak"], reasons, outside

    return measure


def local_acceptance(blobs: Blobs, shape: tuple[int, int]) -> Measure:
    """The checks of the paper's unguided walk: the nearest blob within 0.3 pitch, flux within a
    factor of 3 of the reference, and no blob claimed by two dots (a ``measure`` callback)."""
    tree = cKDTree(blobs.xy)
    taken = np.zeros(len(blobs.xy), bool)
    H, W = shape

    def measure(p, pitch, rf, ra, ij):
        outside = (p[:, 0] < -0.5) | (p[:, 1] < -0.5) | (p[:, 0] > W - 0.5) | (p[:, 1] > H - 0.5)
        d, k = tree.query(p)
        lim = 0.3 * np.where(np.isfinite(pitch), pitch, np.inf)
        acc = (d <= lim) & ~outside
        reasons = [("no-blob", "no blob near the prediction") if not a else ("", "") for a in acc]
        with np.errstate(invalid="ignore", divide="ignore"):
            fr = blobs.flux[k] / rf
        badf = acc & np.isfinite(fr) & ((fr < 1 / 3) | (fr > 3))
        for q in np.flatnonzero(badf):
            reasons[q] = ("flux", f"flux {ratio_text(fr[q])} its neighbours'")
        acc &= ~badf
        # one blob per dot: a blob claimed twice goes to neither
        kk = np.where(acc, k, -1)
        dup = acc & (taken[np.maximum(kk, 0)] | (np.bincount(kk[acc], minlength=len(taken))[np.maximum(kk, 0)] > 1))
        for q in np.flatnonzero(dup):
            reasons[q] = ("shared-blob", "blob claimed by two dots")
        acc &= ~dup
        taken[k[acc]] = True
        xy = blobs.xy[k]
        return acc, xy, blobs.flux[k], blobs.area[k], blobs.peak[k], reasons, outside

    return measure


def check_seed_exposure(work: np.ndarray, spec: DotGridSpec, seed_found: np.ndarray,
                        seed_peak: np.ndarray, block_ij: np.ndarray, H: Homography, *,
                        saturation: float, bright: bool, pitch_cam: float, half: int) -> None:
    """Raise when the dots around the fiducial are saturated or barely stand out of the noise.

    ``seed_found`` / ``seed_peak``: the ordinary dots found in the seed block and their raw peaks
    (DN); ``block_ij``: ``(n, 2)`` grid indices of every ordinary dot of the seed block (found or
    not), inspected at their positions under ``H``.
    """
    if np.isfinite(saturation) and seed_found.any():
        frac = float(np.mean(seed_peak[seed_found] >= saturation - 0.5)) if bright else 0.0
        if frac > 0.5:
            raise PatternNotFoundError(
                f"the dots are saturated: {frac:.0%} of the {int(seed_found.sum())} dots around the "
                f"fiducial reach {saturation:.0f} DN; reduce the exposure or the panel brightness"
            )
    if len(block_ij):
        pb = H(spec.grid_to_panel(block_ij.astype(np.float64)))
        r = inspect_windows(work, pb, np.full(len(pb), 0.3 * pitch_cam), half)
        snr = float(np.nanmedian(r["snr"]))
        if snr < 10.0:
            raise PatternNotFoundError(
                f"the dots are too dark: around the fiducial their peaks are only {snr:.1f}x the "
                f"noise (peak {float(np.nanmedian(r['peak'])):.0f} DN above the background, "
                f"noise {float(np.nanmedian(r['noise'])):.1f} DN); increase the exposure or the "
                f"panel brightness"
            )
