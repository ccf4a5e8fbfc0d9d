"""Find the dot grid in a capture, identify every dot's lattice index, and measure its centre.

Stages of :func:`detect_grid` (``method="guided"``, the default):

1. **Blobs.** The capture is binned 2×2 (when dots are large enough), smoothed, and thresholded
   against a local background (block medians) at ``max(6 σ_noise, 0.25 × local peak)``;
   connected components give blob centres, areas and fluxes. Nothing assumes where the panel is.
2. **Fiducial.** The enlarged dots hold ``(fiducial_size / dot_size)²`` times a dot's light; blobs
   with at least √ of that ratio are candidates. An affine grid-index → camera map is fitted to
   every ordered triple of candidates matched to three non-collinear fiducials of the spec; it
   must predict every other fiducial onto a candidate, not mirror, and land ordinary blobs on
   the lattice around the fiducial. The L of 3 + 1 has a single solution, which fixes 0° vs 180°.
3. **Seed and global parameters.** The dots within a few lattice steps of the fiducial are grown
   from it (stage 4 with the fiducial's affine map as the model), and the homography
   ``H_cam_panel`` (panel → camera, normalised DLT) is fitted to them: the paper's global
   parameters, eq. (6)–(8).
4. **Guided growth.** Ring after ring (breadth first over the lattice), each unvisited dot next to
   a found one is predicted from its measured neighbours — linear extrapolation along rows,
   columns and diagonals and parallelogram completion, falling back to a neighbour plus the
   homography's step — so lens distortion of hundreds of pixels never has to be predicted by one
   global model (the paper's eq. (9) predicts all dots from ``H``, which fails once distortion
   moves dots by half a pitch). A window at each prediction must hold one compact blob whose
   peak stands out of the noise (5×), that does not touch the window edge, lies within 0.3 local
   pitch of the prediction, holds no single-pixel spike (hot pixel) beyond what the dots found
   so far show, and has area and flux within a factor of 3 of its found neighbours' (so
   vignetting and fisheye compression, which change slowly, pass). Each ring is one vectorised
   step (a compiled pass over its windows).
5. **Centroids.** All accepted dots are measured at once by the centroider: the paper's
   thresholded centroid by default, ``centroider="weighted"`` for the unbiased
   :class:`~panelrectify.detect.WeightedCentroid`.
6. **Dirt.** Dots whose measured centre the production dirt would move are rejected with their
   reason (``rejected``): a peak at the ADC maximum ("saturated", checked before the centroids),
   a flux at least 5 % (and 4 robust σ) under the mean of the opposite neighbours' (sensor dust;
   an enlarged dot 5 % under the other enlarged dots), and a single-pixel spike on the dot's
   flank whose pull on the centre is estimated above 0.025 px (a hot pixel the growth's spike
   test misses). Under the issue's dirt (5 % missing dots, 40 dust, 500 hot pixels, 50
   particles, 20 saturated dots, full well 1500 e-, vignetting 0.8) no accepted dot next to a
   defect is off by more than ~0.1 camera px (before: up to 0.37 px; tests/test_robustness.py).

``method="local"`` is the paper's unguided baseline: one global threshold (mean + ``global_k``
standard deviations of the whole image), connected components at full resolution, thresholded
centroids of the components, and the lattice indices assigned by walking from the fiducial to
the nearest blob along the local lattice vectors, without a homography.

Measured (simulator, full size: 4896×2752 capture, ``DotGridSpec.for_panel()`` 96×54 dots, 12-bit,
seed 0; error = camera (x, y) − ``rig(dot_centers)`` over the 5180 ordinary dots)
-------------------------------------------------------------------------------------------------
All 5184 of 5184 dots found and identified for "paper", "barrel" (~200 px at the corners) and
"fisheye" (~345 px) with every method. Noisy captures, RMS / p99 / max in camera px:

========  ========================  ========================  ========================
preset    guided, weighted          guided, thresholded       local (components)
========  ========================  ========================  ========================
paper     0.0096 / 0.021 / 0.028    0.046 / 0.091 / 0.118     0.064 / 0.130 / 0.181
barrel    0.0091 / 0.019 / 0.031    0.083 / 0.166 / 0.207     0.060 / 0.124 / 0.153
fisheye   0.0089 / 0.019 / 0.028    0.082 / 0.158 / 0.203     0.060 / 0.124 / 0.148
========  ========================  ========================  ========================

Noise-free renders: guided weighted max 0.0014 / 0.0012 / 0.0011 px (thresholded 0.10 / 0.19 /
0.19). Time per capture (2 shared cores, load 2–4, min of 5; guided): blobs 33–60 ms, fiducial
2 ms, seed 4 ms, growth 63–98 ms, centroids 20–35 ms, total 129–215 ms (130–140 ms for "paper"
and "barrel"); ``method="local"`` 145–250 ms (full-resolution components).
Also checked: rotation 180° and 183°, partial views (panel shifted 400–500 px off the frame),
3 % missing dots, tilt 20°, vignetting 0.9 at 1/7 exposure, blur σ 2 px, dots of 1.9 px
(magnification 0.6), dark dots on an unevenly lit background.

Examples
--------
>>> import numpy as np
>>> from panelrectify.pattern import DotGridSpec
>>> from panelrectify.simulate import preset_rig, render_dot_capture
>>> rig = preset_rig("barrel", scale=0.25)
>>> spec = DotGridSpec.for_panel(width=960, height=540, pitch=40, dot=3)
>>> cap = render_dot_capture(spec, rig, seed=0)
>>> det = detect_grid(cap.image, spec, centroider="weighted")
>>> det.stats["n_found"], det.stats["n_expected"], round(det.orientation_deg)
(312, 312, 0)
>>> err = np.hypot(*(det.camera_xy.reshape(-1, 2) - cap.dot_truth()).T)
>>> bool(err.max() < 0.05)
True

Notes
-----
Conventions as in ``docs/conventions.md``: camera (x, y), pixel centres at integers; dot ``(i, j)``
is column ``i``, row ``j``; per-dot arrays are ``(rows, cols)``.

References
----------
.. [1] The paper's global parameters (eq. (6)–(8)), guided detection (eq. (9)) and its "local"
   baseline.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numba
import numpy as np
from scipy.spatial import cKDTree

from .detect import (
    OK,
    REASONS,
    REJECTED,
    DotMeasurement,
    ThresholdCentroid,
    WeightedCentroid,
    measure_dots,
    window_ring,
)
from .errors import InvalidInputError, PatternNotFoundError
from .io import check_image
from .mapping.homography import FailedEstimation, Homography
from .pattern import DotGridSpec

__all__ = ["GridDetection", "detect_grid", "find_blobs", "Blobs"]


# --------------------------------------------------------------------------------------- results
@dataclass
class GridDetection:
    """The dot grid found in one capture.

    Attributes
    ----------
    camera_xy : (rows, cols, 2) ndarray of float64
        Camera (x, y) of dot ``(i, j)`` at ``[j, i]`` ((x, y), not numpy axis order); NaN where not
        found.
    found : (rows, cols) ndarray of bool
        True where the dot was found and identified.
    rejected : list of (int, int, str)
        ``(i, j, reason)`` for dots that were looked for inside the image and rejected.
    H_cam_panel : Homography
        Panel → camera homography fitted to the dots around the fiducial (global parameters).
    orientation_deg : float
        Direction of the grid's +i axis in the camera, degrees in [-90, 270): about 0 for an
        upright view, about 180 for a camera mounted upside down.
    stats : dict
        ``n_found``, ``n_expected``, ``n_rejected``, ``n_outside`` (predicted outside the image),
        ``n_blobs``, ``n_rings`` (growth steps), ``pitch_cam`` (camera px between neighbouring
        dots at the fiducial), ``method``, ``fiducial`` (candidate counts), ``warnings`` (list of
        str, e.g. a spec whose grid cannot fit the image) and ``timings``: seconds per stage
        (``prepare``, ``blobs``, ``fiducial``, ``seed``, ``grow``, ``check``, ``centroid``,
        ``total``).
    measurement : DotMeasurement
        Per-dot flux, area, peak, background of the final centroids, flattened ``k = j*cols + i``.
    spec : DotGridSpec
        The spec the grid was identified against.
    """

    camera_xy: np.ndarray
    found: np.ndarray
    rejected: list[tuple[int, int, str]]
    H_cam_panel: Homography
    orientation_deg: float
    stats: dict[str, Any]
    measurement: DotMeasurement
    spec: DotGridSpec = field(repr=False)

    def points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ij, panel_xy, camera_xy)`` of the found dots: ``(M, 2)`` int, float64, float64."""
        jj, ii = np.nonzero(self.found)
        ij = np.stack([ii, jj], axis=1)
        return ij, self.spec.grid_to_panel(ij.astype(np.float64)), self.camera_xy[jj, ii]

    def __repr__(self) -> str:
        s = self.stats
        return (
            f"GridDetection({s['n_found']} of {s['n_expected']} dots, method={s['method']!r}, "
            f"orientation {self.orientation_deg:.1f} deg)"
        )


