"""Printed dot targets in real photographs (``../shared/realdata``), plus synthetic checks.

The photographs are read in place from ``<repo>/../shared/realdata`` and the tests that need them
skip, saying why, where that folder is absent. Credits (keep them with the numbers):

- ``ucl_laparoscope_dotgrid``: scikit-surgeryimage test data, © 2018 University College London,
  BSD-3-Clause (https://github.com/SciKit-Surgery/scikit-surgeryimage).
- ``boofcv_circle_regular``: "Images © Peter Abeles, BoofCV-Data, CC BY 4.0"
  (https://github.com/lessthanoptimal/BoofCV-Data).

What is measured and why the tolerances are what they are is written next to each assertion; the
same numbers are tabulated in ``docs/realdata.md``.
"""

from __future__ import annotations

import doctest
from pathlib import Path

import numpy as np
import pytest

import panelrectify.detection.printed as printed
from panelrectify.detection import (
    boofcv_circle_regular_spec,
    detect_printed_grid,
    ucl_photographed_spec,
)
from panelrectify.errors import InvalidInputError, PatternNotFoundError
from panelrectify.calibrate.residuals import held_out_residual, two_fold_residuals
from panelrectify.io import read_image
from panelrectify.mapping import Homography, LensPlaneModel
from panelrectify.detection import ucl_laparoscope_spec
from panelrectify.pattern import DotGridSpec

from helpers import REALDATA

UCL = REALDATA / "ucl_laparoscope_dotgrid"
BOOF = REALDATA / "boofcv_circle_regular"

UCL_IMAGES = (0, 2, 5, 7)
BOOF_IMAGES = (0, 1, 2, 3, 4, 5)

# Dots found by upstream's DottyGridPointDetector on the same four photographs, from
# scikit-surgeryimage tests/calibration/test_dotty_grid_point_detector.py (test_calibration_0, _2,
# _5, _7 at commit 13caf198af0cbfc118e379e46112b961148b4e52).
UPSTREAM_FOUND = {0: 315, 2: 318, 5: 317, 7: 277}
# What detect_printed_grid finds (measured; every fully visible dot, see docs/realdata.md). The
# test allows 2 fewer, for JPEG/PNG decoder or OpenCV version differences in the threshold.
UCL_FOUND = {0: 347, 2: 339, 5: 335, 7: 328}


def _need(folder: Path) -> None:
    if not folder.is_dir():
        pytest.skip(
            f"real photographs not found: {folder} is absent (the tests read "
            f"../shared/realdata next to the repository in place; see MANIFEST.md there)"
        )


realdata = pytest.mark.realdata


def _shift_margin(X: np.ndarray, u: np.ndarray, H: Homography, pitch: float) -> np.ndarray:
    """Per dot: residual at its own index over the smallest residual at an index one step off.

    A correctly indexed dot has a ratio near 0; a dot indexed one step wrong has a ratio >= ~1
    (its neighbour's position fits it better).
    """
    own = np.hypot(*(u - H(X)).T)
    other = np.full(len(X), np.inf)
    for d in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)):
        other = np.minimum(other, np.hypot(*(u - H(X + pitch * np.array(d))).T))
    return own / other


# ------------------------------------------------------------------------------------ UCL
@pytest.fixture(scope="module")
def ucl():
    _need(UCL)
    spec = ucl_photographed_spec()
    out = {}
    for n in UCL_IMAGES:
        img = read_image(UCL / f"calib.left.images.{n}.png", mono=False)
        out[n] = detect_printed_grid(img, spec)
    return out


@pytest.fixture(scope="module")
def ucl_calibration():
    _need(UCL)
    K = np.loadtxt(UCL / "viking.calib.left.intrinsics.txt")
    dist = np.loadtxt(UCL / "viking.calib.left.distortion.txt")
    return K, dist


