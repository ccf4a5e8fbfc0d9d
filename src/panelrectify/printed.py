"""Find and index the dots of a *printed* dot target (dark dots on bright paper) in a photograph.

Printed targets photographed with real optics differ from the display case (:mod:`panelrectify.grid`):
the dots are dark, the illumination is uneven, the target is often only partly in view, and the
frame holds clutter (the paper's edge, a clipboard, a lamp). :func:`detect_printed_grid` handles
two kinds of target:

- **With fiducials** (e.g. :func:`ucl_photographed_spec`: four enlarged dots forming an 8 × 7
  pitch rectangle). The enlarged dots are found by area, their correspondence to the spec is
  fixed by lattice support (the rectangle is not square), and the lattice is grown outwards from
  them. Partial views are fine: every dot wholly in the frame is indexed.
- **Without fiducials** (e.g. :func:`boofcv_circle_regular_spec`, a plain 8 × 10 grid). The lattice
  is grown from a seed blob and identified by its extent: only when exactly ``rows × cols``
  positions are occupied (the whole grid in view) are indices assigned, from the corner.

Both use the orientation nearest upright where the pattern is symmetric (a 180° turn of a plain
grid or of the UCL fiducials looks the same).

Examples
--------
>>> import numpy as np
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

Method
------
1. Grey image (mean of the colour channels), background by a morphological closing (on a 4×
   reduced copy, then smoothed and enlarged), normalised ``n = grey / background`` so that dots read
   about 0.3 and paper 1.0 whatever the lighting.
2. Dots are the connected components of ``n < threshold`` that do not touch the image border, with
   area limits and an ellipse-fill test (area over the area of the moment ellipse, 1 for a filled
   ellipse) that rejects ragged shadows and edges. A second pass with a background of 1.5 dot
   diameters adds dots that sit inside a shadow (which the first pass merges with the shadow).
3. Sub-pixel centre: the darkness-weighted centroid ``Σ x w / Σ w`` with ``w = clip(t0 - n, 0)``
   (``t0 = 0.92``) over the component dilated by two pixels, so the blurred rim counts
   symmetrically.
4. Anchoring. With fiducials: the blobs 0.5-2× the spec's area ratio above their neighbours are
   candidates; every 4-subset and cyclic assignment with the right handedness gives a homography,
   scored by the lattice dots it predicts between the fiducials (a wrong assignment of a 8 × 7
   rectangle predicts few); of the two symmetric winners the nearest-upright is kept. The
   fiducials' ring of neighbours comes from that homography. Without fiducials: a 3 × 3 seed
   from a blob near the middle and its two shortest non-parallel steps.
5. Lattice growth: each unindexed lattice position next to indexed ones is predicted by a
   homography fitted to the indexed dots within two lattice steps (wider where few), and takes the
   nearest blob within ``match_tol`` of the local pitch whose area agrees with its neighbours'.
   Positions that two predictions claim in one pass are left for a later pass.
6. Verification: every indexed dot is predicted again from its neighbours without itself; a dot
   off by more than ``verify_tol`` of the local pitch is dropped (counted in ``n_rejected``).

The centroid of the image of a round dot is the centre of its image ellipse, which under
perspective is not exactly the image of the dot's centre. On the photographs in
``docs/realdata.md`` the difference (computed from the fitted homography and the dot radius) is
at most 0.15 px (UCL) and 0.54 px (BoofCV, 1.5 cm dots); it varies smoothly over the view, so the
fitted maps absorb it (correcting for it changes the held-out residuals by under 0.01 px). It is
not corrected here.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .errors import InvalidInputError, PatternNotFoundError
from .mapping.homography import Homography
from .pattern import DotGridSpec

__all__ = [
    "Blobs",
    "PrintedGridDetection",
    "HeldOutResidual",
    "boofcv_circle_regular_spec",
    "detect_printed_grid",
    "find_dark_blobs",
    "held_out_residual",
    "LensPlaneModel",
    "LensSplineModel",
    "ucl_photographed_spec",
]


def boofcv_circle_regular_spec() -> DotGridSpec:
    """The printed target of ``realdata/boofcv_circle_regular`` (BoofCV-Data, CC BY 4.0).

    BoofCV ``CIRCLE_GRID``: 8 rows × 10 columns of black circles, 1.5 cm across, centres 2.5 cm
    apart, no fiducials (identified by the grid's extent).

    >>> s = boofcv_circle_regular_spec()
    >>> s.n_dots, s.pitch, s.fiducials
    (80, 2.5, ())
    """
    return DotGridSpec(
        cols=10,
        rows=8,
        pitch_x=2.5,
        pitch_y=2.5,
        origin_x=0.0,
        origin_y=0.0,
        dot_size=1.5,
        unit="cm",
        polarity="dark",
        fiducials=(),
        name="BoofCV CIRCLE_GRID 8x10, diameter 1.5 cm, centre distance 2.5 cm",
    )


def ucl_photographed_spec() -> DotGridSpec:
    """The UCL dot target *as printed and photographed* in ``realdata/ucl_laparoscope_dotgrid``.

    25 columns × 18 rows of dark dots, 5 mm pitch, like
    :func:`panelrectify.pattern.ucl_laparoscope_spec`, but with the four fiducials where the
    photographs (and upstream's own detector test) have them: (row, col) = (5, 8), (5, 16),
    (12, 8), (12, 16), i.e. 8 × 7 pitches apart, not the (5, 7) … (12, 17) of the synthetic
    reference image ``circles-25x18-r50-s2.png``. Upstream: scikit-surgeryimage
    ``tests/calibration/test_dotty_grid_utils.py``, ``fiducials = [133, 141, 308, 316]``
    (row-major, 25 per row). Dot and fiducial diameters are measured on the photographs: the
    fiducial's area reads about 9 dots (diameters ~1.9 mm and ~5.7 mm; the reference image has
    2.5 and 4.9 mm).

    >>> s = ucl_photographed_spec()
    >>> s.fiducials, s.orientation_ambiguous
    (((8, 5), (16, 5), (8, 12), (16, 12)), True)
    """
    return DotGridSpec(
        cols=25,
        rows=18,
        pitch_x=5.0,
        pitch_y=5.0,
        origin_x=0.0,
        origin_y=0.0,
        dot_size=1.9,
        unit="mm",
        polarity="dark",
        fiducials=((8, 5), (16, 5), (8, 12), (16, 12)),
        fiducial_size=5.7,
        name="UCL laparoscope dot grid as photographed (fiducials 133, 141, 308, 316)",
    )


# ---------------------------------------------------------------------------------------- blobs
@dataclass(frozen=True)
class Blobs:
    """Dark blobs found in a photograph.

    Attributes
    ----------
    xy : (N, 2) ndarray of float64
        Sub-pixel centre, camera (x, y) ((x, y), not numpy axis order).
    area : (N,) ndarray of float64
        Pixels below the threshold.
    fill : (N,) ndarray of float64
        Area over the area of the moment ellipse (1 for a filled ellipse).
    axis_ratio : (N,) ndarray of float64
        Minor over major axis of the moment ellipse (1 for a circle).
    """

    xy: np.ndarray
    area: np.ndarray
    fill: np.ndarray
    axis_ratio: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


def _to_grey(image: np.ndarray) -> np.ndarray:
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
    grey = _to_grey(image)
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
    from scipy.spatial import cKDTree

    d, _ = cKDTree(b1.xy).query(b2.xy)
    new = d > 0.75 * dia
    if not new.any():
        return b1
    return Blobs(*(np.concatenate([getattr(b1, f), getattr(b2, f)[new]])
                   for f in ("xy", "area", "fill", "axis_ratio")))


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
    return Blobs(xy=xy, area=area[idx].astype(np.float64), fill=fill[idx], axis_ratio=ratio[idx])


# ---------------------------------------------------------------------------------------- lattice
@dataclass
class _Lattice:
    """Indexed lattice positions: ``blob[j, i]`` is the blob at lattice (i, j), -1 if none."""

    shape: tuple[int, int]  # (rows, cols) of the index array
    blob: np.ndarray = field(init=False)  # (rows, cols) int, -1 where empty

    def __post_init__(self) -> None:
        self.blob = np.full(self.shape, -1, dtype=np.int64)

    def assigned(self) -> np.ndarray:
        return self.blob >= 0


def _local_fit(lat: _Lattice, xy: np.ndarray, j: int, i: int, *, exclude_self: bool,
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


def _grow(lat: _Lattice, blobs: Blobs, tree, unit_area: np.ndarray, expect: np.ndarray, *,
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
            fit = _local_fit(lat, xy, j, i, exclude_self=False)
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


def _verify(lat: _Lattice, xy: np.ndarray, *, tol: float) -> int:
    """Drop dots that their neighbours (without them) predict more than ``tol`` pitch away."""
    n_drop = 0
    for _ in range(3):
        bad = []
        for j, i in np.argwhere(lat.assigned()):
            fit = _local_fit(lat, xy, j, i, exclude_self=True)
            if fit is None:
                continue  # isolated: kept (it was accepted from a prediction)
            p, pmin, _ = fit
            if np.hypot(*(xy[lat.blob[j, i]] - p)) > tol * pmin:
                bad.append((j, i))
        if not bad:
            break
        for j, i in bad:
            lat.blob[j, i] = -1
        n_drop += len(bad)
    return n_drop


# ---------------------------------------------------------------------------------------- result
@dataclass(frozen=True)
class PrintedGridDetection:
    """The indexed dots of a printed target in one photograph.

    Attributes
    ----------
    spec : DotGridSpec
        The target searched for.
    camera_xy : (rows, cols, 2) ndarray of float64
        Camera (x, y) of dot (i, j) at ``[j, i]`` ((x, y), not numpy axis order); NaN where the dot
        was not found.
    found : (rows, cols) ndarray of bool
        True where ``camera_xy`` is valid.
    n_found : int
        ``found.sum()``.
    n_blobs : int
        Dark blobs that passed the shape tests (dots, fiducials and clutter).
    n_rejected : int
        Dots dropped by the final consistency check.
    rotation_deg : float
        Angle of the grid's +i (column) direction in the image, degrees (0: upright; positive:
        clockwise on screen, since y grows down).
    pitch_px : float
        Median local lattice pitch, camera px.
    blob_index : (rows, cols) ndarray of int64
        Index into ``blobs`` of each dot, -1 where not found (internal bookkeeping only).
    blobs : Blobs
        Every blob found.
    notes : tuple of str
        Human-readable remarks (orientation choice, rejected candidates).
    """

    spec: DotGridSpec
    camera_xy: np.ndarray
    found: np.ndarray
    n_found: int
    n_blobs: int
    n_rejected: int
    rotation_deg: float
    pitch_px: float
    blob_index: np.ndarray
    blobs: Blobs
    notes: tuple[str, ...] = ()

    def panel_xy(self) -> np.ndarray:
        """``(rows, cols, 2)`` target coordinates (spec unit) of every dot, (x, y)."""
        return self.spec.dot_centers().reshape(self.spec.rows, self.spec.cols, 2)

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ij, panel_xy, camera_xy)`` of the found dots: ``(N, 2)`` int, ``(N, 2)``, ``(N, 2)``."""
        jj, ii = np.nonzero(self.found)
        return (np.stack([ii, jj], axis=1), self.panel_xy()[jj, ii], self.camera_xy[jj, ii])

    def __repr__(self) -> str:
        return (
            f"PrintedGridDetection({self.n_found} of {self.spec.n_dots} dots, "
            f"{self.n_blobs} blobs, {self.n_rejected} rejected, rotation {self.rotation_deg:.1f} deg)"
        )