@dataclass
class Blobs:
    """Connected components of a thresholded capture: ``xy`` (M, 2) camera (x, y), ``area`` (M,)
    in full-resolution pixels, ``flux`` (M,) background-subtracted DN, ``peak`` (M,) DN above
    background; ``threshold``, ``background``, ``noise``, ``image_peak`` (DN) describe the cut."""

    xy: np.ndarray
    area: np.ndarray
    flux: np.ndarray
    peak: np.ndarray
    threshold: float
    background: float
    noise: float
    image_peak: float


# --------------------------------------------------------------------------------------- helpers
def _saturation_level(img: np.ndarray) -> float:
    if img.dtype == np.uint8:
        return 255.0
    if img.dtype == np.uint16:
        return 4095.0 if int(img.max()) <= 4095 else 65535.0
    return float("inf")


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
    import cv2

    img = check_image(image)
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
        threshold=float(np.median(thr_c)),
        background=bg_level,
        noise=noise,
        image_peak=float(sm.max()),
    )


# ---------------------------------------------------------------------------- fiducial matching
def _affine_from_3(g: np.ndarray, c: np.ndarray) -> np.ndarray | None:
    """2×3 affine A with c = A @ [g, 1] for 3 grid points g (3, 2) and camera points c (3, 2)."""
    G = np.column_stack([g, np.ones(3)])
    if abs(np.linalg.det(G)) < 1e-9:
        return None
    return np.linalg.solve(G, c).T


def _apply_affine(A: np.ndarray, g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, dtype=np.float64)
    return g @ A[:, :2].T + A[:, 2]


def _fit_affine(g: np.ndarray, c: np.ndarray) -> np.ndarray:
    G = np.column_stack([g, np.ones(len(g))])
    sol, *_ = np.linalg.lstsq(G, c, rcond=None)
    return sol.T


def _angle(A: np.ndarray) -> float:
    return math.degrees(math.atan2(A[1, 0], A[0, 0]))


