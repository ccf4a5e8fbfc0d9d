"""A capture set that checks itself before it is measured: the light of each frame where it must be.

:func:`lattice_light` samples a frame at the camera images of panel pixels of every phase
``(dy, dx)`` of an ``S × S`` lattice (:func:`lattice_points`, through the calibration's compact
map), over anchors spread across the panel. :func:`check_capture_set` refuses, naming the file:

- a sparse frame whose light sits on another phase than its place in the set (frames swapped, a
  frame given in another's place);
- captures whose light is on no phase where the calibration puts the panel's pixels (the
  calibration of another rig or lens);
- a full-field capture lit on one pixel in ``S × S`` only (a sparse frame given as full field).

:func:`check_result` refuses, after the estimator, a measurement that cannot be (σ ≤ 0,
uniformity ≤ 0, more than a stated share of pixels flagged).

(Frames given twice are refused earlier, by :func:`~panelrectify.measure.frames.check_distinct`.)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import warnings

import numpy as np

from ..errors import InvalidInputError

__all__ = ["lattice_points", "lattice_light", "check_capture_set", "check_result", "MIN_CONTRAST",
           "MIN_FULL_RATIO", "MAX_DEFECT_SHARE"]

#: A sparse frame's light on its own phase over the median of the other phases, at least
#: (its own calibration gives 2.6–3.8 on the simulator's barrel, paper and fisheye-wide rigs at
#: S = 3; another lens's calibration 1.0–1.4).
MIN_CONTRAST = 1.8
#: A full-field capture's least lit phase over its most lit one, at least (about 1 when lit
#: everywhere; a sparse frame gives under 0.3).
MIN_FULL_RATIO = 0.5
#: At most this share of the measured pixels may be flagged as defects (the simulator's panels:
#: 6 in 331,776; the mistakes of a mixed-up capture set flag 4–44 %).
MAX_DEFECT_SHARE = 0.02
_ANCHORS = 48  # anchors per panel side


def lattice_points(calib: Any, S: int, subpixel: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """``(S, S, N, 2)`` camera (x, y) of the panel pixels of each phase ``(dy, dx)`` of an
    ``S × S`` lattice, at ``N`` anchors spread across the panel (through the compact map); with
    ``subpixel`` (one colour of a layout) at the sub-pixels' positions, NaN where a pixel has none."""
    cm = calib.compact_map()
    hp, wp = cm.panel_shape
    ax = (np.linspace(0.1, 0.9, _ANCHORS) * (wp - S)).astype(np.int64) // S * S
    ay = (np.linspace(0.1, 0.9, _ANCHORS) * (hp - S)).astype(np.int64) // S * S
    dy, dx = np.mgrid[:S, :S]
    X, Y = np.broadcast_arrays(ax[None, None, None, :] + dx[:, :, None, None],
                               ay[None, None, :, None] + dy[:, :, None, None])
    pts = np.stack([X.ravel(), Y.ravel()], axis=1).astype(np.float64)
    if subpixel is not None:
        xi, yi = pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64)
        pts = pts + np.stack([subpixel["dx"][yi, xi], subpixel["dy"][yi, xi]], axis=1)  # NaN: none
    cam = np.full(pts.shape, np.nan)
    ok = np.isfinite(pts).all(axis=1)
    cam[ok] = cm.points(pts[ok])
    return cam.reshape(S, S, -1, 2)