def _rotation_deg(lat_blob: np.ndarray, xy: np.ndarray) -> float:
    """Angle of the median +i step between horizontally adjacent found dots."""
    a = lat_blob >= 0
    both = a[:, 1:] & a[:, :-1]
    jj, ii = np.nonzero(both)
    if not len(jj):
        return float("nan")
    d = xy[lat_blob[jj, ii + 1]] - xy[lat_blob[jj, ii]]
    return float(np.degrees(np.arctan2(np.median(d[:, 1]), np.median(d[:, 0]))))


def _median_pitch(lat_blob: np.ndarray, xy: np.ndarray) -> float:
    a = lat_blob >= 0
    steps = []
    for sl_a, sl_b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                       ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        both = a[sl_a] & a[sl_b]
        ba, bb = lat_blob[sl_a][both], lat_blob[sl_b][both]
        steps.append(np.hypot(*(xy[ba] - xy[bb]).T))
    s = np.concatenate(steps)
    return float(np.median(s)) if len(s) else float("nan")


# ---------------------------------------------------------------------------------------- main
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
) -> PrintedGridDetection:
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
        Drop a dot whose neighbours predict it more than this fraction of the pitch away.
    area_tol : float
        A dot's area may differ from its neighbours' median by this factor (either way).
    fiducial_area_ratio : (float, float), optional
        Area ratio range (fiducial over neighbouring dots); default from the spec:
        ``(0.5 r, 2 r)`` with ``r = (fiducial_size / dot_size)²``.

    Returns
    -------
    PrintedGridDetection

    Raises
    ------
    PatternNotFoundError
        The fiducials cannot be found, or (no fiducials) the grid found is not ``rows × cols``,
        e.g. because part of it is outside the frame.
    InvalidInputError
        Bad image or a bright-dot spec.
    """
    from scipy.spatial import cKDTree

    if not isinstance(spec, DotGridSpec):
        raise InvalidInputError(f"spec must be a DotGridSpec, got {type(spec).__name__}")
    if spec.polarity != "dark":
        raise InvalidInputError(
            f"detect_printed_grid finds dark dots on a bright background, but the spec's polarity "
            f"is {spec.polarity!r}; use panelrectify.grid for display patterns"
        )
    for name, v, lo, hi in (("threshold", threshold, 0.0, 1.0), ("match_tol", match_tol, 0.0, 0.5),
                            ("verify_tol", verify_tol, 0.0, 0.5)):
        if not (isinstance(v, (int, float)) and lo < v < hi):
            raise InvalidInputError(f"{name} must be a number in ({lo:g}, {hi:g}), got {v!r}")
    if not (isinstance(area_tol, (int, float)) and area_tol > 1):
        raise InvalidInputError(f"area_tol must be a number > 1, got {area_tol!r}")
    blobs = find_dark_blobs(image, background_size=background_size, threshold=threshold,
                            min_area=min_area)
    if len(blobs) < 9:
        raise PatternNotFoundError(
            f"only {len(blobs)} dark round blobs were found (threshold {threshold} of the local "
            f"background); is the target in view and in focus?"
        )
    tree = cKDTree(blobs.xy)
    if spec.fiducials:
        lat, notes = _index_with_fiducials(blobs, tree, spec, match_tol=match_tol,
                                           area_tol=area_tol, ratio=fiducial_area_ratio)
    else:
        lat, notes = _index_by_extent(blobs, tree, spec, match_tol=match_tol, area_tol=area_tol)
    n_rej = _verify(lat, blobs.xy, tol=verify_tol)
    found = lat.blob >= 0
    cam = np.full((spec.rows, spec.cols, 2), np.nan)
    cam[found] = blobs.xy[lat.blob[found]]
    return PrintedGridDetection(
        spec=spec,
        camera_xy=cam,
        found=found,
        n_found=int(found.sum()),
        n_blobs=len(blobs),
        n_rejected=n_rej,
        rotation_deg=_rotation_deg(lat.blob, blobs.xy),
        pitch_px=_median_pitch(lat.blob, blobs.xy),
        blob_index=lat.blob.copy(),
        blobs=blobs,
        notes=tuple(notes),
    )


def _local_dot_area(blobs: Blobs, tree, k: int = 9) -> np.ndarray:
    """Median area of each blob's ``k - 1`` nearest neighbours."""
    kk = min(k, len(blobs))
    _, nn = tree.query(blobs.xy, k=kk)
    return np.median(blobs.area[nn[:, 1:]], axis=1)