def _identify_fiducials(
    spec: DotGridSpec, blobs: Blobs, *, max_candidates: int = 12
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Return (affine grid → camera (2, 3), candidate index per spec fiducial, info)."""
    F = np.asarray(spec.fiducials, dtype=np.float64)
    ratio = (spec.fiducial_size / spec.dot_size) ** 2
    med_flux = float(np.median(blobs.flux))
    med_area = float(np.median(blobs.area))
    fr = blobs.flux / med_flux
    ar = blobs.area / med_area
    cand = np.flatnonzero((fr >= math.sqrt(ratio)) & (ar >= min(2.0, math.sqrt(ratio))))
    cand = cand[np.argsort(-fr[cand])][:max_candidates]
    info = {
        "n_candidates": int(len(cand)),
        "largest_flux_ratio": float(fr.max()) if len(fr) else 0.0,
        "expected_ratio": ratio,
    }
    if len(cand) < len(F):
        raise PatternNotFoundError(
            f"fiducial not found: the spec has {len(F)} enlarged dots (about {ratio:.0f}x a dot's "
            f"flux) but only {len(cand)} of the {len(blobs.xy)} blobs are at least "
            f"{math.sqrt(ratio):.1f}x the median blob flux (largest ratio {info['largest_flux_ratio']:.1f}); "
            f"is the fiducial in view and does the spec match the pattern shown?"
        )
    # a non-collinear triple of spec fiducials, as spread as possible
    best, tri = -1.0, None
    for t in itertools.combinations(range(len(F)), 3):
        u, v = F[t[1]] - F[t[0]], F[t[2]] - F[t[0]]
        a = abs(u[0] * v[1] - u[1] * v[0])
        if a > best + 1e-9:
            best, tri = a, t
    if tri is None or best <= 0:
        raise InvalidInputError("the spec's fiducials are collinear; they cannot fix the grid's pose")
    tri = list(tri)
    others = [k for k in range(len(F)) if k not in tri]
    cxy = blobs.xy[cand]
    tree_all = cKDTree(blobs.xy)
    ordinary = np.ones(len(blobs.xy), bool)
    ordinary[cand] = False
    sols = []
    for perm in itertools.permutations(range(len(cand)), 3):
        A = _affine_from_3(F[tri], cxy[list(perm)])
        if A is None:
            continue
        L = A[:, :2]
        det = np.linalg.det(L)
        ei, ej = np.linalg.norm(L[:, 0]), np.linalg.norm(L[:, 1])
        if det <= 0 or not (0.5 < ei / ej < 2.0):
            continue
        cosang = abs(L[:, 0] @ L[:, 1]) / (ei * ej)
        if cosang > 0.5:
            continue
        step = math.sqrt(det)
        assign = [0] * len(F)
        for k, p in zip(tri, perm):
            assign[k] = int(cand[p])
        okk = True
        err = 0.0
        for k in others:
            pr = _apply_affine(A, F[k])
            d = np.linalg.norm(cxy - pr, axis=1)
            m = int(np.argmin(d))
            if d[m] > 0.25 * step or cand[m] in assign:
                okk = False
                break
            assign[k] = int(cand[m])
            err += d[m] ** 2
        if not okk:
            continue
        # the enlarged dots are alike: a faint blob standing in for one is a wrong match
        fl = blobs.flux[np.array(assign)]
        alike = float(fl.min() / fl.max()) if fl.max() > 0 else 0.0
        if alike < 0.35:
            continue
        # ordinary dots must sit on the lattice around the fiducials
        ring = {(int(i + di), int(j + dj)) for i, j in F for di in (-1, 0, 1) for dj in (-1, 0, 1)}
        ring -= {(int(i), int(j)) for i, j in F}
        ring = np.array(sorted(ring), dtype=np.float64)
        pr = _apply_affine(A, ring)
        d, nn = tree_all.query(pr)
        hit = (d < 0.25 * step) & ordinary[nn]
        if hit.mean() < 0.5:
            continue
        ang = math.degrees(math.atan2(L[1, 0], L[0, 0]))
        sols.append((-round(float(hit.mean()), 1), -round(alike, 1), err,
                     abs(((ang + 180) % 360) - 180), A, assign))
    if not sols:
        raise PatternNotFoundError(
            f"fiducial not found: {len(cand)} enlarged blobs (flux >= {math.sqrt(ratio):.1f}x the "
            f"median) were found at {np.round(cxy).astype(int).tolist()}, but no {len(F)} of them "
            f"form the spec's fiducial {list(spec.fiducials)} (column, row) with dots of the lattice "
            f"around it; does the spec match the pattern shown?"
        )
    if spec.orientation_ambiguous:
        sols.sort(key=lambda s: (s[0], s[1], s[3], s[2]))
    else:
        sols.sort(key=lambda s: (s[0], s[1], s[2]))
        best = sols[0]
        rivals = [q for q in sols[1:] if q[:2] == best[:2] and q[2] < 4 * best[2] + 1.0
                  and abs(((_angle(q[4]) - _angle(best[4]) + 180) % 360) - 180) > 90]
        if rivals:
            raise PatternNotFoundError(
                f"fiducial ambiguous: {len(rivals) + 1} arrangements of the enlarged blobs at "
                f"{np.round(cxy).astype(int).tolist()} fit the spec's fiducial equally well, in "
                f"opposite orientations; is the image too dark or noisy? (largest flux ratio "
                f"{info['largest_flux_ratio']:.1f})"
            )
    A, assign = sols[0][4], sols[0][5]
    info["n_solutions"] = len(sols)
    return A, np.array(assign), info


# ------------------------------------------------------------------------------------ growth
_DIRS8 = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)]


def _shift(a: np.ndarray, di: int, dj: int, pad: int = 2) -> np.ndarray:
    """a[j - dj, i - di] for every (j, i), from an array padded by ``pad`` (NaN/False outside)."""
    rows, cols = a.shape[0] - 2 * pad, a.shape[1] - 2 * pad
    return a[pad - dj : pad - dj + rows, pad - di : pad - di + cols]


def _pad(a: np.ndarray, fill: Any, pad: int = 2) -> np.ndarray:
    """``a`` with ``pad`` rows/columns of ``fill`` around its first two axes (np.pad is slow)."""
    out = np.full((a.shape[0] + 2 * pad, a.shape[1] + 2 * pad) + a.shape[2:], fill, dtype=a.dtype)
    out[pad:-pad, pad:-pad] = a
    return out


def _gather(P: np.ndarray, jj: np.ndarray, ii: np.ndarray, di: int, dj: int) -> np.ndarray:
    """Values at dots ``(i - di, j - dj)`` from an array padded by 2 (NaN outside)."""
    return P[jj + 2 - dj, ii + 2 - di]


def _predict(
    xy: np.ndarray, found: np.ndarray, jj: np.ndarray, ii: np.ndarray, model_xy: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Predict camera (x, y) of the dots ``(ii, jj)`` from their found neighbours.

    Linear extrapolation ``2 x[p-d] - x[p-2d]`` along 8 directions and parallelogram completion
    ``x[p-a] + x[p-b] - x[p-a-b]``, averaged; where none applies, a neighbour plus the model's
    step. Returns ``(pred (n, 2), local pitch (n,))``; NaN where no neighbour is found.
    """
    P = _pad(np.where(found[..., None], xy, np.nan), np.nan)
    n = len(jj)
    acc = np.zeros((n, 2))
    cnt = np.zeros(n)
    nb = {d: _gather(P, jj, ii, *d) for d in _DIRS8}
    for di, dj in _DIRS8:
        e = 2 * nb[(di, dj)] - _gather(P, jj, ii, 2 * di, 2 * dj)
        ok = np.isfinite(e[:, 0])
        acc[ok] += e[ok]
        cnt[ok] += 1
    for si in (1, -1):
        for sj in (1, -1):
            e = nb[(si, 0)] + nb[(0, sj)] - nb[(si, sj)]
            ok = np.isfinite(e[:, 0])
            acc[ok] += e[ok]
            cnt[ok] += 1
    pred = np.full((n, 2), np.nan)
    good = cnt > 0
    pred[good] = acc[good] / cnt[good][:, None]
    need = ~good
    if need.any() and model_xy is not None:
        M = _pad(model_xy, np.nan)
        m0 = M[jj + 2, ii + 2]
        facc = np.zeros((n, 2))
        fcnt = np.zeros(n)
        for di, dj in _DIRS8:
            e = nb[(di, dj)] + m0 - _gather(M, jj, ii, di, dj)
            okf = need & np.isfinite(e[:, 0])
            facc[okf] += e[okf]
            fcnt[okf] += 1
        fb = need & (fcnt > 0)
        pred[fb] = facc[fb] / fcnt[fb][:, None]
    pitch = np.full(n, np.inf)
    for (di, dj), a in nb.items():
        d = np.hypot(a[:, 0] - pred[:, 0], a[:, 1] - pred[:, 1]) / math.hypot(di, dj)
        pitch = np.fmin(pitch, np.where(np.isfinite(d), d, np.inf))
    return pred, pitch


def _neighbour_mean(v: np.ndarray, valid: np.ndarray, jj: np.ndarray, ii: np.ndarray) -> np.ndarray:
    """Mean of ``v`` over the valid 8-neighbours of the dots ``(ii, jj)``; NaN where none."""
    P = _pad(np.where(valid, v, np.nan), np.nan)
    acc = np.zeros(len(jj))
    cnt = np.zeros(len(jj))
    for di, dj in _DIRS8:
        a = _gather(P, jj, ii, di, dj)
        ok = np.isfinite(a)
        acc[ok] += a[ok]
        cnt[ok] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, acc / cnt, np.nan)


