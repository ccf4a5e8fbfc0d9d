"""The lattice: predicting dots from indexed neighbours and growing the indexed grid outwards.

Display patterns (:func:`grow_rings`): ring after ring, each unvisited dot next to a found one is
predicted from its measured neighbours (extrapolation along rows, columns, diagonals and
parallelogram completion; a model's step where none applies) and accepted by a measure callback.
Printed targets (:func:`grow_by_fits`, :func:`verify`): each position is predicted by a homography
of the indexed dots around it and takes the nearest blob; dots their neighbours contradict are
dropped. Both index dot ``(i, j)`` at ``[j, i]`` of ``(rows, cols)`` arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..errors import PatternNotFoundError
from ..mapping import Homography
from ..pattern import DotGridSpec
from ..records import RejectedDot
from .blobs import Blobs

__all__ = [
    "DIRS8",
    "GrowthState",
    "IndexedLattice",
    "check_spec_extent",
    "gather",
    "grow_by_fits",
    "grow_rings",
    "local_fit",
    "median_pitch",
    "neighbour_mean",
    "padded",
    "predict",
    "step_orientation_deg",
    "seed_lattice",
    "shifted",
    "verify",
]

#: the 8 lattice directions (di, dj)
DIRS8 = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)]


def shifted(a: np.ndarray, di: int, dj: int, width: int = 2) -> np.ndarray:
    """a[j - dj, i - di] for every (j, i), from an array padded by ``width`` (NaN/False outside)."""
    rows, cols = a.shape[0] - 2 * width, a.shape[1] - 2 * width
    return a[width - dj : width - dj + rows, width - di : width - di + cols]


def padded(a: np.ndarray, fill: Any, width: int = 2) -> np.ndarray:
    """``a`` with ``width`` rows/columns of ``fill`` around its first two axes (np.pad is slow)."""
    out = np.full((a.shape[0] + 2 * width, a.shape[1] + 2 * width) + a.shape[2:], fill,
                  dtype=a.dtype)
    out[width:-width, width:-width] = a
    return out


def gather(grid: np.ndarray, jj: np.ndarray, ii: np.ndarray, di: int, dj: int) -> np.ndarray:
    """Values at dots ``(i - di, j - dj)`` from an array padded by 2 (NaN outside)."""
    return grid[jj + 2 - dj, ii + 2 - di]


def predict(
    xy: np.ndarray, found: np.ndarray, jj: np.ndarray, ii: np.ndarray, model_xy: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Predict camera (x, y) of the dots ``(ii, jj)`` from their found neighbours.

    Linear extrapolation ``2 x[p-d] - x[p-2d]`` along 8 directions and parallelogram completion
    ``x[p-a] + x[p-b] - x[p-a-b]``, averaged; where none applies, a neighbour plus the model's
    step. Returns ``(pred (n, 2), local pitch (n,))``; NaN where no neighbour is found.
    """
    grid = padded(np.where(found[..., None], xy, np.nan), np.nan)
    n = len(jj)
    acc = np.zeros((n, 2))
    cnt = np.zeros(n)
    nb = {d: gather(grid, jj, ii, *d) for d in DIRS8}
    for di, dj in DIRS8:
        e = 2 * nb[(di, dj)] - gather(grid, jj, ii, 2 * di, 2 * dj)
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
        model_p = padded(model_xy, np.nan)
        m0 = model_p[jj + 2, ii + 2]
        facc = np.zeros((n, 2))
        fcnt = np.zeros(n)
        for di, dj in DIRS8:
            e = nb[(di, dj)] + m0 - gather(model_p, jj, ii, di, dj)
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


def neighbour_mean(v: np.ndarray, valid: np.ndarray, jj: np.ndarray, ii: np.ndarray) -> np.ndarray:
    """Mean of ``v`` over the valid 8-neighbours of the dots ``(ii, jj)``; NaN where none."""
    grid = padded(np.where(valid, v, np.nan), np.nan)
    acc = np.zeros(len(jj))
    cnt = np.zeros(len(jj))
    for di, dj in DIRS8:
        a = gather(grid, jj, ii, di, dj)
        ok = np.isfinite(a)
        acc[ok] += a[ok]
        cnt[ok] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, acc / cnt, np.nan)


