"""Identification: which blobs are the spec's enlarged fiducial dots, and so every dot's lattice index.

Display patterns (:func:`identify_fiducials`): an affine grid-index → camera map fitted to every
ordered triple of bright candidates must predict the other fiducials onto candidates and land
ordinary blobs on the lattice around them; the L of 3 + 1 fixes 0° against 180°. Printed targets
(:func:`match_printed_fiducials`): every 4-subset and cyclic assignment of large blobs gives a
homography, scored by the lattice dots it predicts between the fiducials.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InvalidInputError, PatternNotFoundError
from ..mapping import Homography
from ..pattern import DotGridSpec
from .blobs import Blobs

__all__ = ["apply_affine", "fit_affine", "identify_fiducials", "local_dot_area",
           "match_printed_fiducials"]


# ----------------------------------------------------------------------------------- affine maps
def _affine_from_3(g: np.ndarray, c: np.ndarray) -> np.ndarray | None:
    """2×3 affine A with c = A @ [g, 1] for 3 grid points g (3, 2) and camera points c (3, 2)."""
    G = np.column_stack([g, np.ones(3)])
    if abs(np.linalg.det(G)) < 1e-9:
        return None
    return np.linalg.solve(G, c).T


def apply_affine(A: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Camera (x, y) ``(N, 2)`` of grid indices ``g`` ``(N, 2)`` under the 2×3 affine ``A``."""
    g = np.asarray(g, dtype=np.float64)
    return g @ A[:, :2].T + A[:, 2]