def _homography4(src: np.ndarray, dst: np.ndarray) -> Homography | None:
    """The normalised-DLT homography through the pairs, or None when they are degenerate."""
    H = Homography.from_estimate(src, dst)
    return H if H else None


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _index_with_fiducials(blobs: Blobs, tree, spec: DotGridSpec, *, match_tol: float,
                          area_tol: float, ratio: tuple[float, float] | None
                          ) -> tuple[_Lattice, list[str]]:
    r = (spec.fiducial_size / spec.dot_size) ** 2
    lo, hi = ratio if ratio is not None else (0.5 * r, 2.0 * r)
    local = _local_dot_area(blobs, tree)
    rel = blobs.area / local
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
    fid_ij = np.array(spec.fiducials, dtype=np.float64)
    # order the spec's fiducials around their centre, then every cyclic assignment of
    # image blobs with the same handedness (a camera does not mirror the target)
    hyps = []
    lattice_ij = np.argwhere(np.ones((spec.rows, spec.cols), bool))[:, ::-1].astype(np.float64)
    for combo in itertools.combinations(cand, nf):
        pts = blobs.xy[list(combo)]
        order_img = np.argsort(np.arctan2(*(pts - pts.mean(0)).T[::-1]))
        order_spec = np.argsort(np.arctan2(*(fid_ij - fid_ij.mean(0)).T[::-1]))
        ps, fs = pts[order_img], fid_ij[order_spec]
        if np.sign(_signed_area(ps)) != np.sign(_signed_area(fs)):
            continue
        for shift in range(nf):
            img_pts = np.roll(ps, shift, axis=0)
            H = _homography4(fs, img_pts)
            if H is None:
                continue
            if nf > 4 and H.residuals(fs, img_pts).max() > 0.1 * np.sqrt(abs(np.linalg.det(
                    H.jacobian(fs.mean(0, keepdims=True))[0]))):
                continue
            pred = H(lattice_ij)
            J = H.jacobian(lattice_ij)
            pitch = np.sqrt(np.abs(np.linalg.det(J)))
            d, _ = tree.query(pred, k=1)
            ok = np.isfinite(d) & (d < 0.25 * pitch)
            # score: support inside the fiducials' bounding rectangle (the homography is trusted there)
            inside = ((lattice_ij[:, 0] >= fs[:, 0].min()) & (lattice_ij[:, 0] <= fs[:, 0].max())
                      & (lattice_ij[:, 1] >= fs[:, 1].min()) & (lattice_ij[:, 1] <= fs[:, 1].max()))
            score = int((ok & inside).sum())
            c = H(fs.mean(0, keepdims=True) + [[0.0, 0.0], [1.0, 0.0]])
            ang = math.degrees(math.atan2(c[1, 1] - c[0, 1], c[1, 0] - c[0, 0]))
            hyps.append((score, H, combo, img_pts, fs, ang, int(inside.sum())))
    best = None
    if hyps:
        top = max(h[0] for h in hyps)
        # near-ties (a symmetric fiducial gives two equal readings): the nearest upright wins
        close = [h for h in hyps if h[0] >= top - max(1, 0.03 * h[6])]
        h = min(close, key=lambda h: abs(h[5]))
        runner_up = max([g[0] for g in hyps if g[0] < top - max(1, 0.03 * g[6])], default=0)
        best = ((h[0], 0), *h[1:6], h[0], h[6])
    if best is None or best[6] < 0.5 * best[7]:
        got = 0 if best is None else best[6]
        raise PatternNotFoundError(
            f"no arrangement of the {len(cand)} fiducial-sized blobs matches the spec's "
            f"fiducials: the best has {got} lattice dots where about "
            f"{0 if best is None else best[7]} are expected; is the whole fiducial in view?"
        )
    (score, _), H, combo, img_pts, fs, ang, _, n_in = best
    r = float(np.median(rel[list(combo)]))  # observed fiducial / dot area ratio
    notes = [f"fiducials matched with {score} of {n_in} lattice dots between them (next best "
             f"reading: {runner_up}); rotation {ang:.1f} deg (the nearest upright of "
             f"{len(close)} equal readings)"]
    lat = _Lattice((spec.rows, spec.cols))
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
    pred = H(ring_ij)
    pitch = np.sqrt(np.abs(np.linalg.det(H.jacobian(ring_ij))))
    d, k = tree.query(pred, k=1)
    used = set(blob_of.values())
    for (i, j), dd, kk, pp in zip(ring, d, k, pitch):
        plain = 1 / area_tol <= rel[kk] <= area_tol  # a plain dot among its neighbours
        if dd < 0.25 * pp and plain and int(kk) not in used and lat.blob[j, i] < 0:
            lat.blob[j, i] = int(kk)
            used.add(int(kk))
    _grow(lat, blobs, tree, unit_area, expect, match_tol=match_tol, area_tol=area_tol)
    return lat, notes