@dataclass
class GrowthState:
    """The grid as growth leaves it: per-dot (rows, cols) arrays and the rejected dots."""

    xy: np.ndarray
    found: np.ndarray
    tried: np.ndarray
    flux: np.ndarray
    area: np.ndarray
    peak: np.ndarray
    rejected: list[RejectedDot]
    n_outside: int = 0
    n_rings: int = 0

    @classmethod
    def empty(cls, rows: int, cols: int) -> "GrowthState":
        """Nothing found yet: NaN positions, fluxes, areas and peaks."""
        nan = np.full((rows, cols), np.nan)
        return cls(xy=np.full((rows, cols, 2), np.nan), found=np.zeros((rows, cols), bool),
                   tried=np.zeros((rows, cols), bool), flux=nan.copy(), area=nan.copy(),
                   peak=nan.copy(), rejected=[])


def grow_rings(
    st: GrowthState,
    spec: DotGridSpec,
    measure: Callable[..., tuple[Any, ...]],
    model: Callable[[np.ndarray], np.ndarray] | None,
    allowed: np.ndarray,
    fidmask: np.ndarray,
    *,
    max_rings: int,
) -> None:
    """Breadth-first growth over the lattice of ``allowed`` dots, at most ``max_rings`` rings.

    ``measure(pred (n, 2), pitch (n,), ref_flux, ref_area, idx (n, 2)) -> (accept (n,),
    xy (n, 2), flux, area, peak, reasons, outside (n,))`` judges the windows at the predictions
    (:mod:`.acceptance`); ``model`` (panel (x, y) → camera) supplies a step where no neighbour
    line or parallelogram predicts. Updates ``st``; rejected dots get a
    :class:`~panelrectify.records.RejectedDot` at their prediction.
    """
    ij = spec.dot_indices().reshape(spec.rows, spec.cols, 2)
    model_xy = None
    if model is not None:
        model_xy = model(spec.dot_centers()).reshape(spec.rows, spec.cols, 2)
    for _ in range(max_rings):
        found_p = padded(st.found, False)
        near = np.zeros_like(st.found)
        for di, dj in DIRS8:
            near |= shifted(found_p, di, dj)
        frontier = near & ~st.tried & allowed
        if not frontier.any():
            break
        st.n_rings += 1
        jj, ii = np.nonzero(frontier)
        p, pitch = predict(st.xy, st.found, jj, ii, model_xy)
        okp = np.isfinite(p).all(axis=1)
        st.tried[jj, ii] = True
        jj, ii, p, pitch = jj[okp], ii[okp], p[okp], pitch[okp]
        if not len(jj):
            continue
        ordinary = ~fidmask
        ref_flux = neighbour_mean(st.flux, st.found & ordinary, jj, ii)
        ref_area = neighbour_mean(st.area, st.found & ordinary, jj, ii)
        fid_here = fidmask[jj, ii]
        rf = ref_flux * np.where(fid_here, (spec.fiducial_size / spec.dot_size) ** 2, 1.0)
        ra = ref_area * np.where(fid_here, (spec.fiducial_size / spec.dot_size) ** 2, 1.0)
        acc, mxy, fl, ar, pk, reasons, outside = measure(p, pitch, rf, ra, ij[jj, ii])
        st.n_outside += int(outside.sum())
        st.xy[jj[acc], ii[acc]] = mxy[acc]
        st.found[jj[acc], ii[acc]] = True
        st.flux[jj[acc], ii[acc]] = fl[acc]
        st.area[jj[acc], ii[acc]] = ar[acc]
        st.peak[jj[acc], ii[acc]] = pk[acc]
        for k in np.flatnonzero(~acc & ~outside):
            code, text = reasons[k]
            st.rejected.append(RejectedDot(int(ii[k]), int(jj[k]), float(p[k, 0]), float(p[k, 1]),
                                           text, code=code))


def check_spec_extent(spec: DotGridSpec, st: GrowthState, blobs: Blobs, shape: tuple[int, int]) -> None:
    """Raise if the spec does not match the pattern shown.

    Two symptoms: the pattern's dots continue one step past the spec's outer rows/columns, or
    the found grid ends inside the image with the spec's dots beyond it missing (an outer ring of
    "no dot" rejections; a missing dot inside the grid has found neighbours all round).
    """
    nodot = [(r.i, r.j) for r in st.rejected if r.reason.startswith("no dot")]
    if len(nodot) >= 10:
        found_p = padded(st.found, False)
        nb = np.zeros(st.found.shape, np.int64)
        for di, dj in DIRS8:
            nb += shifted(found_p, di, dj)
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

