"""Stuck-on and saturated pixels of a sparse measurement: what they spoil and what is still measured.

A panel pixel stuck on lights in every sparse frame, not only in its own; in the others its light
falls between the lit pixels, where the model of the frame has none. :func:`find_stuck` finds
such pixels in the frames themselves: the minimum over the ``S²`` frames at a pixel's camera
position (the light that is there in every frame) above that of its same-phase neighbours by half
a lit pixel's light. Around each stuck pixel a *zone* of camera pixels (its footprint's window,
grown with its clipped core) carries light no frame's model explains: its weights are 0 in every
frame but the pixel's own, and the PSF estimate leaves it out in all.

:class:`Spoilers` holds the stuck pixels, their zones and each capture's clipped camera pixels;
:func:`spoiled_light` measures, per lit pixel of a frame, the share of its footprint's light in the
zones (a pixel above :data:`MAX_ZONE_LIGHT` is masked, NaN, and listed) and on clipped pixels (a
pixel above :data:`MIN_CLIPPED_LIGHT` is *saturated*: its flux, fitted to the clipped data, is a
lower bound).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from . import _kernels as K
from .footprint import Footprints, PanelGeometry

__all__ = ["Spoilers", "find_stuck", "spoilers", "spoiled_light", "STUCK_CONTRAST", "ZONE_RADIUS", "MAX_ZONE_LIGHT",
           "MIN_CLIPPED_LIGHT"]

#: a pixel is stuck where the light in every frame at its camera position exceeds its same-phase
#: neighbours' by this share of a lit pixel's own light (a normal pixel: about 0 ± 0.05 on the
#: simulator's lenses; a pixel stuck at its normal level: about 1)
STUCK_CONTRAST = 0.5
#: radius (camera px, + 0.5) of a stuck pixel's zone, a disc around its camera position, at least;
#: grown until its clipped core lies 3 px inside
ZONE_RADIUS = 4
#: a lit pixel with more than this share of its footprint's light in a zone is masked (NaN); below it
#: it is measured from the rest of its footprint (5 stuck pixels at 10x, scale 0.25, paper lens:
#: per-pixel RMS within 10 px of them 0.80 % at 0.02 and at 0.1, 0.82 % at 0.3, 0.88 % elsewhere)
MAX_ZONE_LIGHT = 0.1
#: a lit pixel with more than this share of its footprint's light on clipped camera pixels is saturated
MIN_CLIPPED_LIGHT = 0.01


@dataclass
class Spoilers:
    """Stuck pixels (panel ``xy`` ``(K, 2)`` int, camera ``cam`` ``(K, 2)`` (x, y), own ``frame``),
    their ``zones`` (flat camera indices, one array per stuck pixel) and each capture's
    ``clipped`` camera pixels (flat indices), for a camera of ``camera_shape``."""

    xy: np.ndarray
    cam: np.ndarray
    frame: np.ndarray
    zones: list[np.ndarray]
    clipped: list[np.ndarray]
    camera_shape: tuple[int, int]
    masked: list[np.ndarray] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(len(self.xy)) or any(len(c) for c in self.clipped)

    def zero_weights(self, k: int) -> np.ndarray | None:
        """Camera pixels whose weight is 0 in frame ``k``'s solve: the zones of the stuck pixels of
        other frames."""
        z = [zn for zn, f in zip(self.zones, self.frame) if f != k]
        return np.unique(np.concatenate(z)) if z else None

    def psf_zero(self, k: int) -> np.ndarray | None:
        """Camera pixels the PSF estimate leaves out of frame ``k``: every zone and its clipped pixels."""
        z = [*self.zones, self.clipped[k]] if k < len(self.clipped) else list(self.zones)
        z = [a for a in z if len(a)]
        return np.unique(np.concatenate(z)) if z else None

    def mask_frame(self, k: int, xs: np.ndarray, ys: np.ndarray, zone_light: np.ndarray | None) -> np.ndarray:
        """Which of frame ``k``'s lit pixels (panel ``xs``, ``ys``) to mask: more than
        :data:`MAX_ZONE_LIGHT` of their light in a zone, the frame's own stuck pixels excepted;
        they are added to ``masked``."""
        if zone_light is None:
            return np.zeros(len(xs), bool)
        bad = zone_light > MAX_ZONE_LIGHT
        for x, y in self.xy[self.frame == k]:
            bad &= ~((xs == x) & (ys == y))
        if bad.any():
            self.masked.append(np.stack([xs[bad], ys[bad]], axis=1).astype(np.int64))
        return bad

    def masked_xy(self) -> np.ndarray:
        """``(M, 2)`` panel (x, y) of the pixels masked for the stuck pixels, row-major order."""
        if not self.masked:
            return np.zeros((0, 2), np.int64)
        m = np.concatenate(self.masked)
        return m[np.lexsort((m[:, 0], m[:, 1]))]

    def clipped_light(self, fp: Footprints, k: int) -> np.ndarray | None:
        """:func:`spoiled_light` of frame ``k``'s clipped pixels (None where it has none), in one
        camera buffer reused from frame to frame."""
        if k >= len(self.clipped) or not len(self.clipped[k]):
            return None
        if getattr(self, "_buf", None) is None:
            self._buf = np.zeros(self.camera_shape, np.float32)
        flat = self._buf.ravel()
        flat[self.clipped[k]] = 1.0
        try:
            return spoiled_light(fp, self._buf)
        finally:
            flat[self.clipped[k]] = 0.0

    def image(self, idx: Sequence[np.ndarray]) -> np.ndarray | None:
        """A float32 camera image, 1 at the given flat indices (None where there are none)."""
        idx = [a for a in idx if len(a)]
        if not idx:
            return None
        img = np.zeros(self.camera_shape, np.float32)
        img.ravel()[np.concatenate(idx)] = 1.0
        return img


def spoiled_light(fp: Footprints, img: np.ndarray | None) -> np.ndarray | None:
    """Per source of ``fp``: the share of its footprint's light on the pixels where ``img`` is 1
    (only the sources whose window holds such a pixel are gathered; the others get 0)."""
    if img is None:
        return None
    H, W = img.shape
    K_ = fp.values.shape[1]
    py, px = np.nonzero(img)
    touch = np.zeros((H + K_, W + K_), bool)  # origin (x0, y0) + K_ - 1 of a window holding one
    for dy in range(K_):
        for dx in range(K_):
            touch[py + K_ - 1 - dy, px + K_ - 1 - dx] = True
    ox = np.clip(fp.origin[:, 0] + K_ - 1, 0, W + K_ - 1)
    oy = np.clip(fp.origin[:, 1] + K_ - 1, 0, H + K_ - 1)
    sel = np.flatnonzero(touch[oy, ox])
    out = np.zeros(fp.n)
    if len(sel):
        part = np.empty(len(sel))
        K.gather(np.ascontiguousarray(fp.values[sel]), np.ascontiguousarray(fp.origin[sel]), img, img, part)
        out[sel] = part
    return out


def spoilers(frames: Sequence[np.ndarray], S: int, geo: PanelGeometry, clipped: Sequence[np.ndarray] | None,
             *, detect: bool = True) -> Spoilers:
    """:func:`find_stuck` (``detect``), or only the clipped pixels."""
    if detect:
        return find_stuck(frames, S, geo, clipped)
    H, W = geo.camera_shape
    cl = [] if clipped is None else [np.asarray(c, np.int64) for c in clipped]
    return Spoilers(np.zeros((0, 2), np.int64), np.zeros((0, 2)), np.zeros(0, np.int64), [], cl, (H, W))


def _moved(geo: PanelGeometry) -> PanelGeometry:
    """``geo`` with its map moved by ``geo.common_warp`` (where the frames' light is, on a rig that
    moved since the calibration) and its view mask with it; ``geo`` itself without one."""
    if geo.common_warp is None:
        return geo
    mx, my, view = geo.common_warp(geo.map_x, geo.map_y, geo.valid, geo.camera_shape)
    return dataclasses.replace(geo, map_x=mx, map_y=my, in_view=view)


def _nearest(geo: PanelGeometry, low: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat camera index of the camera pixel nearest each in-view panel pixel (−1 elsewhere), the
    light of ``low`` (a flat camera image) there (NaN elsewhere), and the in-view mask."""
    H, W = geo.camera_shape
    ok = geo.in_view
    near = np.empty(ok.shape, np.int64)
    m = np.empty(ok.shape, low.dtype)
    K.nearest_light(geo.map_x, geo.map_y, ok, low, H, W, near, m)
    return near, m, ok