@numba.njit(cache=True, nogil=True)
def _inspect_kernel(img, px, py, radius, half_max, half_min):  # pragma: no cover - compiled
    n = px.shape[0]
    H, W = img.shape
    wm = 2 * half_max + 1
    out = np.full((n, 11), np.nan)
    ringm = np.empty(4 * (wm - 1))
    devm = np.empty(4 * (wm - 1))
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
        ring = ringm[: 4 * (w - 1)]
        out[k, 9] = 1.0
        m = 0
        for t in range(w):
            ring[m] = img[cy - half, cx - half + t]
            ring[m + 1] = img[cy + half, cx - half + t]
            m += 2
        for t in range(1, w - 1):
            ring[m] = img[cy - half + t, cx - half]
            ring[m + 1] = img[cy - half + t, cx + half]
            m += 2
        bg = np.median(ring)
        dev = devm[: 4 * (w - 1)]
        for t in range(4 * (w - 1)):
            dev[t] = abs(ring[t] - bg)
        noise = max(1.4826 * np.median(dev), 0.5)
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
        # largest single-pixel spike above its 4 neighbours (a hot pixel stands out; a dot does not)
        spike = 0.0
        for yy in range(1, w - 1):
            for xx in range(1, w - 1):
                if d2[yy, xx] > r2:
                    continue
                m4 = max(max(g[yy - 1, xx], g[yy + 1, xx]), max(g[yy, xx - 1], g[yy, xx + 1]))
                sp = g[yy, xx] - m4
                if sp > spike:
                    spike = sp
        out[k, 10] = spike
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


def _inspect(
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
    o = _inspect_kernel(
        img, p[:, 0].copy(), p[:, 1].copy(), np.ascontiguousarray(radius, np.float64), int(half), hm
    )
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


@dataclass
class _State:
    xy: np.ndarray
    found: np.ndarray
    tried: np.ndarray
    flux: np.ndarray
    area: np.ndarray
    peak: np.ndarray
    rejected: list
    n_outside: int = 0
    n_rings: int = 0


def _grow(
    st: _State,
    spec: DotGridSpec,
    measure: Any,
    model: Any,
    allowed: np.ndarray,
    fidmask: np.ndarray,
    *,
    max_rings: int,
) -> None:
    """Breadth-first growth over the lattice; ``measure(pred (n,2), pitch (n,), ref_flux, ref_area,
    idx (n,2)) -> (accept (n,), xy (n,2), flux, area, peak, reason list, outside (n,))``."""
    ij = spec.dot_indices().reshape(spec.rows, spec.cols, 2)
    model_xy = None
    if model is not None:
        model_xy = model(spec.dot_centers()).reshape(spec.rows, spec.cols, 2)
    for _ in range(max_rings):
        Fp = _pad(st.found, False)
        near = np.zeros_like(st.found)
        for di, dj in _DIRS8:
            near |= _shift(Fp, di, dj)
        frontier = near & ~st.tried & allowed
        if not frontier.any():
            break
        st.n_rings += 1
        jj, ii = np.nonzero(frontier)
        p, pitch = _predict(st.xy, st.found, jj, ii, model_xy)
        okp = np.isfinite(p).all(axis=1)
        st.tried[jj, ii] = True
        jj, ii, p, pitch = jj[okp], ii[okp], p[okp], pitch[okp]
        if not len(jj):
            continue
        ordinary = ~fidmask
        ref_flux = _neighbour_mean(st.flux, st.found & ordinary, jj, ii)
        ref_area = _neighbour_mean(st.area, st.found & ordinary, jj, ii)
        fid_here = fidmask[jj, ii]
        rf = ref_flux * np.where(fid_here, (spec.fiducial_size / spec.dot_size) ** 2, 1.0)
        ra = ref_area * np.where(fid_here, (spec.fiducial_size / spec.dot_size) ** 2, 1.0)
        acc, mxy, fl, ar, pk, reasons, outside = measure(p, pitch, rf, ra, ij[jj, ii])
        st.n_outside += int(outside.sum())
        a = acc
        st.xy[jj[a], ii[a]] = mxy[a]
        st.found[jj[a], ii[a]] = True
        st.flux[jj[a], ii[a]] = fl[a]
        st.area[jj[a], ii[a]] = ar[a]
        st.peak[jj[a], ii[a]] = pk[a]
        for k in np.flatnonzero(~a & ~outside):
            st.rejected.append((int(ii[k]), int(jj[k]), reasons[k]))


def _ratio_text(v: float) -> str:
    return f"{v:.2f}x"


def _make_guided_measure(img: np.ndarray, half: int, half_min: int, min_snr: float = 5.0):
    spikes: list[np.ndarray] = []  # spike / peak of accepted dots: what a clean dot looks like

    def measure(p, pitch, rf, ra, ij):
        radius = np.clip(0.42 * np.where(np.isfinite(pitch), pitch, 2 * half), 2.0, half)
        r = _inspect(img, p, radius, half, half_min)
        n = len(p)
        reasons = [""] * n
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
            (outside, "window leaves the image"),
            (r["snr"] < min_snr, "no dot: peak under 5x the noise"),
            (r["edge"], "blob touches the window edge (neighbour or stray light)"),
            (r["spread"] > 2.0 * r["area"] / (2 * np.pi) + 1.0, "more than one blob in the window"),
            (~(off <= 0.3 * np.where(np.isfinite(pitch), pitch, np.inf)), "blob far from prediction"),
            ((sratio > ref + 0.15) & (r["spike"] > 10 * r["noise"]),
             "a single-pixel spike in the window (hot pixel?)"),
            (np.isfinite(fr) & ((fr < 1 / 3) | (fr > 3)), "flux"),
            (np.isfinite(arr) & ((arr < 1 / 3) | (arr > 3)), "area"),
        ]
        for bad, text in checks:
            new = bad & acc
            for k in np.flatnonzero(new):
                if text == "flux":
                    reasons[k] = f"flux {_ratio_text(fr[k])} its neighbours'"
                elif text == "area":
                    reasons[k] = f"area {_ratio_text(arr[k])} its neighbours'"
                else:
                    reasons[k] = text
            acc &= ~bad
        spikes.append(sratio[acc & np.isfinite(sratio)])
        return acc, r["xy"], r["flux"], r["area"], r["raw_peak"], reasons, outside

    return measure