@dataclass
class IndexedLattice:
    """Indexed lattice positions: ``blob[j, i]`` is the blob at lattice (i, j), -1 if none."""

    shape: tuple[int, int]  # (rows, cols) of the index array
    blob: np.ndarray = field(init=False)  # (rows, cols) int, -1 where empty

    def __post_init__(self) -> None:
        self.blob = np.full(self.shape, -1, dtype=np.int64)

    def assigned(self) -> np.ndarray:
        return self.blob >= 0


def local_fit(lat: IndexedLattice, xy: np.ndarray, j: int, i: int, *, exclude_self: bool,
               radii: tuple[int, ...] = (2, 3, 4)) -> tuple[np.ndarray, float, float] | None:
    """Predict lattice position (i, j) from indexed neighbours: (xy, pitch_min, pitch_mean)."""
    rows, cols = lat.shape
    for r in radii:
        ja, jb, ia, ib = max(j - r, 0), min(j + r + 1, rows), max(i - r, 0), min(i + r + 1, cols)
        b = lat.blob[ja:jb, ia:ib]
        jj, ii = np.nonzero(b >= 0)
        bb = b[jj, ii]
        if exclude_self:
            s = ~((jj + ja == j) & (ii + ia == i))
            jj, ii, bb = jj[s], ii[s], bb[s]
        if len(bb) < 5:
            continue
        src = np.stack([ii + ia - i, jj + ja - j], axis=1).astype(np.float64)
        # need both lattice directions spanned
        if np.ptp(src[:, 0]) < 1 or np.ptp(src[:, 1]) < 1:
            continue
        if len(bb) < 8 or min(np.ptp(src[:, 0]), np.ptp(src[:, 1])) < 2:
            # too few or too thin for a homography: affine
            A = np.c_[src, np.ones(len(src))]
            coef, *_ = np.linalg.lstsq(A, xy[bb], rcond=None)
            if np.linalg.matrix_rank(A) < 3:
                continue
            J = coef[:2].T
            p = coef[2]
        else:
            H = Homography.from_estimate(src, xy[bb])
            if not H:
                continue
            p = H(np.zeros((1, 2)))[0]
            J = H.jacobian(np.zeros((1, 2)))[0]
        sv = np.linalg.svd(J, compute_uv=False)
        if not np.isfinite(p).all() or sv[1] <= 0:
            continue
        return p, float(sv[1]), float(np.sqrt(abs(np.linalg.det(J))))
    return None


def grow_by_fits(lat: IndexedLattice, blobs: Blobs, tree, unit_area: np.ndarray, expect: np.ndarray, *,
          match_tol: float, area_tol: float, max_passes: int = 200) -> None:
    """Grow the lattice in passes until nothing more is found (modifies ``lat``).

    ``unit_area`` is each blob's area divided by the area factor expected at its lattice position
    (``expect``: (rows, cols) factor, e.g. 4 at a fiducial, 1 elsewhere) once assigned.
    """
    import scipy.ndimage as ndi

    xy = blobs.xy
    used = np.zeros(len(blobs), dtype=bool)
    used[lat.blob[lat.blob >= 0]] = True
    tried: dict[tuple[int, int], int] = {}
    for _ in range(max_passes):
        a = lat.assigned()
        near = ndi.binary_dilation(a, structure=np.ones((3, 3), bool)) & ~a
        cand = np.argwhere(near)
        claims: dict[int, list[tuple[int, int]]] = {}
        n_assigned = int(a.sum())
        for j, i in cand:
            key = (int(j), int(i))
            if tried.get(key) == n_assigned:
                continue  # nothing changed since the last failed attempt
            tried[key] = n_assigned
            fit = local_fit(lat, xy, j, i, exclude_self=False)
            if fit is None:
                continue
            p, pmin, _ = fit
            d, k = tree.query(p, k=1)
            if not np.isfinite(d) or d > match_tol * pmin or used[k]:
                continue
            # area consistent with the neighbours (in units of a plain dot)
            ja, jb, ia, ib = max(j - 2, 0), j + 3, max(i - 2, 0), i + 3
            nb = lat.blob[ja:jb, ia:ib]
            nb = nb[nb >= 0]
            ref = float(np.median(unit_area[nb]))
            ratio = blobs.area[k] / expect[j, i] / ref
            if not (1 / area_tol <= ratio <= area_tol):
                continue
            claims.setdefault(int(k), []).append(key)
        added = 0
        for k, keys in claims.items():
            if len(keys) != 1:
                continue
            j, i = keys[0]
            lat.blob[j, i] = k
            used[k] = True
            unit_area[k] = blobs.area[k] / expect[j, i]
            added += 1
        if not added:
            break