def _peaks(m: np.ndarray, ys: np.ndarray, xs: np.ndarray, S: int) -> tuple[np.ndarray, np.ndarray]:
    """One pixel per cluster of flagged pixels (a stuck pixel's light raises its neighbours' too):
    the one whose 3×3 panel neighbourhood holds the most light in every frame, the others within
    ``S`` panel px of it dropped."""
    if len(ys) <= 1:
        return ys, xs
    mz = np.nan_to_num(m)
    score = sum(mz[np.clip(ys + dy, 0, m.shape[0] - 1), np.clip(xs + dx, 0, m.shape[1] - 1)]
                for dy in (-1, 0, 1) for dx in (-1, 0, 1))
    keep: list[int] = []
    for i in np.argsort(-score, kind="stable"):
        if all(max(abs(ys[i] - ys[j]), abs(xs[i] - xs[j])) > S for j in keep):
            keep.append(int(i))
    keep.sort()
    return ys[keep], xs[keep]


def find_stuck(frames: Sequence[np.ndarray], S: int, geo: PanelGeometry,
               clipped: Sequence[np.ndarray] | None = None, *,
               contrast: float = STUCK_CONTRAST) -> Spoilers:
    """The stuck pixels of a sparse capture set (module docstring) and their zones.

    ``frames``: the ``S²`` corrected frames in ``sparse.json`` order; ``clipped``: each capture's
    clipped camera pixels (flat indices), which grow the zones. A pixel is stuck where
    ``min_k frame_k`` at its nearest camera pixel exceeds the median of that of its 8 same-phase
    neighbours (``±S`` panel px) by ``contrast`` × the median of their own frames' light there;
    a pixel within ``2S`` px of the panel's edge, or whose 8 neighbours are not all in view, is not
    judged (a false one was found there, in a compressed corner of ``fisheye-wide``). The camera
    positions are where the frames put the pixels (``geo.common_warp``, a rig that moved): read at
    the map's, a drift of about a pixel put a neighbour's light there in every frame (19 false
    stuck pixels at scale 0.5, drift 0.9, −0.6 px and 0.02°).
    """
    geo = _moved(geo)
    H, W = geo.camera_shape
    hp, wp = geo.panel_shape
    clipped = [np.zeros(0, np.int64) for _ in frames] if clipped is None else [np.asarray(c, np.int64)
                                                                                 for c in clipped]
    empty = Spoilers(np.zeros((0, 2), np.int64), np.zeros((0, 2)), np.zeros(0, np.int64), [], clipped, (H, W))
    if S < 2 or hp <= 2 * S or wp <= 2 * S:
        return empty
    low = np.array(frames[0], np.float32)
    for f in frames[1:]:  # in place: no stack of the S² frames
        np.minimum(low, f, out=low)
    low = low.ravel()
    near, m, ok = _nearest(geo, low)
    # the light of a lit pixel: its own frame at its nearest camera pixel, on a sample of pixels
    yy, xx = np.mgrid[S:hp - S:7, S:wp - S:7]
    sel = ok[yy, xx]
    own_s = np.array([np.asarray(frames[(y % S) * S + x % S]).ravel()[near[y, x]]
                      for y, x in zip(yy[sel][:4096], xx[sel][:4096])]) if sel.any() else np.zeros(0)
    if not len(own_s) or not np.median(own_s) > 0:
        return empty
    lit_level = float(np.median(own_s))
    with np.errstate(invalid="ignore"):
        cy, cx = np.nonzero(m > 0.5 * contrast * lit_level)  # candidates, judged below
    inner = (cy >= 2 * S) & (cy < hp - 2 * S) & (cx >= 2 * S) & (cx < wp - 2 * S)
    cy, cx = cy[inner], cx[inner]
    if not len(cy):
        return empty
    offs = [(dy, dx) for dy in (-S, 0, S) for dx in (-S, 0, S) if dy or dx]
    nb_m = np.stack([m[cy + dy, cx + dx] for dy, dx in offs])
    k_own = (cy % S) * S + cx % S
    nb_own = np.full(nb_m.shape, np.nan)
    for j, (dy, dx) in enumerate(offs):
        n_idx = near[cy + dy, cx + dx]
        good = n_idx >= 0
        for k in np.unique(k_own[good]):
            s = good & (k_own == k)
            nb_own[j, s] = np.asarray(frames[int(k)]).ravel()[n_idx[s]]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a candidate without measured neighbours
        excess = m[cy, cx] - np.nanmedian(nb_m, axis=0)
        ref = np.nanmedian(nb_own, axis=0)
    # all 8 neighbours in view: at the view's edge (a compressed corner) the median is one-sided
    whole = np.isfinite(nb_m).all(axis=0) & np.isfinite(nb_own).all(axis=0)
    stuck = whole & np.isfinite(excess) & (ref > 0) & (excess > contrast * ref)
    sy, sx = _peaks(m, cy[stuck], cx[stuck], S)
    cam = np.stack([geo.map_x[sy, sx], geo.map_y[sy, sx]], axis=1)
    all_clip = np.zeros(H * W, bool)
    for c in clipped:
        all_clip[c] = True
    clip2 = all_clip.reshape(H, W)
    zones = []
    for x, y in cam:
        ix, iy = int(np.rint(x)), int(np.rint(y))
        r = ZONE_RADIUS
        for _ in range(8):  # grow the zone until its clipped core is 3 px inside its edge
            b = clip2[max(iy - r + 3, 0):iy + r - 2, max(ix - r + 3, 0):ix + r - 2]
            e = clip2[max(iy - r, 0):iy + r + 1, max(ix - r, 0):ix + r + 1]
            if e.sum() <= b.sum():
                break
            r += 2
        ys, xs = np.mgrid[max(iy - r, 0):min(iy + r + 1, H), max(ix - r, 0):min(ix + r + 1, W)]
        disc = (ys - y) ** 2 + (xs - x) ** 2 <= (r + 0.5) ** 2
        zones.append((ys * W + xs)[disc].astype(np.int64))
    return Spoilers(np.stack([sx, sy], axis=1).astype(np.int64), cam, ((sy % S) * S + sx % S).astype(np.int64),
                    zones, clipped, (H, W))


