"""What is specific to photographed *printed* dot targets (dark dots on paper): :func:`detect_printed_grid`.

With fiducials (e.g. :func:`~.targets.ucl_photographed_spec`) the enlarged dots anchor the indices and
partial views are fine; without (e.g. :func:`~.targets.boofcv_circle_regular_spec`) the whole grid must be
in view and is indexed from its corner. Blobs come from :func:`~.blobs.find_dark_blobs`, the
lattice grows by local homographies (:mod:`.lattice`). The method and what it finds on real
photographs: ``docs/detection.md`` and ``docs/realdata.md``.

>>> import numpy as np
>>> from panelrectify.detection.targets import boofcv_circle_regular_spec
>>> spec = boofcv_circle_regular_spec()
>>> spec.rows, spec.cols, spec.unit, spec.polarity
(8, 10, 'cm', 'dark')
>>> yy, xx = np.mgrid[0:300, 0:400]
>>> img = np.full((300, 400), 220, np.uint8)
>>> for j in range(8):
...     for i in range(10):
...         img[(xx - 40.3 - 35 * i) ** 2 + (yy - 30.6 - 35 * j) ** 2 < 100] = 30
>>> det = detect_printed_grid(img, spec)
>>> det.n_found, np.round(det.camera_xy[0, 0], 1).tolist(), np.round(det.camera_xy[7, 9], 1).tolist()
(80, [40.3, 30.6], [355.3, 275.6])
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InvalidInputError, PatternNotFoundError
from ..mapping import Homography
from ..pattern import DotGridSpec, check_spec
from .blobs import Blobs, find_dark_blobs, refine_dark_centres, to_grey
from .fiducial import local_dot_area, match_printed_fiducials
from .lattice import (
    IndexedLattice,
    grow_by_fits,
    median_pitch,
    seed_lattice,
    step_orientation_deg,
    verify,
)
from .pipeline import timed
from .result import GridDetection, normalise_orientation

__all__ = ["detect_printed_grid"]


def detect_printed_grid(
    image: np.ndarray,
    spec: DotGridSpec,
    *,
    background_size: int | None = None,
    threshold: float = 0.72,
    min_area: float = 8.0,
    match_tol: float = 0.3,
    verify_tol: float = 0.15,
    area_tol: float = 2.0,
    fiducial_area_ratio: tuple[float, float] | None = None,
    refine: bool = True,
) -> GridDetection:
    """Find and index the dots of a printed dark-dot target.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
        Grey or RGB photograph (uint8, uint16 or float). Not modified.
    spec : DotGridSpec
        The target, ``polarity="dark"``. With ``fiducials`` the enlarged dots anchor the indices
        (partial views allowed); without, the whole ``rows × cols`` grid must be in view.
    background_size : int, optional
        Closing size for the background (px); default ``max(H, W) / 8``; must exceed the largest
        dot's diameter in the image.
    threshold : float
        Dark where ``grey / background < threshold``.
    min_area : float
        Smallest blob (px).
    match_tol : float
        Accept the nearest blob within this fraction of the local pitch of a prediction.
    verify_tol : float
        Drop a dot whose neighbours predict it more than this fraction of the pitch away (listed
        in ``rejected``).
    area_tol : float
        A dot's area may differ from its neighbours' median by this factor (either way).
    fiducial_area_ratio : (float, float), optional
        Area ratio range (fiducial over neighbouring dots); default from the spec:
        ``(0.5 r, 2 r)`` with ``r = (fiducial_size / dot_size)²``.
    refine : bool
        Measure each indexed dot's centre again against the paper's light right around it
        (:func:`~.blobs.refine_dark_centres`; a shadow's edge across a dot does not pull it).
        False: the blobs' darkness-weighted centroids, unrefined.

    Returns
    -------
    GridDetection
        ``method`` ``"printed"``; ``H_cam_panel`` fitted to every found dot (a falsy
        :class:`~panelrectify.mapping.FailedEstimation` when fewer than 4 were found);
        ``blob_index`` the blob of each dot; no ``measurement``.

    Raises
    ------
    PatternNotFoundError
        The fiducials cannot be found, or (no fiducials) the grid found is not ``rows × cols``,
        e.g. because part of it is outside the frame.
    InvalidInputError
        Bad image or a bright-dot spec.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    _check_options(spec, threshold, match_tol, verify_tol, area_tol)
    grey = to_grey(image)  # checked and grey once, for the blobs and the refinement
    blobs = timed(timings, "blobs", find_dark_blobs, grey, background_size=background_size,
                  threshold=threshold, min_area=min_area)
    if len(blobs) < 9:
        raise PatternNotFoundError(
            f"only {len(blobs)} dark round blobs were found (threshold {threshold} of the local "
            f"background); is the target in view and in focus?"
        )
    tree = cKDTree(blobs.xy)
    if spec.fiducials:
        lat, notes = timed(timings, "index", _index_with_fiducials, blobs, tree, spec,
                           match_tol=match_tol, area_tol=area_tol, ratio=fiducial_area_ratio)
    else:
        lat, notes = timed(timings, "index", _index_by_extent, blobs, tree, spec,
                           match_tol=match_tol, area_tol=area_tol)
    rejected = timed(timings, "verify", verify, lat, blobs.xy, tol=verify_tol)
    found = lat.blob >= 0
    cam = np.full((spec.rows, spec.cols, 2), np.nan)
    cam[found] = blobs.xy[lat.blob[found]]
    if refine and found.any():
        k = lat.blob[found]
        cam[found] = timed(timings, "refine", refine_dark_centres, grey, blobs.xy[k],
                           blobs.area[k])
    timings["total"] = time.perf_counter() - t0
    stats = {"n_found": int(found.sum()), "n_expected": spec.n_dots, "n_rejected": len(rejected),
             "n_blobs": len(blobs), "method": "printed", "notes": list(notes), "warnings": [],
             "timings": timings}
    return GridDetection(
        spec=spec,
        camera_xy=cam,
        found=found,
        rejected=sorted(rejected, key=lambda r: (r.j, r.i)),
        H_cam_panel=Homography.from_estimate(spec.dot_centers(), cam.reshape(-1, 2)),
        orientation_deg=normalise_orientation(step_orientation_deg(lat.blob, blobs.xy)),
        pitch_px=median_pitch(lat.blob, blobs.xy),
        stats=stats,
        blobs=blobs,
        blob_index=lat.blob.copy(),
    )


def _check_options(spec: DotGridSpec, threshold: float, match_tol: float, verify_tol: float,
                   area_tol: float) -> None:
    check_spec(spec)
    if spec.polarity != "dark":
        raise InvalidInputError(
            f"detect_printed_grid finds dark dots on a bright background, but the spec's polarity "
            f"is {spec.polarity!r}; use panelrectify.detection.detect_grid for display patterns"
        )
    for name, v, lo, hi in (("threshold", threshold, 0.0, 1.0), ("match_tol", match_tol, 0.0, 0.5),
                            ("verify_tol", verify_tol, 0.0, 0.5)):
        if not (isinstance(v, (int, float)) and lo < v < hi):
            raise InvalidInputError(f"{name} must be a number in ({lo:g}, {hi:g}), got {v!r}")
    if not (isinstance(area_tol, (int, float)) and area_tol > 1):
        raise InvalidInputError(f"area_tol must be a number > 1, got {area_tol!r}")


def _index_with_fiducials(blobs: Blobs, tree: cKDTree, spec: DotGridSpec, *, match_tol: float,
                          area_tol: float, ratio: tuple[float, float] | None
                          ) -> tuple[IndexedLattice, list[str]]:
    """Index from the fiducials: their homography seeds them and the ring around each, then the
    lattice grows."""
    rel = blobs.area / local_dot_area(blobs, tree)
    best = match_printed_fiducials(blobs, tree, spec, rel, ratio)
    H, fs, img_pts = best["H"], best["fs"], best["img_pts"]
    r = float(np.median(rel[list(best["combo"])]))  # observed fiducial / dot area ratio
    notes = [f"fiducials matched with {best['score']} of {best['n_inside']} lattice dots between "
             f"them (next best reading: {best['runner_up']}); rotation {best['angle']:.1f} deg (the "
             f"nearest upright of {best['n_close']} equal readings)"]
    lat = IndexedLattice((spec.rows, spec.cols))
    expect = np.ones((spec.rows, spec.cols))
    expect[spec.fiducial_mask()] = r
    unit_area = blobs.area.astype(np.float64).copy()
    # the fiducials and the nearest ring around each, predicted by the fiducial homography
    blob_of = {}
    for (i, j), p in zip(fs.astype(int), img_pts):
        _, k = tree.query(p)
        blob_of[(i, j)] = int(k)
        lat.blob[j, i] = int(k)
        unit_area[k] = blobs.area[k] / r
    ring = [(i + di, j + dj) for (i, j) in blob_of for di in (-1, 0, 1) for dj in (-1, 0, 1)
            if (di or dj) and 0 <= i + di < spec.cols and 0 <= j + dj < spec.rows]
    ring_ij = np.array(ring, dtype=np.float64)
    pitch = np.sqrt(np.abs(np.linalg.det(H.jacobian(ring_ij))))
    d, nearest = tree.query(H(ring_ij), k=1)
    used = set(blob_of.values())
    for (i, j), dd, kk, pp in zip(ring, d, nearest, pitch):
        plain = 1 / area_tol <= rel[kk] <= area_tol  # a plain dot among its neighbours
        if dd < 0.25 * pp and plain and int(kk) not in used and lat.blob[j, i] < 0:
            lat.blob[j, i] = int(kk)
            used.add(int(kk))
    grow_by_fits(lat, blobs, tree, unit_area, expect, match_tol=match_tol, area_tol=area_tol)
    return lat, notes


def _index_by_extent(blobs: Blobs, tree, spec: DotGridSpec, *, match_tol: float,
                     area_tol: float) -> tuple[IndexedLattice, list[str]]:
    """Grow a lattice from seeds; index it only if it is exactly rows × cols."""
    size = 2 * max(spec.rows, spec.cols) + 3
    c0 = size // 2
    centre = np.median(blobs.xy, axis=0)
    seeds = np.argsort(np.hypot(*(blobs.xy - centre).T))[:12]
    best: tuple[int, IndexedLattice] | None = None
    for s in seeds:
        lat = seed_lattice(blobs, tree, int(s), size, c0, area_tol=area_tol)
        if lat is None:
            continue
        unit_area = blobs.area.astype(np.float64).copy()
        grow_by_fits(lat, blobs, tree, unit_area, np.ones(lat.shape), match_tol=match_tol,
              area_tol=area_tol)
        n = int(lat.assigned().sum())
        if best is None or n > best[0]:
            best = (n, lat)
        if n >= spec.n_dots:
            break
    if best is None:
        raise PatternNotFoundError(
            f"no lattice of similar round blobs was found among the {len(blobs)} dark blobs; is "
            f"the target in view and in focus?"
        )
    _, lat = best
    verify(lat, blobs.xy, tol=0.15)
    a = lat.assigned()
    jj, ii = np.nonzero(a)
    j0, j1, i0, i1 = jj.min(), jj.max(), ii.min(), ii.max()
    ext = (int(j1 - j0 + 1), int(i1 - i0 + 1))  # (rows, cols) of the found lattice
    n = int(a.sum())
    sub = lat.blob[j0 : j1 + 1, i0 : i1 + 1]
    want = {(spec.rows, spec.cols), (spec.cols, spec.rows)}
    if ext not in want or n != spec.n_dots:
        raise PatternNotFoundError(
            f"the spec has no fiducial, so the whole {spec.rows}x{spec.cols} grid must be in view "
            f"to index it; the lattice found spans {min(ext)}x{max(ext)} lattice positions with {n} "
            f"dots "
            f"(of {spec.n_dots}); part of the grid is outside the frame or hidden"
        )
    # the 4 orientation-preserving rotations of the found lattice; keep those whose extent
    # matches (rows, cols), then the one nearest upright
    options = []
    for rot in range(4):
        g = np.rot90(sub, k=rot)  # np.rot90 turns the array counter-clockwise (a proper rotation)
        if g.shape != (spec.rows, spec.cols):
            continue
        ang = step_orientation_deg(g, blobs.xy)
        options.append((abs(ang), ang, g))
    options.sort(key=lambda t: t[0])
    _, ang, g = options[0]
    out = IndexedLattice((spec.rows, spec.cols))
    out.blob[:] = g
    notes = [f"whole {spec.rows}x{spec.cols} grid in view; rotation {ang:.1f} deg (nearest upright "
             f"of {len(options)} choices)"]
    return out, notes
