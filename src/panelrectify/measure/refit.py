"""Defect candidates of a full-field deconvolution, measured again without the smoothness that hides them.

The full-field solve (:func:`~.estimate.measure_full`) regularises every pixel towards its
neighbours: a dead pixel reads 0.4–0.5 and its neighbours 0.83, a bright one 1.35 for 1.6. For each
candidate (a pixel the smooth solution puts beyond a threshold, loosened) :func:`refit_candidates`
solves a small window of ``(2h+1)²`` panel pixels around it again — the same weighted least squares
on the same camera pixels, the pixels outside the window held at the smooth solution — with the
smoothness terms of every candidate in the window removed. The candidate's value is then free
of its neighbours, and its 1-σ is exact for that estimator: ``sqrt([N⁻¹ (FᵀWF) N⁻¹]_cc)`` with
``N = FᵀWF + λL`` (the regularisation of the other pixels is deterministic, so this is the
covariance of the noise alone). :func:`classify` turns value and σ into a kind, or ``"suspect"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .footprint import footprints

__all__ = ["refit_candidates", "classify", "KIND_SIGMA", "HALF"]

#: half-side (panel px) of the window solved again around a candidate
HALF = 3
#: a kind is given only where the refitted value lies this many of its σ inside the kind's range
#: (beyond its threshold); a significant pixel that does not is ``"suspect"``
KIND_SIGMA = 2.0


def refit_candidates(frame: np.ndarray, w: np.ndarray, map_x: np.ndarray, map_y: np.ndarray,
                     valid: np.ndarray, psf: Any, flux: np.ndarray, cand: np.ndarray, lam: float,
                     *, half: int = HALF) -> tuple[np.ndarray, np.ndarray]:
    """``(value, sigma)`` ``(K,)`` of each candidate panel (x, y) in ``cand`` ``(K, 2)`` (x, y), not
    numpy axis order: the window's weighted least squares with the candidates' smoothness removed.

    ``frame``, ``w``: the corrected frame and its weights (1 / variance); ``map_x``, ``map_y``,
    ``valid``: the panel pixels' camera positions; ``flux``: the smooth solution (panel, NaN where
    not solved); ``lam``: the absolute smoothness weight of the solve. NaN where the window cannot
    be solved (too few camera pixels, a singular system).
    """
    hp, wp = flux.shape
    H, W = frame.shape
    R = psf.radius
    cset = {(int(x), int(y)) for x, y in cand}
    val = np.full(len(cand), np.nan)
    sig = np.full(len(cand), np.nan)
    ho = half + 2  # the ring held at the smooth solution: its light reaches the window's camera pixels
    wins = []
    for x0, y0 in np.asarray(cand, np.int64):
        ys, xs = np.mgrid[max(y0 - ho, 0):min(y0 + ho + 1, hp), max(x0 - ho, 0):min(x0 + ho + 1, wp)]
        ys, xs = ys.ravel(), xs.ravel()
        inner = (np.abs(ys - y0) <= half) & (np.abs(xs - x0) <= half)
        keep = valid[ys, xs] & np.isfinite(map_x[ys, xs]) & (inner | np.isfinite(flux[ys, xs]))
        wins.append((ys[keep], xs[keep], inner[keep]))
    if not wins:
        return val, sig
    allpos = np.concatenate([np.stack([map_x[ys, xs], map_y[ys, xs]], axis=1) for ys, xs, _ in wins])
    fp_all = footprints(allpos, psf)  # one call for every window's pixels
    K_ = fp_all.values.shape[1]
    ll, kk = np.mgrid[:K_, :K_]
    start = 0
    for n, ((x0, y0), (ys, xs, inner)) in enumerate(zip(np.asarray(cand, np.int64), wins)):
        m = len(ys)
        vals, org = fp_all.values[start:start + m], fp_all.origin[start:start + m]
        start += m
        c_idx = np.flatnonzero(inner & (ys == y0) & (xs == x0))
        if not len(c_idx):
            continue
        cx, cy = map_x[y0, x0], map_y[y0, x0]
        qx0, qy0 = max(int(np.floor(cx)) - R - 2, 0), max(int(np.floor(cy)) - R - 2, 0)
        side = 2 * R + 6
        qx1, qy1 = min(qx0 + side, W), min(qy0 + side, H)
        qw = qx1 - qx0
        nq = (qy1 - qy0) * qw
        if nq < 9:
            continue
        # every footprint scattered into the window's camera pixels at once
        yy = org[:, 1, None, None] + ll[None] - qy0
        xx = org[:, 0, None, None] + kk[None] - qx0
        ins = (yy >= 0) & (yy < qy1 - qy0) & (xx >= 0) & (xx < qw)
        A = np.zeros((nq, m))
        src = np.broadcast_to(np.arange(m)[:, None, None], ins.shape)
        A[(yy * qw + xx)[ins], src[ins]] = vals[ins]
        c = frame[qy0:qy1, qx0:qx1].ravel().astype(np.float64)
        ww = w[qy0:qy1, qx0:qx1].ravel().astype(np.float64)
        u = np.flatnonzero(inner)
        o = np.flatnonzero(~inner)
        y = c - A[:, o] @ flux[ys[o], xs[o]]
        Au = A[:, u]
        F = Au.T @ (Au * ww[:, None])
        N = F.copy()
        rhs = Au.T @ (ww * y)
        pos = {(int(xx), int(yy)): j for j, (xx, yy) in enumerate(zip(xs, ys))}
        uj = {j: k for k, j in enumerate(u)}
        for j in u:  # the smoothness terms, without those of any candidate
            p = (int(xs[j]), int(ys[j]))
            if p in cset:
                continue
            for dxy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                q = (p[0] + dxy[0], p[1] + dxy[1])
                jq = pos.get(q)
                if jq is None or q in cset:
                    continue
                ku = uj[j]
                N[ku, ku] += lam
                if jq in uj:
                    N[ku, uj[jq]] -= lam
                else:
                    rhs[ku] += lam * flux[q[1], q[0]]
        try:
            Ninv = np.linalg.inv(N)
        except np.linalg.LinAlgError:
            continue
        x = Ninv @ rhs
        k = uj[int(c_idx[0])]
        cov = Ninv @ F @ Ninv
        if cov[k, k] > 0:
            val[n] = x[k]
            sig[n] = float(np.sqrt(cov[k, k]))
    return val, sig


def classify(rel: np.ndarray, sig_rel: np.ndarray, th: Any, *, min_snr: float = 5.0,
             kind_sigma: float = KIND_SIGMA) -> np.ndarray:
    """Per candidate: ``"dead"``, ``"dim"``, ``"bright"``, ``"suspect"`` or ``""`` (not a defect).

    A defect is beyond a threshold (``rel < th.dim`` or ``rel > th.bright``) and ``min_snr`` σ from
    1; it gets a kind where its value lies ``kind_sigma`` σ inside that kind's range, else
    ``"suspect"`` (a defect whose kind the noise does not tell).

    >>> from panelrectify.measure.defects import DefectThresholds
    >>> classify(np.array([0.05, 0.5, 0.8, 1.4, 0.9]), np.array([0.02, 0.05, 0.03, 0.05, 0.01]),
    ...          DefectThresholds()).tolist()
    ['dead', 'dim', 'suspect', 'bright', '']
    """
    r = np.asarray(rel, np.float64)
    s = np.asarray(sig_rel, np.float64)
    out = np.full(r.shape, "", dtype="<U7")
    ok = np.isfinite(r) & np.isfinite(s) & (s > 0)
    flag = ok & ((r < th.dim) | (r > th.bright)) & (np.abs(r - 1.0) > min_snr * s)
    m = kind_sigma * s
    dead = flag & (r + m < th.dead)
    dim = flag & (r - m > th.dead) & (r + m < th.dim)
    bright = flag & (r - m > th.bright)
    out[flag] = "suspect"
    out[dead] = "dead"
    out[dim] = "dim"
    out[bright] = "bright"
    return out


#: candidates: pixels whose smooth value is beyond this share of a threshold's distance from 1
#: (the smoothness keeps 55–65 % of a single pixel's deviation on the simulator's panels)
CANDIDATE_SHARE = 0.5
#: at most this many candidates are solved again (the most significant first)
MAX_CANDIDATES = 20000


def full_field_defects(lum: np.ndarray, sigma: np.ndarray, res: Any, th: Any, *,
                       min_snr: float = 5.0) -> list[dict[str, Any]]:
    """The defects of a full-field measurement, each candidate judged on its refitted value.

    The significance is ``z = max(min_snr, Φ⁻¹(1 − 1/(4n)))`` σ for ``n`` measured pixels (noise
    alone flags a pixel of the panel with probability under 1/2: 5.6 σ at 3840×2160), with every σ
    scaled by the smooth map's own spread about its local reference in its σ (robust, at least 1:
    the scatter σ does not hold). Candidates: ``lum`` over its fast local reference beyond
    ``CANDIDATE_SHARE`` of the way to a threshold and ``z`` σ from it. Each is solved again
    (``res.refit``), and those still beyond a threshold solved once more with the others held
    (the neighbours a defect's smoothing pulled past the loose cut); its ``relative`` is that value over the median of its 15×15 measured
    neighbours, ``relative_sigma`` its scaled 1-σ, and :func:`classify` gives the kind or
    ``"suspect"``.
    """
    from statistics import NormalDist  # scipy.stats would cost half a second to import

    from .defects import local_median_at, local_reference

    ref = local_reference(lum, th.window)
    with np.errstate(all="ignore"):
        rel = lum / ref
        z = np.abs(lum - ref) / sigma
    zs = z[::3, ::3]
    zs = zs[np.isfinite(zs)]
    # the spread of the smooth map about its local reference in its own σ: the noise the σ does
    # not hold (the smoothing of the panel's own pixel scatter, the noise model's error); >= 1
    spread = max(1.0, float(np.median(zs)) / 0.6745) if len(zs) else 1.0
    n = int(np.isfinite(lum).sum())
    z_crit = max(float(min_snr), NormalDist().inv_cdf(1.0 - 0.25 / max(n, 1)))  # < 1/2 false pixel per panel
    lo = 1.0 - CANDIDATE_SHARE * (1.0 - th.dim)
    hi = 1.0 + CANDIDATE_SHARE * (th.bright - 1.0)
    cand = np.isfinite(rel) & ((rel < lo) | (rel > hi)) & (z > z_crit * spread)
    ys, xs = np.nonzero(cand)
    if len(ys) > MAX_CANDIDATES:
        top = np.argsort(-z[ys, xs], kind="stable")[:MAX_CANDIDATES]
        top.sort()
        ys, xs = ys[top], xs[top]
    if not len(ys) or res.refit is None:
        return []
    for round_ in range(2):  # again with the candidates that stayed: a defect's neighbours,
        xy = np.stack([xs, ys], axis=1).astype(np.int64)  # pulled by the smoothness, are held again
        med = local_median_at(lum, xy, th.window)
        f_hat, s_hat = res.refit(xy)
        with np.errstate(all="ignore"):
            scale = lum[ys, xs].astype(np.float64) / np.asarray(res.flux, np.float64)[ys, xs]
            r_hat = f_hat * scale / med
            s_rel = s_hat * scale / med * spread
        kinds = classify(r_hat, s_rel, th, min_snr=z_crit)
        stay = kinds != ""
        if round_ == 1 or stay.all() or not stay.any():
            break
        xs, ys = xs[stay], ys[stay]
    return [{"x": int(xs[k]), "y": int(ys[k]), "kind": str(kinds[k]), "relative": float(r_hat[k]),
             "relative_sigma": float(s_rel[k])} for k in np.flatnonzero(kinds != "")]