def stuck_defects(defects: list[dict[str, Any]], res: Any, lum: np.ndarray,
                  th: Any) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The defect list with the stuck and saturated pixels marked, and the report's entries.

    Every stuck pixel is a ``"bright"`` defect with ``"stuck": true`` (added where the thresholds
    alone missed it); a defect on a saturated pixel gets ``"saturated": true`` and its
    ``relative`` is a lower bound. Returns ``(defects, {"stuck": ..., "saturation": ...})``.
    """
    from .defects import local_median_at

    sp = getattr(res, "stuck", None)
    sat = getattr(res, "saturated", None)
    xy = np.zeros((0, 2), np.int64) if sp is None else sp.xy
    masked = np.zeros((0, 2), np.int64) if sp is None else sp.masked_xy()
    by_xy = {(d["x"], d["y"]): dict(d) for d in defects}
    stuck_set = {(int(x), int(y)) for x, y in xy}
    miss = [p for p in sorted(stuck_set, key=lambda p: (p[1], p[0])) if p not in by_xy and np.isfinite(lum[p[1], p[0]])]
    if miss:
        med = local_median_at(lum, np.array(miss, np.int64), th.window)
        for (x, y), m in zip(miss, med):
            by_xy[(x, y)] = {"x": x, "y": y, "kind": "bright", "relative": float(lum[y, x] / m)}
    out = []
    for key in sorted(by_xy, key=lambda p: (p[1], p[0])):
        d = by_xy[key]
        if key in stuck_set:
            d["kind"] = "bright"
            d["stuck"] = True
        if sat is not None and sat[key[1], key[0]]:
            d["saturated"] = True
        out.append(d)
    pixels = [{"x": int(x), "y": int(y), "frame": int(k),
               "saturated": bool(sat is not None and sat[y, x])}
              for (x, y), k in zip(xy.tolist(), ([] if sp is None else sp.frame.tolist()))]
    rep = {
        "stuck": {"pixels": pixels, "masked": masked.tolist(), "n_masked": int(len(masked)),
                  "contrast": STUCK_CONTRAST, "zone_radius_px": ZONE_RADIUS, "max_zone_light": MAX_ZONE_LIGHT,
                  "method": "light in every frame (minimum over the sparse frames at the pixel) above its "
                            "same-phase neighbours' by the contrast x a lit pixel's light; masked: lit pixels "
                            "with more than max_zone_light of their footprint in a stuck pixel's zone"},
        "saturation": {"saturated_pixels": int(0 if sat is None else sat.sum()),
                       "min_clipped_light": MIN_CLIPPED_LIGHT,
                       "relative": "a lower bound where saturated (the fit to clipped data)"},
    }
    return out, rep
