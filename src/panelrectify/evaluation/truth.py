"""Scoring a luminance measurement against the simulator's truth (tests, demo, bench).

The relative error is ``rel = (flux / truth) / median(flux / truth) − 1`` over measured pixels
(the flux's scale is arbitrary); the low-frequency error is the 31 × 31 mean of ``rel`` (NaN-aware,
only windows that are at least half measured); defects are matched by position and kind.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["relative_error", "low_frequency", "score_defects", "score", "signal_floor"]


def relative_error(flux: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``(flux / truth) / median − 1``, float64, NaN where flux is NaN or truth ≤ 0."""
    with np.errstate(all="ignore"):
        r = np.asarray(flux, np.float64) / np.where(truth > 0, truth, np.nan)
    ok = np.isfinite(r)
    if not ok.any():
        return np.full(r.shape, np.nan)
    return r / float(np.median(r[ok])) - 1.0


def low_frequency(rel: np.ndarray, window: int = 31) -> np.ndarray:
    """NaN-aware ``window × window`` mean of ``rel`` (NaN where under half the window is measured)."""
    import cv2

    ok = np.isfinite(rel)
    v = np.where(ok, rel, 0.0)
    k = (window, window)
    s = cv2.boxFilter(v, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    n = cv2.boxFilter(ok.astype(np.float64), -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(all="ignore"):
        m = s / n
    m[(n < window * window / 2) | ~ok] = np.nan
    return m


def score_defects(found: Sequence[dict[str, Any]], truth_defects: Sequence[dict[str, Any]],
                  measurable: np.ndarray | None = None) -> dict[str, int]:
    """``{"true", "found", "right_kind", "wrong_kind", "missed", "false"}`` by exact pixel position.

    Truth defects where ``measurable`` is False (out of view) are not counted as missed.
    """
    want = {(d["x"], d["y"]): d["kind"] for d in truth_defects
            if measurable is None or measurable[d["y"], d["x"]]}
    got = {(d["x"], d["y"]): d["kind"] for d in found}
    hit = set(want) & set(got)
    right = sum(1 for k in hit if want[k] == got[k])
    return {"true": len(want), "found": len(hit), "right_kind": right, "wrong_kind": len(hit) - right,
            "missed": len(set(want) - set(got)), "false": len(set(got) - set(want))}


def score(flux: np.ndarray, truth: Any, defects: Sequence[dict[str, Any]] | None = None,
          in_view: np.ndarray | None = None, floor: np.ndarray | None = None) -> dict[str, Any]:
    """Every figure of the bench for one measurement against a :class:`PanelTruth` (JSON-able).

    ``rel_rms`` per-pixel relative error RMS over measured non-defect pixels; ``lf_rms`` the RMS
    of its 31×31 mean; ``coverage`` measured / in view; with ``floor`` (per-pixel relative 1-σ
    floor) ``floor_rms`` and ``ratio`` = rel_rms / floor_rms; defect counts with ``defects``.
    """
    rel = relative_error(flux, truth.luminance)
    bad = np.zeros(rel.shape, bool)
    bad[truth.defect_xy[:, 1], truth.defect_xy[:, 0]] = True
    r = np.where(bad, np.nan, rel)
    ok = np.isfinite(r)
    lf = low_frequency(r)
    out: dict[str, Any] = {
        "measured": int(np.isfinite(rel).sum()),
        "rel_rms": float(np.sqrt(np.mean(r[ok] ** 2))),
        "rel_p99": float(np.percentile(np.abs(r[ok]), 99)),
        "lf_rms": float(np.sqrt(np.nanmean(lf**2))),
    }
    if in_view is not None:
        out["in_view"] = int(in_view.sum())
        out["coverage"] = float((np.isfinite(rel) & in_view).sum() / max(int(in_view.sum()), 1))
    if floor is not None:
        f = np.asarray(floor, np.float64)[ok]
        fo = np.isfinite(f)
        out["floor_rms"] = float(np.sqrt(np.mean(f[fo] ** 2)))
        out["ratio"] = out["rel_rms"] / out["floor_rms"]
    if defects is not None:
        out["defects"] = score_defects(defects, truth.defects(),
                                       None if in_view is None else in_view)
    return out


def signal_floor(flux: np.ndarray, calib: Any, noise: Any, *, n_px: float = 9.0) -> np.ndarray:
    """The noise floor, relative: photon + read noise of each panel pixel's total signal.

    ``sqrt(gain · F · f + n_px · read²) / (F · f)`` with ``F`` the pixel's flux (corrected DN),
    ``f`` the normalised flat at its camera position (so ``F · f`` is the raw signal in DN) and
    ``n_px`` camera pixels of read noise. float64 ``(H_panel, W_panel)``, NaN where flux is NaN.
    The estimator's Cramér–Rao floor (``measure/floor.py``) is the stricter reference.
    """
    F = np.asarray(flux, np.float64)
    f = np.ones(F.shape)
    if getattr(noise, "flat", None) is not None:
        ys, xs = np.nonzero(np.isfinite(F))
        cam = calib.compact_map().points(np.stack([xs, ys], 1).astype(np.float64))
        H, W = noise.flat.shape
        cx = np.clip(np.rint(cam[:, 0]), 0, W - 1).astype(np.int64)
        cy = np.clip(np.rint(cam[:, 1]), 0, H - 1).astype(np.int64)
        f[ys, xs] = noise.flat[cy, cx]
    raw = F * f
    with np.errstate(all="ignore"):
        return np.sqrt(noise.gain * raw + n_px * noise.read_dn**2) / raw