def _make_local_measure(blobs: Blobs, shape: tuple[int, int]):
    tree = cKDTree(blobs.xy)
    taken = np.zeros(len(blobs.xy), bool)
    H, W = shape

    def measure(p, pitch, rf, ra, ij):
        n = len(p)
        outside = (p[:, 0] < -0.5) | (p[:, 1] < -0.5) | (p[:, 0] > W - 0.5) | (p[:, 1] > H - 0.5)
        d, k = tree.query(p)
        lim = 0.3 * np.where(np.isfinite(pitch), pitch, np.inf)
        acc = (d <= lim) & ~outside
        reasons = ["no blob near the prediction" if not a else "" for a in acc]
        with np.errstate(invalid="ignore", divide="ignore"):
            fr = blobs.flux[k] / rf
        badf = acc & np.isfinite(fr) & ((fr < 1 / 3) | (fr > 3))
        for q in np.flatnonzero(badf):
            reasons[q] = f"flux {_ratio_text(fr[q])} its neighbours'"
        acc &= ~badf
        # one blob per dot: a blob claimed twice goes to neither
        kk = np.where(acc, k, -1)
        dup = acc & (taken[np.maximum(kk, 0)] | (np.bincount(kk[acc], minlength=len(taken))[np.maximum(kk, 0)] > 1))
        for q in np.flatnonzero(dup):
            reasons[q] = "blob claimed by two dots"
        acc &= ~dup
        taken[k[acc]] = True
        xy = blobs.xy[k]
        return acc, xy, blobs.flux[k], blobs.area[k], blobs.peak[k], reasons, outside

    return measure


# ------------------------------------------------------------------------------------ main entry
def _local_blobs(img: np.ndarray, global_k: float) -> Blobs:
    """Full-resolution blobs at one global threshold, mean + k·std (the paper's local method)."""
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
        threshold=th,
        background=med,
        noise=float(sd),
        image_peak=float(f.max()),
    )