@realdata
@pytest.mark.parametrize("n", UCL_IMAGES)
def test_ucl_finds_more_dots_than_upstream(ucl, n):
    det = ucl[n]
    assert det.n_found >= UCL_FOUND[n] - 2, det
    assert det.n_found >= UPSTREAM_FOUND[n] + 15, det  # measured: +32, +21, +18, +51
    assert det.n_found == int(np.isfinite(det.camera_xy[..., 0]).sum())
    assert det.camera_xy.shape == (18, 25, 2) and det.found.shape == (18, 25)
    # no blob is used for two grid positions
    used = det.blob_index[det.found]
    assert len(np.unique(used)) == len(used)


@realdata
@pytest.mark.parametrize("n", UCL_IMAGES)
def test_ucl_fiducials_sit_at_their_spec_indices_and_orientation_is_nearest_upright(ucl, n):
    det = ucl[n]
    spec = det.spec
    area = np.full(det.found.shape, np.nan)
    area[det.found] = det.blobs.area[det.blob_index[det.found]]
    fid = spec.fiducial_mask()
    assert det.found[fid].all()
    # the enlarged dots read ~9x a dot's area in these photographs; every other indexed dot is a
    # plain dot (under 2x the median): a lattice shifted by one step would put plain dots here
    for i, j in spec.fiducials:
        nb = area[max(j - 2, 0) : j + 3, max(i - 2, 0) : i + 3]
        nb = nb[np.isfinite(nb) & ~fid[max(j - 2, 0) : j + 3, max(i - 2, 0) : i + 3]]
        assert area[j, i] > 5 * np.median(nb)
    # (perspective makes near dots up to 3x the far ones: compare with the 5x5 neighbourhood)
    for j, i in np.argwhere(det.found & ~fid):
        nb = area[max(j - 2, 0) : j + 3, max(i - 2, 0) : i + 3]
        nb = nb[np.isfinite(nb) & ~fid[max(j - 2, 0) : j + 3, max(i - 2, 0) : i + 3]]
        assert area[j, i] < 2 * np.median(nb), (i, j)
    # the target looks the same after 180°; the reported choice is the one nearest upright
    assert -45 < det.orientation_deg < 45