def _index_by_extent(blobs: Blobs, tree, spec: DotGridSpec, *, match_tol: float,
                     area_tol: float) -> tuple[_Lattice, list[str]]:
    """Grow a lattice from seeds; index it only if it is exactly rows × cols."""
    size = 2 * max(spec.rows, spec.cols) + 3
    c0 = size // 2
    centre = np.median(blobs.xy, axis=0)
    seeds = np.argsort(np.hypot(*(blobs.xy - centre).T))[:12]
    best: tuple[int, _Lattice] | None = None
    for s in seeds:
        lat = _seed_lattice(blobs, tree, int(s), size, c0, area_tol=area_tol)
        if lat is None:
            continue
        unit_area = blobs.area.astype(np.float64).copy()
        _grow(lat, blobs, tree, unit_area, np.ones(lat.shape), match_tol=match_tol,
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
    _verify(lat, blobs.xy, tol=0.15)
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
        ang = _rotation_deg(g, blobs.xy)
        options.append((abs(ang), ang, g))
    options.sort(key=lambda t: t[0])
    _, ang, g = options[0]
    out = _Lattice((spec.rows, spec.cols))
    out.blob[:] = g
    notes = [f"whole {spec.rows}x{spec.cols} grid in view; rotation {ang:.1f} deg (nearest upright "
             f"of {len(options)} choices)"]
    return out, notes


def _seed_lattice(blobs: Blobs, tree, s: int, size: int, c0: int, *,
                  area_tol: float) -> _Lattice | None:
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
    lat = _Lattice((size, size))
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


# ---------------------------------------------------------------------------------------- models
class LensPlaneModel:
    """Target plane → camera: a homography followed by radial lens distortion about a free centre.

    ``u = H(X)``; ``q = (u - c) / f0``; ``p = c + f0 q (1 + k1 r² + k2 r⁴ + k3 r⁶)``, ``r = |q|``,
    with ``f0`` a fixed scale (half the diagonal of the points' bounding box). This is the pinhole
    + Brown radial model of one view of a plane, with the focal length absorbed in ``H``. Fitted by
    :func:`scipy.optimize.least_squares` (Levenberg-Marquardt) from a DLT start, in normalised
    coordinates so that every parameter is of order 1.

    >>> X = np.stack(np.meshgrid(np.arange(10.0), np.arange(8.0)), -1).reshape(-1, 2)
    >>> m = LensPlaneModel(np.diag([30.0, 30.0, 1.0]), (150.0, 100.0), (-0.1, 0.0, 0.0), 200.0)
    >>> fit = LensPlaneModel.from_estimate(X, m(X))
    >>> bool(fit.residuals(X, m(X)).max() < 1e-6)
    True
    """

    def __init__(self, H: np.ndarray, centre: tuple[float, float], k: tuple[float, float, float],
                 f0: float) -> None:
        H = np.asarray(H, dtype=np.float64)
        self.H = H / H[2, 2]
        self.centre = np.asarray(centre, dtype=np.float64)
        self.k = np.asarray(k, dtype=np.float64)
        self.f0 = float(f0)

    @staticmethod
    def _project(H: np.ndarray, c: np.ndarray, k: np.ndarray, f0: float, X: np.ndarray) -> np.ndarray:
        w = X[:, 0] * H[2, 0] + X[:, 1] * H[2, 1] + H[2, 2]
        u = np.stack([(X[:, 0] * H[0, 0] + X[:, 1] * H[0, 1] + H[0, 2]) / w,
                      (X[:, 0] * H[1, 0] + X[:, 1] * H[1, 1] + H[1, 2]) / w], axis=1)
        q = (u - c) / f0
        r2 = (q**2).sum(axis=1)
        g = 1 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]))
        return c + f0 * q * g[:, None]

    def __call__(self, points: object) -> np.ndarray:
        from .mapping.homography import as_points

        return self._project(self.H, self.centre, self.k, self.f0, as_points(points))

    def residuals(self, src: object, dst: object) -> np.ndarray:
        """Euclidean distance ``|model(src) - dst|`` per point, camera px."""
        from .mapping.homography import as_points

        return np.hypot(*(self(src) - as_points(dst, "dst")).T)

    @classmethod
    def from_estimate(cls, src: object, dst: object, *, centre: tuple[float, float] | None = None,
                      radial_terms: int = 3) -> "LensPlaneModel":
        """Least-squares fit of ``dst ≈ model(src)``; ``src`` target (x, y), ``dst`` camera (x, y).

        ``centre`` is the start of the distortion centre (default: the points' mean). Raises
        :class:`~panelrectify.errors.EstimationError` with fewer than 10 points.
        """
        from scipy.optimize import least_squares

        from .errors import EstimationError
        from .mapping.homography import as_points

        X, Y = as_points(src, "src"), as_points(dst, "dst")
        ok = np.isfinite(X).all(1) & np.isfinite(Y).all(1)
        X, Y = X[ok], Y[ok]
        if len(X) < 10:
            raise EstimationError(f"a lens-plane model needs at least 10 points, got {len(X)}")
        # normalise both sides: Xn = (X - mx) / sx, Yn = (Y - my) / f0
        mx, sx = X.mean(axis=0), float(np.ptp(X, axis=0).max()) or 1.0
        my, f0 = Y.mean(axis=0), float(np.hypot(*np.ptp(Y, axis=0))) / 2 or 1.0
        Xn, Yn = (X - mx) / sx, (Y - my) / f0
        H0 = _homography4(Xn, Yn)
        if H0 is None:
            raise EstimationError("the points are degenerate (collinear); no start homography")
        c0 = np.zeros(2) if centre is None else (np.asarray(centre, np.float64) - my) / f0
        nk = int(radial_terms)
        if not 0 <= nk <= 3:
            raise InvalidInputError(f"radial_terms must be 0 to 3, got {radial_terms!r}")
        # with no radial term the centre is not identifiable: a plain homography
        p0 = np.concatenate([H0.matrix.ravel()[:8], c0, np.zeros(nk)]) if nk else \
            H0.matrix.ravel()[:8].copy()

        def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            k = np.zeros(3)
            k[:nk] = p[10:]
            return np.append(p[:8], 1.0).reshape(3, 3), (p[8:10] if nk else c0), k

        def fun(p: np.ndarray) -> np.ndarray:
            H, c, k = unpack(p)
            return (cls._project(H, c, k, 1.0, Xn) - Yn).ravel()

        res = least_squares(fun, p0, method="lm", xtol=1e-10, ftol=1e-10, max_nfev=150)
        Hn, cn, k = unpack(res.x)
        # back to pixels: Y = my + f0 Yn, Xn = (X - mx) / sx
        Ty = np.array([[f0, 0, my[0]], [0, f0, my[1]], [0, 0, 1.0]])
        Tx = np.array([[1 / sx, 0, -mx[0] / sx], [0, 1 / sx, -mx[1] / sx], [0, 0, 1.0]])
        return cls(Ty @ Hn @ Tx, tuple(my + f0 * cn), tuple(k), f0)

    def __repr__(self) -> str:
        return (f"LensPlaneModel(centre=({self.centre[0]:.1f}, {self.centre[1]:.1f}), "
                f"k=({self.k[0]:.4g}, {self.k[1]:.4g}, {self.k[2]:.4g}), f0={self.f0:.1f})")


