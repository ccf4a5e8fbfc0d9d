"""Dirt: dots whose measured centre the production dirt would move, rejected with their reason.

A clipped peak (:func:`saturated_dots`), a flux a few per cent under the opposite neighbours'
(sensor dust, :func:`dim_dots`) and a single-pixel spike on a dot's flank that pulls its centre
(a hot pixel, :func:`spike_pull`). What each test catches and misses: ``docs/detection.md``.
"""

from __future__ import annotations

import numba
import numpy as np

from ..records import RejectedDot
from ..threads import split_run
from .acceptance import ratio_text
from .centroid import window_stack
from .centroid_kernels import window_ring
from .lattice import gather, padded

__all__ = ["dim_dots", "saturated_dots", "saturation_level", "spike_pull"]


def saturation_level(img: np.ndarray) -> float:
    """The ADC maximum of a capture: 255 (uint8), 4095 or 65535 (uint16, by its content), else inf."""
    if img.dtype == np.uint8:
        return 255.0
    if img.dtype == np.uint16:
        return 4095.0 if int(img.max()) <= 4095 else 65535.0
    return float("inf")


def saturated_dots(found: np.ndarray, peak: np.ndarray, fidmask: np.ndarray, xy: np.ndarray,
                   saturation: float, rejected: list[RejectedDot]) -> np.ndarray:
    """``(rows, cols)`` bool: ordinary found dots whose raw peak reaches ``saturation`` (appended to
    ``rejected``). A clipped dot (a brighter panel pixel, a stuck sub-pixel) has a flat top whose
    centroid follows the clipping, not the dot."""
    clip = found & ~fidmask & (peak >= saturation - 0.5)
    for j, i in np.argwhere(clip):
        x, y = xy[j, i]
        rejected.append(RejectedDot(int(i), int(j), float(x), float(y),
                                    f"saturated: its peak reaches {saturation:.0f} DN", code="saturated"))
    return clip


@numba.njit(cache=True, nogil=True)
def _spike_kernel(stack, off, flux, min_snr, min_rel):  # type: ignore[no-untyped-def]
    """Per window: the largest pull ``E r / flux`` of a spike (see :func:`spike_pull`)."""
    n, w = stack.shape[0], stack.shape[1]
    pm = np.zeros(n)
    e_at = np.zeros(n)
    r_at = np.zeros(n)
    for d in range(n):
        ring = window_ring(stack, d, np.empty(4 * w - 4))
        bg = np.median(ring)
        noise = max(1.4826 * np.median(np.abs(ring - bg)), 0.5)
        best = 0.0
        for y in range(1, w - 1):
            for x in range(1, w - 1):
                c = np.float64(stack[d, y, x])
                up = np.float64(stack[d, y - 1, x])
                dn = np.float64(stack[d, y + 1, x])
                lf = np.float64(stack[d, y, x - 1])
                rt = np.float64(stack[d, y, x + 1])
                hi = max(max(up, dn), max(lf, rt))
                if c <= hi:
                    continue  # not a local maximum
                lo = min(min(up, dn), min(lf, rt))
                exc = c - 0.5 * (up + dn + lf + rt - hi - lo)  # over the mean of the middle two
                r = np.hypot(x - off[d, 0], y - off[d, 1])
                if r < 1.0 or exc <= min_snr * noise or exc <= min_rel * (c - bg):
                    continue
                pull = exc * r / flux[d]
                if pull > best:
                    best = pull
                    e_at[d] = exc
                    r_at[d] = r
        pm[d] = best
    return pm, e_at, r_at


def spike_pull(
    img: np.ndarray, xy: np.ndarray, flux: np.ndarray, half: int, k_flat: np.ndarray, cols: int,
    rejected: list[RejectedDot], *, max_pull: float = 0.025, min_snr: float = 8.0,
    min_rel: float = 0.4,
) -> np.ndarray:
    """Flat indices (from ``k_flat``) of dots with a single-pixel spike that pulls their centre.

    A dot is unimodal: off its peak, no pixel exceeds all of its 4 neighbours by more than the
    noise. A hot pixel on a dot's flank does, although it may not stand out of the whole window
    (the growth's spike test compares it with the dot's peak), and it moves the centroid by about
    ``E r / flux`` (E its excess over the median of its 4 neighbours, r its distance from
    the centre). The dot is rejected when a pixel at r >= 1 px is a local maximum whose excess E
    is ``min_snr`` times the background noise (MAD of the window's border) and ``min_rel`` of its
    own signal (shot noise on a faint dot makes small local maxima; a clean dot's flank is about
    linear, its core is excluded), and ``E r / flux`` exceeds
    ``max_pull`` camera px (the weighted centroid moves by 2-4x that estimate). On clean dots,
    1.9 to 7.5 px across, nothing off the peak is a local maximum by that much.
    """
    stack, origin, inside = window_stack(img, xy, half)
    if stack.shape[1] < 5:
        return np.zeros(0, np.int64)
    off = np.ascontiguousarray(xy - origin, dtype=np.float64)  # the centre in window coordinates
    pm, e_at, r_at = split_run(_spike_kernel, len(stack), (
        stack, off, np.ascontiguousarray(flux, np.float64), min_snr, min_rel), (0, 1, 2))
    bad = np.flatnonzero(inside & np.isfinite(pm) & (pm > max_pull))
    for q in bad:
        j_, i_ = divmod(int(k_flat[q]), cols)
        rejected.append(RejectedDot(i_, j_, float(xy[q, 0]), float(xy[q, 1]),
                                    f"a single-pixel spike pulls the centre (hot pixel?): "
                                    f"{e_at[q]:.0f} DN at {r_at[q]:.1f} px from it pulls it by "
                                    f"~{pm[q]:.2f} px", code="hot-pixel"))
    return k_flat[bad]