def lattice_light(frame: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(S, S)`` mean of ``frame`` at the nearest camera pixel of each phase's points
    (:func:`lattice_points`); NaN where a phase has no point in the frame."""
    S = points.shape[0]
    c = np.floor(points.reshape(-1, 2) + 0.5)
    h, w = frame.shape
    ok = np.isfinite(c).all(axis=1) & (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    vals = np.full(len(c), np.nan)
    ci = np.where(ok[:, None], c, 0).astype(np.int64)
    vals[ok] = frame[ci[ok, 1], ci[ok, 0]]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a phase without points: NaN
        return np.nanmean(vals.reshape(S, S, -1), axis=2)


def check_capture_set(corrected: Sequence[np.ndarray], S: int | None, calib: Any,
                      name: Callable[[str, int], str],
                      subpixel: dict[str, np.ndarray] | None = None,
                      warp: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, Any]:
    """Refuse a capture set whose frames are not what their place in it says (module docstring).

    ``corrected``: the dark-subtracted, flat-divided captures. ``warp``: camera ``(N, 2)`` →
    camera, where the frames' light is relative to the map (the registration's common drift,
    :meth:`~.register.Registration.common_warp`). Returns what was measured (the contrast of each
    frame's own phase; a full-field capture's least lit phase), for the report.
    """
    if S is None:
        worst = (np.inf, 0)
        for s in (2, 3, 4):
            P = lattice_light(corrected[0], lattice_points(calib, s, subpixel))
            ratio = float(np.nanmin(P) / np.nanmax(P)) if np.nanmax(P) > 0 else 0.0
            worst = min(worst, (ratio, s))
        if worst[0] < MIN_FULL_RATIO:
            s = worst[1]
            raise InvalidInputError(
                f"{name('captures', 0)}, the full-field capture, is lit on one panel pixel in {s}x{s} "
                f"(its least lit phase has {worst[0]:.2f} of the light of its most lit one): a sparse "
                f"frame? give all {s * s} frames with --sparse {s}")
        return {"full_field_min_phase_ratio": worst[0]}
    contrast, held = [], []
    pts = lattice_points(calib, S, subpixel)
    if warp is not None:
        pts = np.asarray(warp(pts.reshape(-1, 2)), np.float64).reshape(pts.shape)
    for k, fr in enumerate(corrected):
        P = lattice_light(fr, pts)
        want = divmod(k, S)
        others = np.delete(P.ravel(), k)
        ref = float(np.nanmedian(others))
        best = np.unravel_index(int(np.nanargmax(P)), P.shape)
        contrast.append(float(P[want] / ref) if ref > 0 else float("inf"))
        held.append((tuple(int(v) for v in best), float(P[best] / ref) if ref > 0 else float("inf")))
    if np.median(contrast) < MIN_CONTRAST and max(c for _, c in held) < MIN_CONTRAST:
        raise InvalidInputError(
            f"the captures' lit pixels are not where the calibration puts the panel's pixels (light on "
            f"a frame's own phase {np.median(contrast):.2f}x the others', median over the frames; "
            f"{MIN_CONTRAST:g}x or more expected): is the calibration from this rig, lens and "
            f"camera position? If it is, the pixels lit {S} apart are too close for the lens's blur to "
            f"tell the frames apart: use a larger --sparse")
    for k, (c, (phase, cb)) in enumerate(zip(contrast, held)):
        if c < MIN_CONTRAST and cb >= MIN_CONTRAST:
            want = divmod(k, S)
            raise InvalidInputError(
                f"{name('captures', k)} holds the light of sparse frame (DY, DX) = {phase}, but "
                f"its place in the set is frame {want}: frames swapped or one given twice? give the "
                f"{S * S} frames in the order of sparse.json (sparse-{S}-0-0 … sparse-{S}-{S - 1}-{S - 1})")
    return {"phase_contrast_min": float(min(contrast)), "phase_contrast_median": float(np.median(contrast))}


def check_result(lum: np.ndarray, sigma: np.ndarray, uniformity: float, n_defects: int) -> None:
    """Refuse a measurement that cannot be: a luminance or a 1-σ at or below 0, a uniformity (min /
    max of the mura map) at or below 0, or more than :data:`MAX_DEFECT_SHARE` of the measured
    pixels flagged; the captures, darks, flats and calibration then do not belong together."""
    measured = np.isfinite(lum)
    n = int(measured.sum())
    if n == 0:
        raise InvalidInputError("no panel pixel could be measured; is the panel in the calibration's view?")
    why = []
    bad_sigma = int((sigma[measured] <= 0).sum())  # a NaN sigma is not a wrong one
    if bad_sigma:
        why.append(f"{bad_sigma} pixel(s) with a 1-sigma at or below 0")
    vals = lum[measured]
    if int((vals > 0).sum()) <= n // 2 + 1:  # the median (a sort) only where it may be <= 0
        med = float(np.median(vals))
        if not med > 0:
            why.append(f"a median luminance of {med:.3g}")
    if not uniformity > 0:
        why.append(f"a uniformity (min / max of the mura map) of {uniformity:.3g}")
    if n_defects > MAX_DEFECT_SHARE * n:
        why.append(f"{n_defects} of {n} measured pixels flagged as defects ({100 * n_defects / n:.1f} %, "
                   f"more than {100 * MAX_DEFECT_SHARE:g} %)")
    if why:
        raise InvalidInputError(
            "the measurement cannot be right: " + "; ".join(why) + "; do the captures, darks, flats and "
            "calibration belong together (same rig, lens, exposure, in the order of sparse.json)?")