@dataclass(frozen=True)
class HeldOutResidual:
    """Residual statistics in camera px: ``rms``, ``p99``, ``max``, ``count``, per split."""

    model: str
    held_out: dict[str, float]
    in_sample: dict[str, float]

    def __repr__(self) -> str:
        h, s = self.held_out, self.in_sample
        return (f"HeldOutResidual({self.model}: held-out RMS {h['rms']:.3f} p99 {h['p99']:.3f} "
                f"max {h['max']:.3f} px (n={h['count']:.0f}); in-sample RMS {s['rms']:.3f} "
                f"max {s['max']:.3f} px (n={s['count']:.0f}))")


def _stats(r: np.ndarray) -> dict[str, float]:
    r = r[np.isfinite(r)]
    if not len(r):
        return {"rms": float("nan"), "p99": float("nan"), "max": float("nan"), "count": 0.0}
    return {"rms": float(np.sqrt(np.mean(r**2))), "p99": float(np.percentile(r, 99)),
            "max": float(r.max()), "count": float(len(r))}


class LensSplineModel:
    """A :class:`LensPlaneModel` plus a thin-plate-spline correction on the dot grid.

    The lens model takes the camera; the spline (:class:`scipy.interpolate.RBFInterpolator`,
    thin-plate kernel, in target coordinates) takes what a flat-target model cannot: a sheet of
    paper that is not quite flat. Its smoothing is chosen by 5-fold cross-validation over the
    fitted dots.
    """

    def __init__(self, lens: LensPlaneModel, spline: object, smoothing: float,
                 radial_terms: int) -> None:
        self.lens, self.spline, self.smoothing = lens, spline, float(smoothing)
        self.radial_terms = int(radial_terms)

    @classmethod
    def from_estimate(cls, src: object, dst: object, *,
                      smoothings: tuple[float, ...] = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 1e3),
                      radial_terms: tuple[int, ...] = (0, 1, 2, 3),
                      ) -> "LensSplineModel":
        """Fit to ``src`` target (x, y) → ``dst`` camera (x, y), both ``(N, 2)``.

        The number of radial terms (0: a plain homography) and the spline's smoothing are both
        chosen by 5-fold cross-validation over the given points (seeded, so repeatable).
        """
        from scipy.interpolate import RBFInterpolator

        from .mapping.homography import as_points

        X, Y = as_points(src, "src"), as_points(dst, "dst")
        fold = np.random.default_rng(0).permutation(len(X)) % 5
        best = None
        for nk in radial_terms:
            err = np.zeros(len(smoothings))
            for f in range(5):
                t = fold != f
                lens = LensPlaneModel.from_estimate(X[t], Y[t], radial_terms=nk)
                R = Y[t] - lens(X[t])
                Rv = Y[~t] - lens(X[~t])
                for n, sm in enumerate(smoothings):
                    rb = RBFInterpolator(X[t], R, kernel="thin_plate_spline", smoothing=sm)
                    err[n] += float(((rb(X[~t]) - Rv) ** 2).sum())
            n = int(np.argmin(err))
            if best is None or err[n] < best[0]:
                best = (err[n], nk, smoothings[n])
        _, nk, sm = best
        lens = LensPlaneModel.from_estimate(X, Y, radial_terms=nk)
        R = Y - lens(X)
        return cls(lens, RBFInterpolator(X, R, kernel="thin_plate_spline", smoothing=sm), sm, nk)

    def __call__(self, points: object) -> np.ndarray:
        from .mapping.homography import as_points

        p = as_points(points)
        return self.lens(p) + self.spline(p)

    def residuals(self, src: object, dst: object) -> np.ndarray:
        """Euclidean distance ``|model(src) - dst|`` per point, camera px."""
        from .mapping.homography import as_points

        return np.hypot(*(self(src) - as_points(dst, "dst")).T)

    def __repr__(self) -> str:
        return (f"LensSplineModel({self.lens!r}, radial_terms={self.radial_terms}, "
                f"smoothing={self.smoothing:g})")