def fit_affine(g: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Least-squares 2×3 affine with ``c ≈ A @ [g, 1]``."""
    G = np.column_stack([g, np.ones(len(g))])
    sol, *_ = np.linalg.lstsq(G, c, rcond=None)
    return sol.T


def _angle(A: np.ndarray) -> float:
    return math.degrees(math.atan2(A[1, 0], A[0, 0]))


# ------------------------------------------------------------------------------ display patterns
def identify_fiducials(
    spec: DotGridSpec, blobs: Blobs, *, max_candidates: int = 12
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Match the spec's fiducials to blobs of a display capture.

    Returns ``(A, blob_of, info)``: the affine grid index → camera (2, 3), the index into
    ``blobs`` of each spec fiducial, and candidate counts. Raises
    :class:`~panelrectify.errors.PatternNotFoundError` when no arrangement (or, for an
    unambiguous fiducial, more than one in opposite orientations) fits.
    """
    fid_ij = np.asarray(spec.fiducials, dtype=np.float64)
    cand, info = _candidates(spec, blobs, max_candidates)
    tri = _spread_triple(fid_ij)
    others = [k for k in range(len(fid_ij)) if k not in tri]
    cxy = blobs.xy[cand]
    tree_all = cKDTree(blobs.xy)
    ordinary = np.ones(len(blobs.xy), bool)
    ordinary[cand] = False
    # the lattice positions around the fiducials, where ordinary dots must sit
    ring = {(int(i + di), int(j + dj)) for i, j in fid_ij for di in (-1, 0, 1) for dj in (-1, 0, 1)}
    ring -= {(int(i), int(j)) for i, j in fid_ij}
    ring_ij = np.array(sorted(ring), dtype=np.float64)
    sols = []
    for perm in itertools.permutations(range(len(cand)), 3):
        sol = _try_triple(fid_ij, tri, others, cand, cxy, perm, blobs.flux, ring_ij, tree_all,
                          ordinary)
        if sol is not None:
            sols.append(sol)
    if not sols:
        ratio = info["expected_ratio"]
        raise PatternNotFoundError(
            f"fiducial not found: {len(cand)} enlarged blobs (flux >= {math.sqrt(ratio):.1f}x the "
            f"median) were found at {np.round(cxy).astype(int).tolist()}, but no {len(fid_ij)} of "
            f"them form the spec's fiducial {list(spec.fiducials)} (column, row) with dots of the "
            f"lattice around it; does the spec match the pattern shown?"
        )
    A, assign = _choose(sols, spec, cxy, info)
    info["n_solutions"] = len(sols)
    return A, np.array(assign), info


def _candidates(spec: DotGridSpec, blobs: Blobs,
                max_candidates: int) -> tuple[np.ndarray, dict[str, Any]]:
    """Blobs bright and large enough to be fiducials (brightest first), and counts."""
    ratio = (spec.fiducial_size / spec.dot_size) ** 2
    fr = blobs.flux / float(np.median(blobs.flux))
    ar = blobs.area / float(np.median(blobs.area))
    cand = np.flatnonzero((fr >= math.sqrt(ratio)) & (ar >= min(2.0, math.sqrt(ratio))))
    cand = cand[np.argsort(-fr[cand])][:max_candidates]
    info = {
        "n_candidates": int(len(cand)),
        "largest_flux_ratio": float(fr.max()) if len(fr) else 0.0,
        "expected_ratio": ratio,
    }
    n_fid = len(spec.fiducials)
    if len(cand) < n_fid:
        raise PatternNotFoundError(
            f"fiducial not found: the spec has {n_fid} enlarged dots (about {ratio:.0f}x a dot's "
            f"flux) but only {len(cand)} of the {len(blobs.xy)} blobs are at least "
            f"{math.sqrt(ratio):.1f}x the median blob flux (largest ratio "
            f"{info['largest_flux_ratio']:.1f}); is the fiducial in view and does the spec match "
            f"the pattern shown?"
        )
    return cand, info


def _spread_triple(fid_ij: np.ndarray) -> list[int]:
    """A non-collinear triple of the spec's fiducials, as spread as possible."""
    best, tri = -1.0, None
    for t in itertools.combinations(range(len(fid_ij)), 3):
        u, v = fid_ij[t[1]] - fid_ij[t[0]], fid_ij[t[2]] - fid_ij[t[0]]
        a = abs(u[0] * v[1] - u[1] * v[0])
        if a > best + 1e-9:
            best, tri = a, t
    if tri is None or best <= 0:
        raise InvalidInputError("the spec's fiducials are collinear; they cannot fix the grid's pose")
    return list(tri)


def _try_triple(fid_ij: np.ndarray, tri: list[int], others: list[int], cand: np.ndarray,
                cxy: np.ndarray, perm: tuple[int, ...], flux: np.ndarray, ring_ij: np.ndarray,
                tree_all: cKDTree, ordinary: np.ndarray) -> tuple | None:
    """The solution tuple (sort key, A, assignment) of candidates ``perm`` as the triple, or None."""
    A = _affine_from_3(fid_ij[tri], cxy[list(perm)])
    if A is None:
        return None
    lin = A[:, :2]
    det = np.linalg.det(lin)
    ei, ej = np.linalg.norm(lin[:, 0]), np.linalg.norm(lin[:, 1])
    if det <= 0 or not (0.5 < ei / ej < 2.0):
        return None
    if abs(lin[:, 0] @ lin[:, 1]) / (ei * ej) > 0.5:
        return None
    step = math.sqrt(det)
    assign = [0] * len(fid_ij)
    for k, p in zip(tri, perm):
        assign[k] = int(cand[p])
    err = 0.0
    for k in others:
        d = np.linalg.norm(cxy - apply_affine(A, fid_ij[k]), axis=1)
        m = int(np.argmin(d))
        if d[m] > 0.25 * step or cand[m] in assign:
            return None
        assign[k] = int(cand[m])
        err += d[m] ** 2
    # the enlarged dots are alike: a faint blob standing in for one is a wrong match
    fl = flux[np.array(assign)]
    alike = float(fl.min() / fl.max()) if fl.max() > 0 else 0.0
    if alike < 0.35:
        return None
    # ordinary dots must sit on the lattice around the fiducials
    d, nn = tree_all.query(apply_affine(A, ring_ij))
    hit = (d < 0.25 * step) & ordinary[nn]
    if hit.mean() < 0.5:
        return None
    ang = math.degrees(math.atan2(lin[1, 0], lin[0, 0]))
    return (-round(float(hit.mean()), 1), -round(alike, 1), err, abs(((ang + 180) % 360) - 180), A,
            assign)


def _choose(sols: list[tuple], spec: DotGridSpec, cxy: np.ndarray,
            info: dict[str, Any]) -> tuple[np.ndarray, list[int]]:
    """The best solution; for an unambiguous fiducial, none as good in an opposite orientation."""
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
    return sols[0][4], sols[0][5]


# ------------------------------------------------------------------------------ printed targets
def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def local_dot_area(blobs: Blobs, tree: cKDTree, k: int = 9) -> np.ndarray:
    """Median area of each blob's ``k - 1`` nearest neighbours."""
    kk = min(k, len(blobs))
    _, nn = tree.query(blobs.xy, k=kk)
    return np.median(blobs.area[nn[:, 1:]], axis=1)


def match_printed_fiducials(
    blobs: Blobs, tree: cKDTree, spec: DotGridSpec, rel: np.ndarray,
    ratio: tuple[float, float] | None,
) -> dict[str, Any]:
    """The homography target grid index → camera that the fiducials of a printed target fix.

    ``rel`` is each blob's area over its neighbours' (:func:`local_dot_area`); ``ratio`` the
    accepted range of it for a fiducial (default ``(0.5 r, 2 r)``, ``r`` the spec's area ratio).
    Returns ``H``, ``combo`` (blob indices), ``img_pts`` and ``fs`` (matched camera and grid
    points), ``angle``, ``score``, ``n_inside``, ``runner_up``, ``n_close``. Raises
    :class:`~panelrectify.errors.PatternNotFoundError` when no arrangement is supported by at
    least half the lattice dots between the fiducials.
    """
    r = (spec.fiducial_size / spec.dot_size) ** 2
    lo, hi = ratio if ratio is not None else (0.5 * r, 2.0 * r)
    cand = np.flatnonzero((rel >= lo) & (rel <= hi))
    nf = len(spec.fiducials)
    if len(cand) < nf:
        raise PatternNotFoundError(
            f"the spec has {nf} enlarged fiducial dots, but only {len(cand)} blobs are "
            f"{lo:.1f}-{hi:.1f}x the area of their neighbours (of {len(blobs)} blobs); are all "
            f"fiducials in view?"
        )
    if len(cand) > 8:
        cand = cand[np.argsort(-np.abs(np.log(rel[cand] / r)))][-8:]
    hyps = _printed_hypotheses(blobs, tree, spec, cand)
    best = None
    if hyps:
        top = max(h["score"] for h in hyps)
        # near-ties (a symmetric fiducial gives two equal readings): the nearest upright wins
        close = [h for h in hyps if h["score"] >= top - max(1, 0.03 * h["n_inside"])]
        best = dict(min(close, key=lambda h: abs(h["angle"])))
        best["runner_up"] = max([g["score"] for g in hyps
                                 if g["score"] < top - max(1, 0.03 * g["n_inside"])], default=0)
        best["n_close"] = len(close)
    if best is None or best["score"] < 0.5 * best["n_inside"]:
        got = 0 if best is None else best["score"]
        raise PatternNotFoundError(
            f"no arrangement of the {len(cand)} fiducial-sized blobs matches the spec's "
            f"fiducials: the best has {got} lattice dots where about "
            f"{0 if best is None else best['n_inside']} are expected; is the whole fiducial in view?"
        )
    return best


def _printed_hypotheses(blobs: Blobs, tree: cKDTree, spec: DotGridSpec,
                        cand: np.ndarray) -> list[dict[str, Any]]:
    """Every 4-subset of candidates in every cyclic assignment of the same handedness, scored."""
    nf = len(spec.fiducials)
    fid_ij = np.array(spec.fiducials, dtype=np.float64)
    lattice_ij = np.argwhere(np.ones((spec.rows, spec.cols), bool))[:, ::-1].astype(np.float64)
    # order the spec's fiducials around their centre, then every cyclic assignment of
    # image blobs with the same handedness (a camera does not mirror the target)
    order_spec = np.argsort(np.arctan2(*(fid_ij - fid_ij.mean(0)).T[::-1]))
    fs = fid_ij[order_spec]
    # score: support inside the fiducials' bounding rectangle (the homography is trusted there)
    inside = ((lattice_ij[:, 0] >= fs[:, 0].min()) & (lattice_ij[:, 0] <= fs[:, 0].max())
              & (lattice_ij[:, 1] >= fs[:, 1].min()) & (lattice_ij[:, 1] <= fs[:, 1].max()))
    hyps = []
    for combo in itertools.combinations(cand, nf):
        pts = blobs.xy[list(combo)]
        ps = pts[np.argsort(np.arctan2(*(pts - pts.mean(0)).T[::-1]))]
        if np.sign(_signed_area(ps)) != np.sign(_signed_area(fs)):
            continue
        for shift in range(nf):
            img_pts = np.roll(ps, shift, axis=0)
            H = Homography.from_estimate(fs, img_pts)
            if not H:
                continue
            if nf > 4 and H.residuals(fs, img_pts).max() > 0.1 * np.sqrt(abs(np.linalg.det(
                    H.jacobian(fs.mean(0, keepdims=True))[0]))):
                continue
            pitch = np.sqrt(np.abs(np.linalg.det(H.jacobian(lattice_ij))))
            d, _ = tree.query(H(lattice_ij), k=1)
            ok = np.isfinite(d) & (d < 0.25 * pitch)
            c = H(fs.mean(0, keepdims=True) + [[0.0, 0.0], [1.0, 0.0]])
            hyps.append({"score": int((ok & inside).sum()), "H": H, "combo": combo,
                         "img_pts": img_pts, "fs": fs,
                         "angle": math.degrees(math.atan2(c[1, 1] - c[0, 1], c[1, 0] - c[0, 0])),
                         "n_inside": int(inside.sum())})
    return hyps