def verify(lat: IndexedLattice, xy: np.ndarray, *, tol: float) -> list[RejectedDot]:
    """Drop dots that their neighbours (without them) predict more than ``tol`` pitch away.

    Modifies ``lat``; returns the dropped dots (index in ``lat``, camera position, reason).
    """
    dropped: list[RejectedDot] = []
    for _ in range(3):
        bad = []
        for j, i in np.argwhere(lat.assigned()):
            fit = local_fit(lat, xy, j, i, exclude_self=True)
            if fit is None:
                continue  # isolated: kept (it was accepted from a prediction)
            p, pmin, _ = fit
            off = float(np.hypot(*(xy[lat.blob[j, i]] - p)))
            if off > tol * pmin:
                bad.append((j, i, off, pmin))
        if not bad:
            break
        for j, i, off, pmin in bad:
            x, y = xy[lat.blob[j, i]]
            dropped.append(RejectedDot(int(i), int(j), float(x), float(y),
                                       f"its neighbours predict it {off:.2f} px away, more than "
                                       f"{tol:g} of the local pitch ({pmin:.1f} px)", code="off-lattice"))
            lat.blob[j, i] = -1
    return dropped


def step_orientation_deg(lat_blob: np.ndarray, xy: np.ndarray) -> float:
    """Angle of the median +i step between horizontally adjacent found dots."""
    a = lat_blob >= 0
    both = a[:, 1:] & a[:, :-1]
    jj, ii = np.nonzero(both)
    if not len(jj):
        return float("nan")
    d = xy[lat_blob[jj, ii + 1]] - xy[lat_blob[jj, ii]]
    return float(np.degrees(np.arctan2(np.median(d[:, 1]), np.median(d[:, 0]))))


def median_pitch(lat_blob: np.ndarray, xy: np.ndarray) -> float:
    a = lat_blob >= 0
    steps = []
    for sl_a, sl_b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                       ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        both = a[sl_a] & a[sl_b]
        ba, bb = lat_blob[sl_a][both], lat_blob[sl_b][both]
        steps.append(np.hypot(*(xy[ba] - xy[bb]).T))
    s = np.concatenate(steps)
    return float(np.median(s)) if len(s) else float("nan")


def seed_lattice(blobs: Blobs, tree, s: int, size: int, c0: int, *,
                  area_tol: float) -> IndexedLattice | None:
    """A 3 × 3 start from blob ``s`` and its nearest neighbours of similar area."""
    xy = blobs.xy
    k = min(9, len(blobs))
    d, nn = tree.query(xy[s], k=k)
    nn, d = nn[1:], d[1:]
    ok = (blobs.area[nn] / blobs.area[s] < area_tol) & (blobs.area[s] / blobs.area[nn] < area_tol)
    nn, d = nn[ok], d[ok]
    if len(nn) < 4:
        return None
    v1 = xy[nn[0]] - xy[s]
    v2 = None
    for m in nn[1:]:
        v = xy[m] - xy[s]
        c = abs(np.dot(v, v1)) / (np.linalg.norm(v) * np.linalg.norm(v1))
        if c < 0.5 and np.linalg.norm(v) < 1.6 * np.linalg.norm(v1):
            v2 = v
            break
    if v2 is None:
        return None
    if v1[0] * v2[1] - v1[1] * v2[0] < 0:  # same handedness as (i right, j down)
        v2 = -v2
    lat = IndexedLattice((size, size))
    lat.blob[c0, c0] = s
    used = {s}
    tol = 0.3 * min(np.linalg.norm(v1), np.linalg.norm(v2))
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if not (di or dj):
                continue
            p = xy[s] + di * v1 + dj * v2
            dd, m = tree.query(p)
            if dd < tol and int(m) not in used:
                lat.blob[c0 + dj, c0 + di] = int(m)
                used.add(int(m))
    if lat.assigned().sum() < 6:
        return None
    return lat