@realdata
@pytest.mark.parametrize("n", UCL_IMAGES)
def test_ucl_no_wrong_index_against_upstream_calibration(ucl, ucl_calibration, n):
    """Undistort with upstream's K and distortion; one homography must then fit every dot.

    Measured (undistorted camera px): RMS 2.8-3.2, max 8.6-20.4 px. Not the 1-2 px one might
    hope for: the sheet is not flat (a lens + smooth-correction model predicts held-out dots to
    0.3-0.4 px RMS, see below) and upstream's k3 = 0.41 extrapolates poorly in the frame's
    corners (the 20 px is dot (24, 16) of image 0, in the bottom-right corner). A wrong index
    moves a dot by a whole pitch (70-75 px here), so the bounds below separate the two by 3x or
    more, and the per-dot shift test does so dot by dot.
    """
    import cv2

    K, dist = ucl_calibration
    det = ucl[n]
    ij, X, Y = det.points()
    u = cv2.undistortPoints(Y.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
    H = Homography.from_estimate(X, u)
    r = H.residuals(X, u)
    pitch_px = det.pitch_px
    assert np.sqrt(np.mean(r**2)) < 4.0, r
    assert r.max() < 0.33 * pitch_px, (r.max(), pitch_px)
    # each dot fits its own index far better than any index one step away (measured max ratio
    # 0.3 for the corner dot above; a wrong index gives about 1 or more)
    ratio = _shift_margin(X, u, H, det.spec.pitch)
    assert ratio.max() < 0.5, ij[np.argmax(ratio)]
    # locally the residual field is smooth: each dot's residual minus the median of its 3x3
    # neighbours' (measured RMS 0.7-1.2 px, max 3.4-12.7 px at the corners; a wrong index: ~pitch)
    R = np.full((18, 25, 2), np.nan)
    R[ij[:, 1], ij[:, 0]] = u - H(X)
    dev = []
    for (i, j), rv in zip(ij, u - H(X)):
        nb = R[max(j - 1, 0) : j + 2, max(i - 1, 0) : i + 2].reshape(-1, 2)
        nb = nb[np.isfinite(nb).all(axis=1) & (np.abs(nb - rv).sum(axis=1) > 0)]
        if len(nb) >= 3:
            dev.append(np.hypot(*(rv - np.median(nb, axis=0))))
    dev = np.asarray(dev)
    assert np.sqrt(np.mean(dev**2)) < 1.5
    assert dev.max() < 0.25 * pitch_px


@realdata
@pytest.mark.parametrize("n", UCL_IMAGES)
def test_ucl_held_out_residual(ucl, n):
    """Fit to the dots with i + j even, predict those with i + j odd (camera px).

    Measured, lens + thin-plate spline (CV-chosen): RMS 0.27 / 0.34 / 0.33 / 0.40 px, p99
    0.85-1.34 px, max 1.1 / 2.2 / 2.3 / 2.9 px (the max at the edge of the seen area, where the
    spline extrapolates). A flat-target lens model alone: RMS 2.3-3.0 px (the sheet is not
    flat). Bounds: RMS 0.5 px and max 4 px, i.e. ~25 % above the worst measured.
    """
    r = held_out_residual(ucl[n], model="lens+spline")
    assert r.held_out["count"] >= 160
    assert r.held_out["rms"] < 0.5, r
    assert r.held_out["max"] < 4.0, r
    # in-sample at the training dots flatters (the spline passes close to them)
    assert r.in_sample["rms"] <= r.held_out["rms"]


@realdata
def test_ucl_reference_pattern_spec_is_refused_not_misindexed():
    """``ucl_laparoscope_spec()`` has the fiducials of the synthetic reference image (10 x 7
    pitches apart); the printed target's are 8 x 7 apart. The detector refuses rather than
    index the lattice wrongly."""
    _need(UCL)
    img = read_image(UCL / "calib.left.images.0.png", mono=False)
    with pytest.raises(PatternNotFoundError, match="fiducial"):
        detect_printed_grid(img, ucl_laparoscope_spec())


# ------------------------------------------------------------------------------------ BoofCV
@pytest.fixture(scope="module")
def boof():
    _need(BOOF)
    spec = boofcv_circle_regular_spec()
    out = {}
    for n in BOOF_IMAGES:
        img = read_image(BOOF / f"image{n:05d}.jpg", mono=False)
        out[n] = (img, detect_printed_grid(img, spec))
    return out


@realdata
@pytest.mark.parametrize("n", BOOF_IMAGES)
def test_boofcv_whole_grid_found_in_every_image(boof, n):
    img, det = boof[n]
    assert det.n_found == 80 and det.found.all(), det
    assert -45 < det.orientation_deg < 45
    # (which lattice axis holds the 10 columns is checked against OpenCV below)


@realdata
@pytest.mark.parametrize("n", BOOF_IMAGES)
def test_boofcv_no_wrong_index(boof, n):
    """A single homography, no lens model, fits all 80 dots: measured max 0.7-1.6 px against a
    pitch of 29-50 px (this zoomed compact camera shows little distortion); and OpenCV's
    ``findCirclesGrid`` with ``CALIB_CB_CLUSTERING`` (which finds all 6, while the plain
    symmetric-grid mode finds 4) puts the same dots at the same indices, counted from the other
    corner: measured max difference 0.11-1.31 px."""
    import cv2

    img, det = boof[n]
    ij, X, Y = det.points()
    H = Homography.from_estimate(X, Y)
    r = H.residuals(X, Y)
    assert r.max() < 0.1 * det.pitch_px, (r.max(), det.pitch_px)
    assert _shift_margin(X, Y, H, det.spec.pitch).max() < 0.2
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    ok, c = cv2.findCirclesGrid(
        grey, (10, 8), flags=cv2.CALIB_CB_SYMMETRIC_GRID | cv2.CALIB_CB_CLUSTERING
    )
    if not ok:
        pytest.skip("this OpenCV's findCirclesGrid does not find the grid here; nothing to compare")
    c = c.reshape(8, 10, 2).astype(np.float64)
    diff = min(np.hypot(*(cc - det.camera_xy).reshape(-1, 2).T).max() for cc in (c, c[::-1, ::-1]))
    # OpenCV's blob centres differ by up to 1.3 px (image 5, a dot at a shadow's edge)
    assert diff < 2.0


@realdata
@pytest.mark.parametrize("n", BOOF_IMAGES)
def test_boofcv_held_out_residual(boof, n):
    """Measured (lens + spline, radial terms and smoothing by CV on the 40 training dots):
    RMS 0.27-0.53 px, max 0.69-1.54 px. Bounds ~25 % above the worst."""
    _, det = boof[n]
    r = held_out_residual(det, model="lens+spline")
    assert r.held_out["count"] == 40
    assert r.held_out["rms"] < 0.7, r
    assert r.held_out["max"] < 2.0, r


# OpenCV's findCirclesGrid (plain SYMMETRIC_GRID) finds the grid in these; issue 15's test
BOOF_OPENCV = (1, 2, 3, 5)


@realdata
@pytest.mark.parametrize("n", BOOF_IMAGES)
def test_boofcv_centres_beat_opencv_under_one_neutral_model(boof, n):
    """Issue 15: the same neutral held-out model for both point sets — a homography plus a cubic
    polynomial in the grid indices, fitted on the dots with i + j even and predicting the odd
    ones, then the reverse (``two_fold_residuals``). Ours: 80 of 80 dots on all six; held-out RMS
    <= OpenCV's centres' and max <= 1.1x OpenCV's where OpenCV finds the grid. Measured (ours /
    OpenCV, RMS and max, px): 01 0.384/0.392, 1.097/1.107; 02 0.388/0.392, 1.190/1.218;
    03 0.219/0.220, 0.656/0.666; 05 0.367/0.388, 1.181/1.137 (before the refined centres of
    ``refine_dark_centres``: 05 0.489/1.625, 1.26x and 1.43x OpenCV's). The margins on 01-03 are
    1-2 %: a change that loses them should be looked at, not the bound moved."""
    import cv2

    img, det = boof[n]
    assert det.n_found == 80
    ij, _, Y = det.points()
    ours = two_fold_residuals(ij, Y)
    assert np.isfinite(ours).all()
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    ok, c = cv2.findCirclesGrid(grey, (10, 8), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    if n not in BOOF_OPENCV:
        return  # (OpenCV finds nothing on 00 and 04; ours is 80 of 80 there too)
    if not ok:
        pytest.skip("this OpenCV's findCirclesGrid does not find the grid here; nothing to compare")
    c = c.reshape(8, 10, 2).astype(np.float64)
    cc = min((c, c[::-1, ::-1]), key=lambda q: np.hypot(*(q - det.camera_xy).reshape(-1, 2).T).max())
    theirs = two_fold_residuals(ij, cc[ij[:, 1], ij[:, 0]])
    rms_o, rms_c = np.sqrt(np.mean(ours**2)), np.sqrt(np.mean(theirs**2))
    assert rms_o <= rms_c, (rms_o, rms_c)
    assert ours.max() <= 1.1 * theirs.max(), (ours.max(), theirs.max())
    if n == 5:  # the dots at the shadow's edge: on OpenCV's centres now (were 0.24 and 1.31 px off)
        for i, j in ((3, 4), (4, 3)):
            assert np.hypot(*(det.camera_xy[j, i] - cc[j, i])) < 0.3


def test_two_fold_residuals_are_exact_on_the_model_and_refuse_bad_input():
    jj, ii = np.mgrid[0:8, 0:10]
    ij = np.stack([ii.ravel(), jj.ravel()], 1)
    H = Homography(np.array([[30.0, 2.0, 50.0], [-1.5, 31.0, 40.0], [1e-4, -2e-4, 1.0]]))
    xy = H(ij.astype(np.float64)) + 0.02 * (ij - 4.5) ** 3 / 10
    r = two_fold_residuals(ij, xy)
    assert r.max() < 1e-6  # a homography plus a cubic: the model holds it exactly
    noisy = xy + np.random.default_rng(0).normal(0, 0.1, xy.shape)
    assert 0.05 < np.sqrt(np.mean(two_fold_residuals(ij, noisy) ** 2)) < 0.3
    with pytest.raises(InvalidInputError, match="finite"):
        two_fold_residuals(ij, np.full_like(xy, np.nan))


# SmoothMap's held-out residual per photograph, px (measured: RMS, max, held-out dots)
SMOOTHMAP_HELD_OUT = {
    ("ucl", 0): (0.392, 2.31, 173), ("ucl", 2): (0.460, 3.17, 170), ("ucl", 5): (0.361, 2.50, 167),
    ("ucl", 7): (0.551, 2.86, 166), ("boof", 0): (0.293, 0.769, 40), ("boof", 1): (0.342, 0.775, 40),
    ("boof", 2): (0.381, 0.864, 40), ("boof", 3): (0.170, 0.504, 40), ("boof", 4): (0.409, 1.048, 40),
    ("boof", 5): (0.481, 1.683, 40),
}


@realdata
def test_smoothmap_predicts_held_out_dots_on_both_sets(ucl, boof):
    """The library's SmoothMap (lens model + P-spline residual) on the same checkerboard split.

    Bounds per photograph: RMS 1.5x and max 2x the measured figures above (UCL RMS 0.36-0.55 px,
    BoofCV 0.17-0.48 px), every held-out dot predicted. Its warnings about dots it rejects are
    expected.
    """
    import warnings

    dets = {("ucl", n): d for n, d in ucl.items()} | {("boof", n): d for n, (_, d) in boof.items()}
    assert set(dets) == set(SMOOTHMAP_HELD_OUT)
    for key, det in dets.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            r = held_out_residual(det, model="smoothmap")
        rms, mx, count = SMOOTHMAP_HELD_OUT[key]
        assert r.held_out["count"] == count, (key, r.held_out)
        assert r.held_out["rms"] <= 1.5 * rms and r.held_out["max"] <= 2 * mx, (key, r.held_out)


@realdata
def test_boofcv_partial_view_is_refused_with_the_reason():
    _need(BOOF)
    img = read_image(BOOF / "image00003.jpg", mono=False)
    det = detect_printed_grid(img, boofcv_circle_regular_spec())
    # cut the frame between the last two columns: 9 columns remain in view
    x_cut = int(np.nanmean(det.camera_xy[:, 8:10, 0]))
    cut = np.ascontiguousarray(img[:, :x_cut])
    with pytest.raises(PatternNotFoundError, match=r"8x9 lattice positions with 72 dots.*outside the frame"):
        detect_printed_grid(cut, boofcv_circle_regular_spec())


# ------------------------------------------------------------------------------------ synthetic
def test_docstring_examples():
    res = doctest.testmod(printed, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0, f"{res.failed} docstring example(s) failed in panelrectify.printed"


def _render(spec: DotGridSpec, H: np.ndarray, shape: tuple[int, int], *, fid_scale: float = 3.0,
            ss: int = 4, noise: float = 2.0, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Dark dots under the homography ``H`` (target → camera), supersampled ``ss``x; truth xy."""
    import cv2

    h, w = shape
    Hi = np.linalg.inv(H)
    yy, xx = np.mgrid[0 : h * ss, 0 : w * ss]
    cam = np.stack([(xx + 0.5) / ss - 0.5, (yy + 0.5) / ss - 0.5], -1).reshape(-1, 2)
    p = cam @ Hi[:2, :2].T + Hi[:2, 2]
    wgt = cam @ Hi[2, :2] + Hi[2, 2]
    t = p / wgt[:, None]
    g = spec.panel_to_grid(t)
    gi = np.round(g)
    d = np.hypot(*(t - spec.grid_to_panel(gi)).T)
    inside = (gi[:, 0] >= 0) & (gi[:, 0] < spec.cols) & (gi[:, 1] >= 0) & (gi[:, 1] < spec.rows)
    rad = np.full(len(t), spec.dot_size / 2)
    fid = spec.fiducial_mask()
    gij = np.clip(gi.astype(int), 0, [spec.cols - 1, spec.rows - 1])
    big = inside & fid[gij[:, 1], gij[:, 0]]
    rad[big] = spec.fiducial_size / 2
    dark = (inside & (d < rad)).reshape(h * ss, w * ss)
    img = np.where(dark, 40.0, 210.0)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    truth = (spec.dot_centers() @ H[:2, :2].T + H[:2, 2]) / (spec.dot_centers() @ H[2, :2]
                                                             + H[2, 2])[:, None]
    return np.clip(img, 0, 255).astype(np.uint8), truth.reshape(spec.rows, spec.cols, 2)


def _inframe(xy: np.ndarray, shape: tuple[int, int], margin: float) -> np.ndarray:
    h, w = shape
    return ((xy[..., 0] > margin - 0.5) & (xy[..., 0] < w - 0.5 - margin)
            & (xy[..., 1] > margin - 0.5) & (xy[..., 1] < h - 0.5 - margin))


def test_synthetic_partial_view_with_fiducials_is_indexed_exactly():
    """A UCL-like target under a mild perspective, partly outside a 480x360 frame: every dot
    found carries its true index and sits within 0.1 px (max) of the truth (1 px blur, noise
    2 DN, dots ~11 px across; the remaining error is the perspective bias of the ellipse centre
    and pixel sampling)."""
    spec = ucl_photographed_spec()
    a = np.deg2rad(12.0)
    H = np.array([[5 * np.cos(a), -5 * np.sin(a), 30.3],
                  [5 * np.sin(a), 5 * np.cos(a), -60.6],
                  [0.0004, 0.0002, 1.0]])
    img, truth = _render(spec, H, (360, 480))
    det = detect_printed_grid(img, spec)
    # dots ~9.5 px across: whole in the frame when the centre is > 5 px inside
    assert det.n_found >= 0.95 * _inframe(truth, (360, 480), 7).sum()
    assert not (det.found & ~_inframe(truth, (360, 480), 4)).any()
    err = np.hypot(*(det.camera_xy[det.found] - truth[det.found]).T)
    assert err.max() < 0.1, err.max()
    assert abs(det.orientation_deg - 12.0) < 3


def test_synthetic_180_degree_turn_reports_the_upright_choice():
    """A target turned by 170° looks like one turned by -10° (its fiducials are symmetric); the
    indices are those of the nearest-upright reading, rotated by 180° from the true ones."""
    spec = ucl_photographed_spec()
    a = np.deg2rad(170.0)
    c = spec.grid_to_panel(np.array([12.0, 8.5]))
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) * 6
    t = np.array([240.0, 180.0]) - R @ c
    H = np.array([[R[0, 0], R[0, 1], t[0]], [R[1, 0], R[1, 1], t[1]], [0, 0, 1.0]])
    img, truth = _render(spec, H, (360, 480))
    det = detect_printed_grid(img, spec)
    assert abs(det.orientation_deg + 10.0) < 3
    flipped = truth[::-1, ::-1]
    assert det.n_found >= 0.95 * _inframe(flipped, (360, 480), 7).sum()
    err = np.hypot(*(det.camera_xy[det.found] - flipped[det.found]).T)
    assert err.max() < 0.1, err.max()


def test_synthetic_grid_without_fiducial_needs_the_whole_grid():
    spec = boofcv_circle_regular_spec()
    H = np.array([[12.0, 1.0, 50.2], [-1.0, 11.5, 40.7], [0.002, 0.001, 1.0]])
    img, truth = _render(spec, H, (300, 420))
    det = detect_printed_grid(img, spec)
    assert det.n_found == 80
    assert np.hypot(*(det.camera_xy - truth).reshape(-1, 2).T).max() < 0.1
    # drop the last row from the frame
    y_cut = int(np.mean(truth[6:8, :, 1]))
    with pytest.raises(PatternNotFoundError, match="outside the frame or hidden"):
        detect_printed_grid(img[:y_cut], spec)


def test_invalid_inputs_are_refused_with_reasons():
    spec = boofcv_circle_regular_spec()
    with pytest.raises(InvalidInputError, match="polarity"):
        detect_printed_grid(np.zeros((100, 100), np.uint8), DotGridSpec.for_panel(
            width=640, height=480, pitch=40, dot=3))
    with pytest.raises(InvalidInputError, match="shape"):
        detect_printed_grid(np.zeros((10, 10, 10), np.uint8), spec)
    with pytest.raises(PatternNotFoundError, match="blobs were found"):
        detect_printed_grid(np.full((200, 300), 200, np.uint8), spec)
    with pytest.raises(InvalidInputError, match=r"match_tol must be a number in \(0, 0.5\)"):
        detect_printed_grid(np.full((200, 300), 200, np.uint8), spec, match_tol=0.9)
    img, _ = _render(spec, np.array([[12.0, 0, 50.2], [0, 12.0, 40.7], [0, 0, 1.0]]), (300, 420))
    with pytest.raises(InvalidInputError, match="model must be"):
        held_out_residual(detect_printed_grid(img, spec), model="x")


def test_lens_plane_model_recovers_a_distorted_view():
    X = np.stack(np.meshgrid(np.arange(25.0) * 5, np.arange(18.0) * 5), -1).reshape(-1, 2)
    true = LensPlaneModel(np.array([[14.0, 0.5, 300.0], [-0.4, 14.5, 200.0], [2e-4, 1e-4, 1.0]]),
                          (950.0, 530.0), (-0.12, 0.03, 0.0), 1000.0)
    Y = true(X) + np.random.default_rng(3).normal(0, 0.1, (len(X), 2))
    fit = LensPlaneModel.from_estimate(X, Y)
    # noise 0.1 px per axis: the residual RMS is about 0.1 * sqrt(2)
    assert np.sqrt(np.mean(fit.residuals(X, Y) ** 2)) < 0.16
    assert np.abs(fit(X) - true(X)).max() < 0.1


@pytest.mark.realdata
def test_cli_calibrates_a_real_photograph_of_a_printed_target(tmp_path, capsys):
    """`panelrectify calibrate` takes a printed-target spec (mm) and a colour photograph."""
    from panelrectify.calibrate.calibration import Calibration
    from panelrectify.cli import main

    _need(UCL)
    spec = ucl_photographed_spec()
    spec.save(tmp_path / "ucl.json")
    photo = UCL / "calib.left.images.0.png"
    assert main(["calibrate", str(photo), "--pattern", str(tmp_path / "ucl.json"),
                 "-o", str(tmp_path / "c.npz")]) == 0
    c = Calibration.load(tmp_path / "c.npz")
    assert c.report["n_found"] >= 340  # 347 of the 450 dots (the rest are out of the frame)
    res = c.report["in_sample_residual_cam_px"]
    assert res["rms"] < 0.5 and res["max"] < 3.0  # camera px (a paper sheet that is not flat)
    # target mm -> camera px -> target mm
    p = np.array([[40.0, 30.0], [62.5, 41.25]])
    assert np.abs(c.to_panel(c.to_camera(p)) - p).max() < 1e-4
    capsys.readouterr()
    # a printed target has no panel pixel grid: export-map says so and writes nothing
    assert main(["export-map", str(tmp_path / "c.npz"), "-o", str(tmp_path / "m.npz")]) == 2
    assert "no panel pixel grid" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()