def detect_grid(
    image: np.ndarray,
    spec: DotGridSpec,
    *,
    method: Literal["guided", "local"] = "guided",
    centroider: Any = None,
    k: float = 1.0,
    half_window: int | None = None,
    polarity: Literal["bright", "dark"] | None = None,
    seed_radius: int = 4,
    global_k: float = 3.0,
) -> GridDetection:
    """Find, identify and measure the dot grid of ``spec`` in a capture.

    Parameters
    ----------
    image : (H, W) ndarray of uint8, uint16, float32 or float64
        The capture (12-bit data in uint16 for the paper's camera). Not modified.
    spec : DotGridSpec
        The pattern shown; it must have fiducials.
    method : {"guided", "local"}
        ``"guided"``: fiducial → homography → guided growth → centroids (see the module
        docstring). ``"local"``: the paper's unguided baseline (global threshold, connected
        components, lattice walking).
    centroider : None, "threshold", "weighted" or a centroider object
        Final centroid estimator for ``method="guided"`` (ignored by ``"local"``, which keeps the
        components' thresholded centroids). None or "threshold": the paper's
        :class:`~panelrectify.detect.ThresholdCentroid` ``(k)`` (per-dot pixel-phase error RMS
        0.05–0.08 px); "weighted": :class:`~panelrectify.detect.WeightedCentroid` with its width
        set from the dots' measured size (unbiased, ~0.01 px RMS on the simulator); or any object
        with ``measure(stack)`` (or a callable ``patch -> (x, y)``). A ``WeightedCentroid``
        passed in measures the enlarged dots with its width scaled by
        ``fiducial_size / dot_size``.
    k : float
        Threshold of the thresholded centroid, paper eq. (3).
    half_window : int, optional
        Half side of the final centroid window, camera px; default from the dots' measured size
        (``ceil(1.4 d + 1)`` for the thresholded centroid, ``d`` the dot's half-maximum diameter,
        about 8 px for the paper's rig; ``ceil(3.5 sigma + 1)`` for the weighted one).
    polarity : {"bright", "dark"}, optional
        Default: ``spec.polarity``. Dark dots are found by inverting the image.
    seed_radius : int
        Lattice radius (steps) around the fiducial used for ``H_cam_panel``.
    global_k : float
        ``method="local"``: global threshold = mean + ``global_k`` × std of the image.

    Returns
    -------
    GridDetection

    Raises
    ------
    InvalidInputError
        Wrong dtype, shape, NaN pixels, or a spec without fiducials.
    PatternNotFoundError
        No or too few blobs, fiducial not found, saturated dots, or a spec that does not match
        the pattern (dots continue beyond the spec's grid). The message says what was found.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    img = check_image(image)
    if not isinstance(spec, DotGridSpec):
        raise InvalidInputError(f"spec must be a DotGridSpec, got {type(spec).__name__}")
    if not spec.fiducials:
        raise InvalidInputError(
            "spec has no fiducials; detect_grid needs enlarged dots to identify the lattice indices"
        )
    if method not in ("guided", "local"):
        raise InvalidInputError(f"method must be 'guided' or 'local', got {method!r}")
    pol = spec.polarity if polarity is None else polarity
    if pol not in ("bright", "dark"):
        raise InvalidInputError(f"polarity must be 'bright' or 'dark', got {pol!r}")
    H, W = img.shape
    sat = _saturation_level(img)
    # rough prior from the spec if the panel about fills the frame: camera pitch, dot size
    prior_pitch = min(W / spec.cols, H / spec.rows)
    prior_dot = spec.dot_size / spec.pitch * prior_pitch
    if pol == "dark":
        work = np.float32(img.max()) - img.astype(np.float32)
    else:
        work = img
    timings["prepare"] = time.perf_counter() - t0

    img_peak = float(img.max())
    binnings = ([2, 1] if prior_dot >= 3.0 else [1]) if method == "guided" else [0]
    for attempt, b in enumerate(binnings):
        last = attempt == len(binnings) - 1
        t = time.perf_counter()
        if b:
            blobs = find_blobs(img, polarity=pol, binning=b, block=int(max(32, 1.3 * prior_pitch)))
        else:
            blobs = _local_blobs(np.asarray(work), global_k)
        timings["blobs"] = timings.get("blobs", 0.0) + time.perf_counter() - t
        n_blobs = len(blobs.xy)
        try:
            if n_blobs < 8:
                raise PatternNotFoundError(
                    f"pattern spec says {spec.cols}x{spec.rows} dots, but only {n_blobs} "
                    f"{'bright' if pol == 'bright' else 'dark'} blobs were found in the "
                    f"{W}x{H} image; is the pattern displayed, the exposure right and the polarity "
                    f"{pol!r} right? (peak {img_peak:.0f} DN, background {blobs.background:.0f} DN, "
                    f"noise {blobs.noise:.1f} DN, threshold {blobs.threshold:.0f} DN)"
                )
            if n_blobs > 1.5 * spec.n_dots + 50:
                raise PatternNotFoundError(
                    f"pattern spec says {spec.cols}x{spec.rows} = {spec.n_dots} dots, but {n_blobs} "
                    f"blobs were found; does the spec match the pattern shown (pitch, panel size), "
                    f"or is the image noise? (peak {img_peak:.0f} DN, threshold "
                    f"{blobs.threshold:.0f} DN)"
                )
            t = time.perf_counter()
            A, fid_blob, finfo = _identify_fiducials(spec, blobs)
            timings["fiducial"] = timings.get("fiducial", 0.0) + time.perf_counter() - t
            finfo["binning"] = max(b, 1)
            break
        except PatternNotFoundError:
            if last:
                raise
            # dots smaller than the frame-filling prior: look again at full resolution
    F = np.asarray(spec.fiducials, dtype=np.int64)
    Lm = A[:, :2]
    pitch_cam = math.sqrt(abs(np.linalg.det(Lm)))
    orientation = math.degrees(math.atan2(Lm[1, 0], Lm[0, 0]))
    if orientation < -90:
        orientation += 360

    rows, cols = spec.rows, spec.cols
    fidmask = spec.fiducial_mask()
    st = _State(
        xy=np.full((rows, cols, 2), np.nan),
        found=np.zeros((rows, cols), bool),
        tried=np.zeros((rows, cols), bool),
        flux=np.full((rows, cols), np.nan),
        area=np.full((rows, cols), np.nan),
        peak=np.full((rows, cols), np.nan),
        rejected=[],
    )
    t = time.perf_counter()
    ratio = (spec.fiducial_size / spec.dot_size) ** 2
    fid_half = int(math.ceil(0.5 * spec.fiducial_size / spec.pitch * pitch_cam + 3))
    fid_half = min(fid_half, int(0.45 * pitch_cam))
    if method == "guided":
        fm = _inspect(
            work, blobs.xy[fid_blob], np.full(len(F), float(fid_half)), fid_half
        )
        fxy = np.where(fm["inside"][:, None], fm["xy"], blobs.xy[fid_blob])
        ffl = fm["flux"]
        far = fm["area"]
        fpk = fm["raw_peak"]
    else:
        fxy, ffl, far, fpk = (blobs.xy[fid_blob], blobs.flux[fid_blob], blobs.area[fid_blob],
                              blobs.peak[fid_blob])
    st.xy[F[:, 1], F[:, 0]] = fxy
    st.found[F[:, 1], F[:, 0]] = True
    st.tried[F[:, 1], F[:, 0]] = True
    st.flux[F[:, 1], F[:, 0]] = ffl
    st.area[F[:, 1], F[:, 0]] = far
    st.peak[F[:, 1], F[:, 0]] = fpk
    A2 = _fit_affine(F.astype(np.float64), fxy)
    # the seed: the block around the fiducial, grown with the fiducial's affine map as the model
    jj, ii = np.mgrid[0:rows, 0:cols]
    fc = F.mean(axis=0)
    allowed_seed = (np.abs(ii - fc[0]) <= seed_radius + 1) & (np.abs(jj - fc[1]) <= seed_radius)
    dot_cam = spec.dot_size / spec.pitch * pitch_cam
    half_search = int(max(4, math.ceil(min(0.42 * pitch_cam, 2.0 * dot_cam + 3))))
    if method == "guided":
        half_min = int(min(half_search, math.ceil(1.6 * dot_cam + 1)))
        measure = _make_guided_measure(work, half_search, half_min)
    else:
        measure = _make_local_measure(blobs, (H, W))
    # the "ordinary flux" reference for the first ring comes from the fiducials / ratio
    st.flux[F[:, 1], F[:, 0]] = ffl
    fid_ref_flux = float(np.median(ffl)) / ratio
    fid_ref_area = float(np.median(far)) / ratio
    seed_flux = st.flux.copy()

    def affine_model(panel_xy: np.ndarray) -> np.ndarray:
        g = spec.panel_to_grid(panel_xy)
        return _apply_affine(A2, g)

    # temporarily mark fiducial flux as ordinary-equivalent so the first ring has a reference
    st.flux[F[:, 1], F[:, 0]] = fid_ref_flux
    st.area[F[:, 1], F[:, 0]] = fid_ref_area
    _grow(st, spec, measure, affine_model, allowed_seed, np.zeros_like(fidmask), max_rings=2 * seed_radius + 4)
    st.flux[F[:, 1], F[:, 0]] = seed_flux[F[:, 1], F[:, 0]]
    st.area[F[:, 1], F[:, 0]] = far
    sel = st.found & allowed_seed
    pan = spec.grid_to_panel(np.stack([ii[sel], jj[sel]], axis=1).astype(np.float64))
    Hm = Homography.from_estimate(pan, st.xy[sel])
    if isinstance(Hm, FailedEstimation):
        raise PatternNotFoundError(
            f"found the fiducial but only {int(sel.sum())} dots around it; the homography fails "
            f"({Hm.reason}); is the pattern in focus and fully lit around its centre?"
        )
    # saturation: most seed dots clipping
    seed_ord = sel & ~fidmask
    if np.isfinite(sat) and seed_ord.any():
        frac = float(np.mean(st.peak[seed_ord] >= sat - 0.5)) if pol == "bright" else 0.0
        if frac > 0.5:
            raise PatternNotFoundError(
                f"the dots are saturated: {frac:.0%} of the {int(seed_ord.sum())} dots around the "
                f"fiducial reach {sat:.0f} DN; reduce the exposure or the panel brightness"
            )
    block = allowed_seed & ~fidmask
    if block.any():
        # too dark: the dots around the fiducial (found or not) barely stand out of the noise
        pb = Hm(spec.grid_to_panel(np.stack([ii[block], jj[block]], axis=1).astype(np.float64)))
        r = _inspect(work, pb, np.full(len(pb), 0.3 * pitch_cam), half_search)
        snr = float(np.nanmedian(r["snr"]))
        if snr < 10.0:
            raise PatternNotFoundError(
                f"the dots are too dark: around the fiducial their peaks are only {snr:.1f}x the "
                f"noise (peak {float(np.nanmedian(r['peak'])):.0f} DN above the background, "
                f"noise {float(np.nanmedian(r['noise'])):.1f} DN); increase the exposure or the "
                f"panel brightness"
            )
    Jf = Hm.jacobian(spec.grid_to_panel(F.mean(axis=0)[None].astype(np.float64)))[0]
    orientation = math.degrees(math.atan2(Jf[1, 0], Jf[0, 0]))
    if orientation < -90:
        orientation += 360
    timings["seed"] = time.perf_counter() - t

    t = time.perf_counter()
    # the rejected dots of the seed stage are retried with the homography as the model
    for (i_, j_, _) in st.rejected:
        st.tried[j_, i_] = False
    st.rejected = []
    _grow(st, spec, measure, Hm if method == "guided" else affine_model,
          np.ones((rows, cols), bool), fidmask, max_rings=rows + cols + 4)
    timings["grow"] = time.perf_counter() - t

    if pol == "bright" and np.isfinite(sat):
        # a clipped dot (a brighter panel pixel, a stuck sub-pixel) has a flat top whose centroid
        # follows the clipping, not the dot; the rest of the capture is fine (checked above)
        clip = st.found & ~fidmask & (st.peak >= sat - 0.5)
        for j_, i_ in np.argwhere(clip):
            st.rejected.append((int(i_), int(j_), f"saturated: its peak reaches {sat:.0f} DN"))
        st.found &= ~clip
        st.xy[clip] = np.nan

    t = time.perf_counter()
    _check_beyond(spec, st, blobs, (H, W))
    timings["check"] = time.perf_counter() - t

    t = time.perf_counter()
    k_flat = np.flatnonzero(st.found.ravel())
    n = rows * cols
    if method == "guided":
        ord_area = float(np.nanmedian(np.where(fidmask, np.nan, st.area)))
        size = math.sqrt(max(ord_area, 1.0))  # ~ the dot's camera diameter at half maximum
        fscale = spec.fiducial_size / spec.dot_size
        if centroider == "weighted":
            sigma = float(np.clip(0.45 * size, 1.0, 0.12 * pitch_cam))
            centroider = WeightedCentroid(sigma)
        if isinstance(centroider, WeightedCentroid):
            cen = centroider
            # the enlarged dots need a proportionally wider weight
            fcen = WeightedCentroid(cen.sigma * fscale, n_iter=cen.n_iter)
            hw = half_window or int(math.ceil(3.5 * cen.sigma + 1))
            fhw = int(math.ceil(3.5 * cen.sigma * fscale + 1))
        else:
            cen = ThresholdCentroid(k) if centroider in (None, "threshold") else centroider
            fcen = cen
            hw = half_window or int(math.ceil(1.4 * size + 1))
            fhw = int(math.ceil(1.4 * size * fscale + 1))
        hw = int(min(hw, max(2, 0.45 * pitch_cam)))
        fhw = int(min(max(fhw, hw), max(2, 0.45 * pitch_cam)))
        xy0 = st.xy.reshape(-1, 2)[k_flat]
        fk = fidmask.ravel()[k_flat]
        meas = measure_dots(work, xy0[~fk], half_window=hw, method=cen)
        mf = measure_dots(work, xy0[fk], half_window=fhw, method=fcen) if fk.any() else None
        res_xy = np.full((len(k_flat), 2), np.nan)
        res_xy[~fk] = meas.xy
        fields = {}
        for name in ("flux", "area", "peak", "background"):
            v = np.full(n, np.nan) if name != "area" else np.zeros(n, np.int64)
            sub = np.zeros(len(k_flat), v.dtype)
            sub[~fk] = getattr(meas, name)
            if mf is not None:
                sub[fk] = getattr(mf, name)
            v[k_flat] = sub
            fields[name] = v
        code = np.full(n, 1, np.int8)
        subc = np.zeros(len(k_flat), np.int8)
        subc[~fk] = meas.code
        if mf is not None:
            res_xy[fk] = mf.xy
            subc[fk] = mf.code
        code[k_flat] = subc
        bad = subc != 0
        for kk in np.flatnonzero(bad):
            j_, i_ = divmod(int(k_flat[kk]), cols)
            if subc[kk] == 1:  # the centroid window leaves the image: not in view
                st.n_outside += 1
            else:
                st.rejected.append((i_, j_, f"centroid failed: {REASONS[int(subc[kk])]}"))
        res_xy[bad] = np.nan
        flat = np.full((n, 2), np.nan)
        flat[k_flat] = res_xy
        for k in _dim_dots(fields["flux"].reshape(rows, cols), np.isfinite(flat[:, 0]).reshape(rows, cols),
                           fidmask, st.rejected):
            flat[k] = np.nan
        ko = np.flatnonzero(np.isfinite(flat[:, 0]) & ~fidmask.ravel())
        if pol == "bright" and len(ko):
            for q in _spike_pull(work, flat[ko], fields["flux"][ko], hw, ko, cols, st.rejected):
                flat[q] = np.nan
        st.xy = flat.reshape(rows, cols, 2)
        st.found = np.isfinite(st.xy[..., 0])
        measurement = DotMeasurement(
            xy=flat, flux=fields["flux"], area=fields["area"], peak=fields["peak"],
            background=fields["background"], ok=st.found.ravel().copy(),
            code=np.where(st.found.ravel(), OK, np.where(code == OK, REJECTED, code)).astype(np.int8),
        )
    else:
        flat = st.xy.reshape(-1, 2).copy()
        flat[~st.found.ravel()] = np.nan
        measurement = DotMeasurement(
            xy=flat, flux=st.flux.ravel().copy(), area=np.nan_to_num(st.area.ravel()).astype(np.int64),
            peak=st.peak.ravel().copy(), background=np.full(n, blobs.background),
            ok=st.found.ravel().copy(), code=np.where(st.found.ravel(), OK, REJECTED).astype(np.int8),
        )
        st.xy = flat.reshape(rows, cols, 2)
    timings["centroid"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    warn = []
    if pitch_cam > 1.5 * prior_pitch:
        warn.append(
            f"the dots are {pitch_cam:.1f} camera px apart, so the spec's {cols}x{rows} grid would "
            f"span {pitch_cam * (cols - 1):.0f}x{pitch_cam * (rows - 1):.0f} px, more than the "
            f"{W}x{H} image: only part of the panel is in view, or the spec's pitch or panel size "
            f"is wrong"
        )
    stats = {
        "n_found": int(st.found.sum()),
        "n_expected": spec.n_dots,
        "n_rejected": len(st.rejected),
        "n_outside": st.n_outside,
        "n_blobs": n_blobs,
        "n_rings": st.n_rings,
        "pitch_cam": pitch_cam,
        "method": method,
        "fiducial": finfo,
        "warnings": warn,
        "timings": timings,
    }
    return GridDetection(
        camera_xy=st.xy,
        found=st.found,
        rejected=sorted(st.rejected, key=lambda r: (r[1], r[0])),
        H_cam_panel=Hm,
        orientation_deg=orientation,
        stats=stats,
        measurement=measurement,
        spec=spec,
    )


@numba.njit(cache=True, parallel=True)
def _spike_kernel(stack, off, flux, min_snr, min_rel):  # type: ignore[no-untyped-def]
    """Per window: the largest pull ``E r / flux`` of a spike (see :func:`_spike_pull`)."""
    n, w = stack.shape[0], stack.shape[1]
    pm = np.zeros(n)
    e_at = np.zeros(n)
    r_at = np.zeros(n)
    for d in numba.prange(n):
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


def _spike_pull(
    img: np.ndarray, xy: np.ndarray, flux: np.ndarray, half: int, k_flat: np.ndarray, cols: int,
    rejected: list, *, max_pull: float = 0.025, min_snr: float = 8.0, min_rel: float = 0.4,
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
    from .detect import window_stack

    stack, origin, inside = window_stack(img, xy, half)
    if stack.shape[1] < 5:
        return np.zeros(0, np.int64)
    off = np.ascontiguousarray(xy - origin, dtype=np.float64)  # the centre in window coordinates
    pm, e_at, r_at = _spike_kernel(stack, off, np.asarray(flux, np.float64), min_snr, min_rel)
    bad = np.flatnonzero(inside & np.isfinite(pm) & (pm > max_pull))
    for q in bad:
        j_, i_ = divmod(int(k_flat[q]), cols)
        rejected.append((i_, j_, f"a single-pixel spike of {e_at[q]:.0f} DN {r_at[q]:.1f} px "
                         f"from the centre pulls it by ~{pm[q]:.2f} px (hot pixel?)"))
    return k_flat[bad]


def _dim_dots(
    flux: np.ndarray, found: np.ndarray, fidmask: np.ndarray, rejected: list, *, n_sigma: float = 4.0
) -> np.ndarray:
    """Flat indices of ordinary dots much dimmer than their neighbours (sensor dust); appended to
    ``rejected``.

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
    Dust only darkens, so the test is one-sided.
    """
    ordinary = found & ~fidmask
    jj, ii = np.nonzero(ordinary)
    P = _pad(np.where(ordinary, flux, np.nan), np.nan)
    acc = np.zeros(len(jj))
    cnt = np.zeros(len(jj))
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = _gather(P, jj, ii, di, dj) + _gather(P, jj, ii, -di, -dj)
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
    lim = 1.0 - max(n_sigma * sig, 0.05)
    bad = np.flatnonzero(ok & (ratio < lim))
    cols = flux.shape[1]
    for q in bad:
        rejected.append((int(ii[q]), int(jj[q]),
                         f"flux {_ratio_text(float(ratio[q]))} its neighbours' (dust on the sensor?)"))
    out = list((jj[bad] * cols + ii[bad]).astype(np.int64))
    # the enlarged dots, against each other (they sit within a few pitches: no gradient to speak of)
    fj, fi = np.nonzero(found & fidmask)
    if len(fj) >= 3:
        ff = flux[fj, fi]
        for q in range(len(fj)):
            ref = float(np.median(np.delete(ff, q)))
            if ref > 0 and ff[q] / ref < 0.95:
                rejected.append((int(fi[q]), int(fj[q]), f"fiducial flux {_ratio_text(ff[q] / ref)} the "
                                 f"other fiducials' (dust on the sensor?)"))
                out.append(int(fj[q] * cols + fi[q]))
    return np.array(out, dtype=np.int64)


def _check_beyond(spec: DotGridSpec, st: _State, blobs: Blobs, shape: tuple[int, int]) -> None:
    """Raise if the spec does not match the pattern shown.

    Two symptoms: the pattern's dots continue one step past the spec's outer rows/columns, or
    the found grid ends inside the image with the spec's dots beyond it missing (an outer ring of
    "no dot" rejections; a missing dot inside the grid has found neighbours all round).
    """
    nodot = [(i, j) for i, j, r in st.rejected if r.startswith("no dot")]
    if len(nodot) >= 10:
        Fp = _pad(st.found, False)
        nb = np.zeros(st.found.shape, np.int64)
        for di, dj in _DIRS8:
            nb += _shift(Fp, di, dj)
        ij = np.array(nodot)
        outer = int((nb[ij[:, 1], ij[:, 0]] <= 3).sum())
        boundary = int((st.found & (nb < 8)).sum())
        if outer >= 10 and outer >= 0.3 * boundary:
            raise PatternNotFoundError(
                f"the pattern does not match the spec: the spec's {spec.cols}x{spec.rows} grid "
                f"continues where the image shows no dots ({outer} dots beyond the {int(st.found.sum())} "
                f"found, inside the image); check cols, rows, pitch and panel size of the spec (it "
                f"must be the spec the pattern was rendered from)"
            )
    H, W = shape
    xy, found = st.xy, st.found
    preds, pitches = [], []
    for axis, sign in ((1, -1), (1, 1), (0, -1), (0, 1)):
        # axis 1 = columns (i), 0 = rows (j); outer line and the one inside it
        if axis == 1:
            o = 0 if sign < 0 else spec.cols - 1
            a, b = xy[:, o], xy[:, o - sign]
            fa, fb = found[:, o], found[:, o - sign]
        else:
            o = 0 if sign < 0 else spec.rows - 1
            a, b = xy[o], xy[o - sign]
            fa, fb = found[o], found[o - sign]
        m = fa & fb
        if m.any():
            preds.append(2 * a[m] - b[m])
            pitches.append(np.hypot(*(a[m] - b[m]).T))
    if not preds:
        return
    p = np.concatenate(preds)
    pt = np.concatenate(pitches)
    inside = (p[:, 0] > 3) & (p[:, 1] > 3) & (p[:, 0] < W - 4) & (p[:, 1] < H - 4)
    if inside.sum() < 5:
        return
    d, _ = cKDTree(blobs.xy).query(p[inside])
    hit = d < 0.25 * pt[inside]
    if hit.mean() > 0.5:
        raise PatternNotFoundError(
            f"the pattern does not match the spec: dots continue beyond the spec's "
            f"{spec.cols}x{spec.rows} grid at {int(hit.sum())} of {int(inside.sum())} places one "
            f"step outside its outer rows and columns; check cols, rows and the fiducial position "
            f"of the spec (it must be the spec the pattern was rendered from)"
        )