def held_out_residual(
    det: PrintedGridDetection,
    *,
    model: Literal["lens+spline", "lens", "homography", "local", "smoothmap"] = "lens+spline",
) -> HeldOutResidual:
    """Fit a model to the found dots with ``(i + j)`` even and predict those with ``(i + j)`` odd.

    >>> spec = boofcv_circle_regular_spec()
    >>> yy, xx = np.mgrid[0:300, 0:400]
    >>> img = np.full((300, 400), 220, np.uint8)
    >>> for j in range(8):
    ...     for i in range(10):
    ...         img[(xx - 40.3 - 35 * i) ** 2 + (yy - 30.6 - 35 * j) ** 2 < 100] = 30
    >>> r = held_out_residual(detect_printed_grid(img, spec), model="lens")
    >>> r.held_out["count"], bool(r.held_out["rms"] < 0.05)
    (40.0, True)

    Parameters
    ----------
    det : PrintedGridDetection
    model : {"lens+spline", "lens", "homography", "local", "smoothmap"}
        ``"homography"``: one homography for the whole view. ``"lens"``: one
        :class:`LensPlaneModel` with three radial terms (a flat target seen through a radially
        distorting lens). ``"lens+spline"``: :class:`LensSplineModel`, a lens model with 0 to 3
        radial terms plus a smooth correction (paper that is not flat), both chosen by
        cross-validation on the training dots. ``"local"``: each held-out dot from a
        homography of the training dots within two lattice steps (three where fewer than 8).
        ``"smoothmap"``: :class:`panelrectify.mapping.smooth.SmoothMap` fitted to the training
        dots (its own warnings, e.g. about dots it rejects, pass through).

    Returns
    -------
    HeldOutResidual
        Euclidean residuals in camera px: ``held_out`` at the odd dots, ``in_sample`` at the
        even (training) dots; statistics RMS, p99, max, count.
    """
    ij, X, Y = det.pairs()
    train = (ij.sum(axis=1) % 2) == 0
    test = ~train
    if model in ("lens", "lens+spline", "homography"):
        if model == "lens+spline":
            m = LensSplineModel.from_estimate(X[train], Y[train])
        else:
            m = LensPlaneModel.from_estimate(X[train], Y[train],
                                             radial_terms=3 if model == "lens" else 0)
        r_in = m.residuals(X[train], Y[train])
        r_out = m.residuals(X[test], Y[test])
    elif model == "smoothmap":
        from .errors import EstimationError
        from .mapping.smooth import SmoothMap

        cam = np.full_like(det.camera_xy, np.nan)
        cam[ij[train, 1], ij[train, 0]] = Y[train]
        m = SmoothMap.from_estimate(det.spec, cam)
        if not m:
            raise EstimationError(f"SmoothMap could not be fitted: {m.reason}")
        r_in = m.residuals(X[train], Y[train])
        r_out = m.residuals(X[test], Y[test])
    elif model == "local":
        lat = _Lattice(det.found.shape)
        jj, ii = ij[:, 1], ij[:, 0]
        lat.blob[jj[train], ii[train]] = np.flatnonzero(train)
        r_out = np.full(int(test.sum()), np.nan)
        for n, k in enumerate(np.flatnonzero(test)):
            fit = _local_fit(lat, Y, int(jj[k]), int(ii[k]), exclude_self=True, radii=(2, 3))
            if fit is not None:
                r_out[n] = np.hypot(*(fit[0] - Y[k]))
        r_in = np.full(int(train.sum()), np.nan)
        for n, k in enumerate(np.flatnonzero(train)):
            fit = _local_fit(lat, Y, int(jj[k]), int(ii[k]), exclude_self=False, radii=(2, 3))
            if fit is not None:
                r_in[n] = np.hypot(*(fit[0] - Y[k]))
    else:
        raise InvalidInputError(
            f"model must be 'lens+spline', 'lens', 'homography', 'local' or 'smoothmap', got "
            f"{model!r}"
        )
    return HeldOutResidual(model=model, held_out=_stats(r_out), in_sample=_stats(r_in))
