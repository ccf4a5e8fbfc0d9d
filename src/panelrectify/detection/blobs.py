"""Blobs: connected components standing out of the background, with no prior on where they are.

One :class:`Blobs` for every finder: :func:`find_blobs` (display patterns: bright, or dark by
inversion, against block medians of a binned copy), :func:`global_threshold_blobs` (the paper's
unguided baseline: one global threshold) and :func:`find_dark_blobs` (printed targets: dark
elliptical dots on paper under uneven light, by background normalisation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InvalidInputError
from ..io import check_image

__all__ = [
    "Blobs",
    "find_blobs",
    "find_dark_blobs",
    "global_threshold_blobs",
    "local_threshold_blobs",
    "normalise_background",
    "to_grey",
]


@dataclass(frozen=True)
class Blobs:
    """Blobs found in a capture; per-blob arrays of length ``M``, NaN where a finder does not
    measure that quantity.

    Attributes
    ----------
    xy : (M, 2) ndarray of float64
        Sub-pixel centre, full-resolution camera (x, y) ((x, y), not numpy axis order).
    area : (M,) ndarray of float64
        Pixels in the component, full resolution.
    flux, peak : (M,) ndarray of float64
        Background-subtracted sum and largest value, DN (display finders).
    fill, axis_ratio : (M,) ndarray of float64
        Area over the area of the moment ellipse (1 for a filled ellipse) and its minor over
        major axis (printed-target finder).
    polarity : {"bright", "dark"}
        What was looked for.
    threshold, background, noise, image_peak : float
        The cut: threshold (DN, or the fraction of the background for dark blobs on paper),
        background level, noise (DN) and the image's peak, as far as the finder measures them.
    """

    xy: np.ndarray
    area: np.ndarray
    flux: np.ndarray
    peak: np.ndarray
    fill: np.ndarray | None = None
    axis_ratio: np.ndarray | None = None
    polarity: Literal["bright", "dark"] = "bright"
    threshold: float = float("nan")
    background: float = float("nan")
    noise: float = float("nan")
    image_peak: float = float("nan")

    def __post_init__(self) -> None:
        nan = np.full(len(self.xy), np.nan)
        for name in ("fill", "axis_ratio"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, nan)

    def __len__(self) -> int:
        return len(self.xy)

    def concat(self, other: "Blobs", take: np.ndarray) -> "Blobs":
        """These blobs followed by ``other``'s selected by ``take``; this cut's scalars."""
        arrays = {f: np.concatenate([getattr(self, f), getattr(other, f)[take]])
                  for f in ("xy", "area", "flux", "peak", "fill", "axis_ratio")}
        return Blobs(**arrays, polarity=self.polarity, threshold=self.threshold,
                     background=self.background, noise=self.noise, image_peak=self.image_peak)


# ------------------------------------------------------------------------- display patterns
def _block_stats(a: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-block median and max of an image; global noise (MAD about the block medians)."""
    H, W = a.shape
    nby, nbx = max(1, H // block), max(1, W // block)
    c = a[: nby * block, : nbx * block]
    step = max(1, block // 8)
    sub = c[step // 2 :: step, step // 2 :: step]
    m = block // step
    sub = sub[: nby * m, : nbx * m].reshape(nby, m, nbx, m).transpose(0, 2, 1, 3).reshape(nby, nbx, -1)
    sub = sub.astype(np.float32)
    med = np.median(sub, axis=2)
    mx = c.reshape(nby, block, nbx * block).max(axis=1).reshape(nby, nbx, block).max(axis=2)
    noise = 1.4826 * float(np.median(np.abs(sub - med[:, :, None])))
    return med.astype(np.float32), mx.astype(np.float32), noise


def find_blobs(
    image: np.ndarray,
    *,
    polarity: Literal["bright", "dark"] = "bright",
    binning: int = 2,
    block: int = 64,
    snr: float = 6.0,
    rel: float = 0.25,
) -> Blobs:
    """Bright (or dark) blobs in a capture against a local background; no prior on their place.

    Parameters
    ----------
    image : (H, W) ndarray of uint8, uint16, float32 or float64
        The capture; not modified.
    polarity : {"bright", "dark"}
        Dark blobs are found by inverting the image.
    binning : int
        Bin ``binning × binning`` pixels first (speed; 1 for dots under ~3 px).
    block : int
        Side (full-resolution px) of the blocks for the background median and the local peak;
        should exceed the dot pitch.
    snr, rel : float
        Threshold = background + max(``snr`` × noise, ``rel`` × (local peak − background)), noise
        and peak measured on the binned, smoothed image.

    Returns
    -------
    Blobs
        Blob centres in full-resolution camera (x, y), pixel centres at integers; flux and area
        in full-resolution units.
    """
    return local_threshold_blobs(check_image(image), polarity=polarity, binning=binning,
                                 block=block, snr=snr, rel=rel)


def local_threshold_blobs(
    img: np.ndarray,
    *,
    polarity: Literal["bright", "dark"] = "bright",
    binning: int = 2,
    block: int = 64,
    snr: float = 6.0,
    rel: float = 0.25,
) -> Blobs:
    """:func:`find_blobs` on an image already checked (:func:`~panelrectify.io.check_image`)."""
    import cv2

    b = max(1, int(binning))
    if img.dtype == np.float64:
        img = img.astype(np.float32)
    if b > 1 and min(img.shape) >= 8 * b:
        small = cv2.resize(img, (img.shape[1] // b, img.shape[0] // b), interpolation=cv2.INTER_AREA)
    else:
        b = 1
        small = img
    if polarity == "dark":
        small = small.max() - small
    sm = cv2.GaussianBlur(small, (0, 0), 0.7)
    blk = max(2, min(max(8, int(round(block / b))), sm.shape[0], sm.shape[1]))
    med, mx, noise = _block_stats(sm, blk)
    bg_level = float(np.median(med))
    k3 = np.ones((3, 3), np.uint8)
    mx = cv2.dilate(mx, k3)
    noise = max(noise, 0.5 if sm.dtype.kind in "ui" else 1e-6)
    thr_c = med + np.maximum(snr * noise, rel * (mx - med))
    size = (sm.shape[1], sm.shape[0])
    if sm.dtype.kind in "ui":
        thr_c = np.clip(np.ceil(thr_c), 0, np.iinfo(sm.dtype).max).astype(sm.dtype)
    else:
        thr_c = thr_c.astype(sm.dtype)
    thr = cv2.resize(thr_c, size, interpolation=cv2.INTER_LINEAR)
    mask = cv2.compare(sm, thr, cv2.CMP_GT)
    mask = (mask > 0).view(np.uint8)
    n, labels, st, cen = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = np.arange(1, n)
    idx = np.flatnonzero(mask)
    lab = labels.ravel()[idx]
    Ws = sm.shape[1]
    yb = np.minimum((idx // Ws) // blk, med.shape[0] - 1)
    xb = np.minimum((idx % Ws) // blk, med.shape[1] - 1)
    sig = sm.ravel()[idx].astype(np.float64) - med[yb, xb]
    flux = np.bincount(lab, weights=sig, minlength=n)[keep] * b * b
    order = np.lexsort((sig, lab))
    last = np.flatnonzero(np.diff(np.append(lab[order], n + 1)) != 0)
    peak = np.zeros(n)
    peak[lab[order][last]] = sig[order][last]
    area = st[keep, cv2.CC_STAT_AREA].astype(np.float64) * b * b
    xy = cen[keep] * b + (b - 1) / 2.0
    sel = area >= 2 * b * b  # single pixels are noise
    return Blobs(
        xy=xy[sel],
        area=area[sel],
        flux=flux[sel],
        peak=peak[keep][sel],
        polarity=polarity,
        threshold=float(np.median(thr_c)),
        background=bg_level,
        noise=noise,
        image_peak=float(sm.max()),
    )


def global_threshold_blobs(img: np.ndarray, global_k: float) -> Blobs:
    """Full-resolution bright blobs at one global threshold, mean + ``global_k`` std (the paper's
    unguided "local" method); ``img`` already checked, bright dots (invert dark ones first)."""
    import cv2

    f = img.astype(np.float32)
    mu, sd = cv2.meanStdDev(f)
    mu, sd = float(mu[0, 0]), float(sd[0, 0])
    th = mu + global_k * sd
    mask = (f >= th).astype(np.uint8)
    n, labels, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    idx = np.flatnonzero(mask)
    lab = labels.ravel()[idx]
    v = f.ravel()[idx].astype(np.float64)
    W = img.shape[1]
    xs = (idx % W).astype(np.float64)
    ys = (idx // W).astype(np.float64)
    S = np.bincount(lab, weights=v, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        cx = np.bincount(lab, weights=v * xs, minlength=n) / S
        cy = np.bincount(lab, weights=v * ys, minlength=n) / S
    peak = np.zeros(n)
    np.maximum.at(peak, lab, v)
    keep = np.arange(1, n)
    area = st[keep, cv2.CC_STAT_AREA].astype(np.float64)
    sel = area >= 2
    med = float(np.median(f[::8, ::8]))
    flux = S[keep] - area * med
    return Blobs(
        xy=np.stack([cx[keep], cy[keep]], axis=1)[sel],
        area=area[sel],
        flux=flux[sel],
        peak=peak[keep][sel] - med,
        polarity="bright",
        threshold=th,
        background=med,
        noise=float(sd),
        image_peak=float(f.max()),
    )


# ------------------------------------------------------------------------- printed targets
def to_grey(image: np.ndarray) -> np.ndarray:
    """A photograph (grey or RGB, any numeric dtype) checked and as float32 grey ``(H, W)``."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3].astype(np.float32).mean(axis=2)
    elif a.ndim != 2:
        raise InvalidInputError(
            f"image must be (H, W) grey or (H, W, 3) RGB, got shape {a.shape}"
        )
    if a.dtype.kind not in "uif":
        raise InvalidInputError(f"image must be numeric, got dtype {a.dtype}")
    a = a.astype(np.float32)
    if not np.isfinite(a).all():
        raise InvalidInputError("image holds NaN or inf pixels; replace them before use")
    if min(a.shape) < 16:
        raise InvalidInputError(f"image is too small ({a.shape[0]}x{a.shape[1]} px)")
    return a


def normalise_background(grey: np.ndarray, *, background_size: int) -> np.ndarray:
    """``grey / background`` with the background from a morphological closing (dark dots removed).

    ``background_size`` (px) must exceed the largest dot's diameter. Returns float32 ``(H, W)``;
    paper reads about 1, dots well below.
    """
    import cv2

    h, w = grey.shape
    s = int(np.clip(background_size // 20, 1, 4))  # work on a reduced copy; keep >= 20 px kernels
    small = cv2.resize(grey, (max(w // s, 1), max(h // s, 1)), interpolation=cv2.INTER_AREA)
    k = max(3, int(round(background_size / s)) | 1)
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    bg = cv2.morphologyEx(small, cv2.MORPH_CLOSE, se)
    bg = cv2.GaussianBlur(bg, (0, 0), max(k / 8, 1.0))
    bg = cv2.resize(bg, (w, h), interpolation=cv2.INTER_LINEAR)
    floor = max(float(np.percentile(grey, 99)) * 0.02, 1.0)
    return grey / np.maximum(bg, floor)


def find_dark_blobs(
    image: np.ndarray,
    *,
    background_size: int | None = None,
    threshold: float = 0.72,
    min_area: float = 8.0,
    max_area: float | None = None,
    min_fill: float = 0.8,
    min_axis_ratio: float = 0.25,
    second_pass: bool = True,
) -> Blobs:
    """Dark, elliptical blobs on a bright background, with sub-pixel centres.

    >>> yy, xx = np.mgrid[0:200, 0:300]
    >>> r = np.hypot(xx - 60.4, yy - 50.7)
    >>> img = 200 - 160 * np.clip(6.5 - r, 0, 1)  # a dark disc with a 1 px soft edge
    >>> b = find_dark_blobs(img)
    >>> len(b), np.round(b.xy[0], 1).tolist()
    (1, [60.4, 50.7])

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
        Grey or RGB photograph (uint8, uint16 or float). Not modified.
    background_size : int, optional
        Closing size (px) for the background estimate; default ``max(H, W) / 8``. Must exceed
        the largest dot's diameter.
    threshold : float
        A pixel is dark where ``grey / background`` is below this.
    min_area, max_area : float
        Area limits in pixels (``max_area`` default: ``(background_size / 2)²``).
    min_fill, min_axis_ratio : float
        Shape tests: area over the moment ellipse's area (about 1 for a filled ellipse, accepted
        up to 1.1) and minor/major axis ratio.
    second_pass : bool
        Run again with a background size of 1.5 median dot diameters and add the blobs the first
        pass missed (dots inside shadows narrower than ``background_size`` merge with the shadow
        in the first pass).

    Returns
    -------
    Blobs
        Components that pass, not touching the image border; centres in camera (x, y) ((x, y),
        not numpy axis order), pixel centres at integers.
    """
    grey = to_grey(image)
    h, w = grey.shape
    bsize = int(background_size) if background_size is not None else max(h, w) // 8
    kw = dict(threshold=threshold, min_area=min_area, min_fill=min_fill,
              min_axis_ratio=min_axis_ratio)
    b1 = _blobs_once(grey, background_size=bsize, max_area=max_area, **kw)
    if not second_pass or len(b1) < 5:
        return b1
    dia = 2 * math.sqrt(float(np.median(b1.area)) / math.pi)
    small = int(math.ceil(1.5 * dia))
    if small >= 0.8 * bsize:
        return b1
    b2 = _blobs_once(grey, background_size=small, max_area=(small / 1.5) ** 2 * 2, **kw)
    if not len(b2):
        return b1
    d, _ = cKDTree(b1.xy).query(b2.xy)
    new = d > 0.75 * dia
    if not new.any():
        return b1
    return b1.concat(b2, new)


def _blobs_once(
    grey: np.ndarray,
    *,
    background_size: int | None = None,
    threshold: float = 0.72,
    min_area: float = 8.0,
    max_area: float | None = None,
    min_fill: float = 0.8,
    min_axis_ratio: float = 0.25,
) -> Blobs:
    """One pass of :func:`find_dark_blobs` at one background size (``grey`` float32)."""
    import cv2

    h, w = grey.shape
    bsize = int(background_size) if background_size is not None else max(h, w) // 8
    n = normalise_background(grey, background_size=bsize)
    mask = (n < threshold).astype(np.uint8)
    nl, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if max_area is None:
        max_area = (bsize / 2.0) ** 2
    x0, y0, bw, bh, area = (st[1:, c].astype(np.int64) for c in range(5))
    keep = (area >= min_area) & (area <= max_area)
    keep &= (x0 > 0) & (y0 > 0) & (x0 + bw < w) & (y0 + bh < h)
    # moments of the binary component, vectorised over labels
    lab_f = lab.ravel()
    yy, xx = np.divmod(np.arange(h * w, dtype=np.int64), w)
    sel = lab_f > 0
    lf, xs, ys = lab_f[sel], xx[sel].astype(np.float64), yy[sel].astype(np.float64)
    cnt = np.bincount(lf, minlength=nl)[1:].astype(np.float64)
    cnt[cnt == 0] = 1
    mx = np.bincount(lf, xs, nl)[1:] / cnt
    my = np.bincount(lf, ys, nl)[1:] / cnt
    dx, dy = xs - mx[lf - 1], ys - my[lf - 1]
    cxx = np.bincount(lf, dx * dx, nl)[1:] / cnt + 1 / 12
    cyy = np.bincount(lf, dy * dy, nl)[1:] / cnt + 1 / 12
    cxy = np.bincount(lf, dx * dy, nl)[1:] / cnt
    tr, det = cxx + cyy, cxx * cyy - cxy**2
    disc = np.sqrt(np.maximum(tr**2 / 4 - det, 0))
    l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 1e-12)
    ell_area = 4 * math.pi * np.sqrt(l1 * l2)  # π a b with a = 2√λ1, b = 2√λ2
    fill = area / ell_area
    ratio = np.sqrt(l2 / l1)
    keep &= (fill >= min_fill) & (fill <= 1.1) & (ratio >= min_axis_ratio)
    idx = np.flatnonzero(keep)
    # darkness-weighted centroid over the component dilated by 2 px
    t0 = 0.92
    xy = np.empty((len(idx), 2))
    pad = 2
    kern = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1))
    for m, k in enumerate(idx):
        xa, ya = max(x0[k] - pad - 1, 0), max(y0[k] - pad - 1, 0)
        xb, yb = min(x0[k] + bw[k] + pad + 1, w), min(y0[k] + bh[k] + pad + 1, h)
        sub = lab[ya:yb, xa:xb]
        own = (sub == k + 1).astype(np.uint8)
        reg = cv2.dilate(own, kern).astype(bool) & ((sub == 0) | (sub == k + 1))
        wgt = np.clip(t0 - n[ya:yb, xa:xb], 0, None) * reg
        s = wgt.sum()
        gy, gx = np.mgrid[ya:yb, xa:xb]
        xy[m] = ((wgt * gx).sum() / s, (wgt * gy).sum() / s)
    nan = np.full(len(idx), np.nan)
    return Blobs(xy=xy, area=area[idx].astype(np.float64), flux=nan, peak=nan, fill=fill[idx],
                 axis_ratio=ratio[idx], polarity="dark", threshold=threshold)


def refine_dark_centres(grey: np.ndarray, xy: np.ndarray, area: np.ndarray, *,
                        ramp: float = 0.4, light_scale: float = 0.35, n_iter: int = 3) -> np.ndarray:
    """Centres of dark dots measured again against the light on the paper right around each.

    For the dot at ``xy[k]`` (area ``area[k]`` px, diameter ``d``): the paper's light ``L`` is
    the normalised convolution, with a Gaussian of ``light_scale · d``, of the window's pixels
    farther than ``d/2 + 2`` px from the centre (the dot left out), so it follows a shadow's edge
    that crosses the dot at the scale of the dot; ``n = grey / L``; the weight is the soft
    threshold ``clip((m + D − n) / 2D, 0, 1)`` about the ink–paper midpoint ``m = (1 + ink) / 2``
    (``ink`` the median of ``n`` in the dot's core, ``D = ramp (1 − ink)``) within
    ``d/2 + 2.5`` px: the centre of the dot's shape, as an average of thresholded shapes, which
    neither the ink's texture nor shadowed paper (n ≈ 0.6, weight 0) pulls. The window
    (``1.2 d + 2`` px each side) is clipped to the image. Returns ``(N, 2)`` camera (x, y) ((x, y),
    not numpy axis order); a dot whose window holds no weight keeps its ``xy``. ``n_iter`` times, each about the previous answer.
    """
    out = np.array(xy, dtype=np.float64, copy=True)
    g = np.asarray(grey, dtype=np.float64)  # once, not once per pass
    for _ in range(max(int(n_iter), 1)):
        out = _refine_once(g, out, area, ramp, light_scale)
    return out


def _refine_once(grey: np.ndarray, xy: np.ndarray, area: np.ndarray, ramp: float,
                 light_scale: float) -> np.ndarray:
    import cv2

    g = np.asarray(grey, dtype=np.float64)
    h, w = g.shape
    out = np.array(xy, dtype=np.float64, copy=True)
    for k, ((x, y), a) in enumerate(zip(out, np.asarray(area, np.float64))):
        if not (np.isfinite(x) and np.isfinite(y) and a > 0):
            continue
        d = 2.0 * math.sqrt(a / math.pi)
        R = int(math.ceil(1.2 * d)) + 2
        # the window, clipped to the image (the dot itself is inside: blobs never touch the border)
        xa, ya = max(int(round(x)) - R, 0), max(int(round(y)) - R, 0)
        xb, yb = min(int(round(x)) + R + 1, w), min(int(round(y)) + R + 1, h)
        if xb - xa < 3 or yb - ya < 3:
            continue
        win = g[ya:yb, xa:xb]
        gy, gx = np.mgrid[ya:yb, xa:xb]
        r = np.hypot(gx - x, gy - y)
        paper = (r > 0.5 * d + 2.0).astype(np.float32)
        s = light_scale * d
        num = cv2.GaussianBlur((win * paper).astype(np.float32), (0, 0), s)
        den = cv2.GaussianBlur(paper, (0, 0), s)
        n = win / np.maximum(num / np.maximum(den, 1e-6), 1e-6)
        core = r < 0.3 * d
        if not core.any():
            continue
        ink = float(np.median(n[core]))
        if not ink < 0.9:
            continue
        mid, D = 0.5 * (1.0 + ink), ramp * (1.0 - ink)
        wgt = np.clip((mid + D - n) / (2.0 * D), 0.0, 1.0)
        wgt[r > 0.5 * d + 2.5] = 0.0
        S = float(wgt.sum())
        if S > 0:
            out[k] = ((wgt * gx).sum() / S, (wgt * gy).sum() / S)
    return out