def dim_dots(
    flux: np.ndarray, found: np.ndarray, fidmask: np.ndarray, xy: np.ndarray,
    rejected: list[RejectedDot], *, n_sigma: float = 4.0, flux_sigma: np.ndarray | None = None,
) -> np.ndarray:
    """Flat indices of ordinary dots much dimmer than their neighbours (sensor dust); appended to
    ``rejected``; ``xy`` ``(rows, cols, 2)`` the measured centres.

    Dust on the sensor is a soft dark blob a few to 15 px across: over part of a dot it drags the
    centroid towards the dot's brighter side by up to ~0.4 camera px while the dot still passes
    the factor-3 flux test of the growth. Its flux against the mean over the pairs of opposite
    found neighbours shows it (opposite pairs cancel the slow gradient of vignetting and lens
    compression, which a one-sided neighbourhood at the grid's edge reads as a 2-4 % dimming; a dot
    without an opposite pair, i.e. a grid corner, is not tested). On clean dots that ratio scatters
    by 1-2 % (shot noise at full well 1500 e-, vignetting 0.8); a dust hit that moves the centre by
    0.1 px dims the dot by ~7 % (simulator, scale 0.5 and 1). A dot is rejected when its ratio is
    below ``1 - n_sigma`` robust standard deviations (MAD) of all ratios, and at least 5 % below 1
    (a clean dot at the frame edge under fisheye compression reads 3 % low).
    Dust only darkens, so the test is one-sided. With ``flux_sigma`` (``(rows, cols)``, the
    flux noise each dot's window background implies, e.g. under a glare band's shot noise) a
    dot's deficit must also exceed ``n_sigma`` times its own flux noise over its neighbours' mean.
    """
    ordinary = found & ~fidmask
    jj, ii = np.nonzero(ordinary)
    flux_p = padded(np.where(ordinary, flux, np.nan), np.nan)
    acc = np.zeros(len(jj))
    cnt = np.zeros(len(jj))
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = gather(flux_p, jj, ii, di, dj) + gather(flux_p, jj, ii, -di, -dj)
        ok = np.isfinite(a)
        acc[ok] += 0.5 * a[ok]
        cnt[ok] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = flux[jj, ii] / (acc / cnt)
    ok = np.isfinite(ratio) & (cnt > 0) & (acc > 0)
    if ok.sum() < 20:
        return np.zeros(0, np.int64)
    r = ratio[ok]
    sig = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    lim = np.full(len(ratio), 1.0 - max(n_sigma * sig, 0.05))
    if flux_sigma is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            own = n_sigma * flux_sigma[jj, ii] / (acc / cnt)
        lim = np.where(np.isfinite(own), np.minimum(lim, 1.0 - own), lim)
    bad = np.flatnonzero(ok & (ratio < lim))
    cols = flux.shape[1]
    for q in bad:
        x, y = xy[jj[q], ii[q]]
        rejected.append(RejectedDot(int(ii[q]), int(jj[q]), float(x), float(y),
                                    f"flux {ratio_text(float(ratio[q]))} its neighbours' (dust on "
                                    f"the sensor?)", code="dust"))
    out = list((jj[bad] * cols + ii[bad]).astype(np.int64))
    # the enlarged dots, against each other, each over the median of the ordinary found dots
    # around it: the fiducials can sit far enough apart for vignetting and the size of their images
    # (|det J|, 0.84-1.1 of the centre's on the strong barrel) to differ by more than the 5 % test
    fj, fi = np.nonzero(found & fidmask)
    if len(fj) >= 3:
        local = np.full(len(fj), np.nan)
        for q, (j, i) in enumerate(zip(fj, fi)):
            win = (slice(max(j - 2, 0), j + 3), slice(max(i - 2, 0), i + 3))
            if ordinary[win].any():
                local[q] = np.median(flux[win][ordinary[win]])
        # a fiducial without ordinary neighbours (or a non-positive one): the raw fluxes
        ff = flux[fj, fi] / local if (np.isfinite(local).all() and (local > 0).all()) else flux[fj, fi]
        for q in range(len(fj)):
            ref = float(np.median(np.delete(ff, q)))
            if ref > 0 and ff[q] / ref < 0.95:
                x, y = xy[fj[q], fi[q]]
                rejected.append(RejectedDot(int(fi[q]), int(fj[q]), float(x), float(y),
                                            f"fiducial flux {ratio_text(ff[q] / ref)} the other "
                                            f"fiducials' (dust on the sensor?)", code="fiducial-dust"))
                out.append(int(fj[q] * cols + fi[q]))
    return np.array(out, dtype=np.int64)
