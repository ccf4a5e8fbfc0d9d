"""Centroid estimators (panelrectify.detection.centroid) against exact synthetic dots and the simulator's truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from panelrectify.detection import (
    REASONS,
    DotMeasurement,
    ThresholdCentroid,
    WeightedCentroid,
    centroid_threshold,
    centroid_weighted,
    measure_dots,
)
from panelrectify.errors import InvalidInputError
from panelrectify.simulate import Photometry, preset_rig, render_dot_capture

from helpers import dot_capture


# ----------------------------------------------------------------------------- synthetic dots
def _box_blur_1d(x: np.ndarray, half: float, s: float) -> np.ndarray:
    """Pixel-integrated (box of half-width ``half`` convolved with a Gaussian ``s``) at offsets x."""

    def ip(u):  # integral of the normal CDF
        return u * 0.5 * (1 + erf(u / np.sqrt(2))) + np.exp(-u * u / 2) / np.sqrt(2 * np.pi)

    def f(t):
        return s * (ip((t + half) / s) - ip((t - half) / s))

    return f(x + 0.5) - f(x - 0.5)


def synthetic_patch(cx: float, cy: float, *, w: int = 15, size: float = 3.8, blur: float = 0.7,
                    peak: float = 2000.0, bg: float = 64.0) -> np.ndarray:
    """A square dot of side ``size`` blurred by ``blur``, integrated over pixels, centred (cx, cy)."""
    a = np.arange(w, dtype=np.float64)
    return bg + peak * np.outer(_box_blur_1d(a - cy, size / 2, blur), _box_blur_1d(a - cx, size / 2, blur))


# non-integer true centres (docs: 25.7, not 25) spread over every pixel phase
CENTRES = [(7.0, 7.0), (7.3, 6.8), (6.55, 7.45), (7.5, 7.5), (7.91, 6.12), (6.2, 7.77)]


def _paper_centroid(p: np.ndarray, k: float) -> tuple[float, float]:
    """Eq. (3)-(5) written out: th = mu + k sigma of the window; I = f where f >= th; centroid of I."""
    th = p.mean() + k * p.std()
    w = np.where(p >= th, p, 0.0)
    if w.sum() <= 0:
        return (np.nan, np.nan)
    yy, xx = np.mgrid[0 : p.shape[0], 0 : p.shape[1]]
    return (w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()


def test_threshold_function_and_callable_give_the_papers_centroid():
    rng = np.random.default_rng(0)
    n_nan = 0
    for _ in range(40):
        p = rng.uniform(0, 1000, (9, 9))
        p[rng.integers(2, 7), rng.integers(2, 7)] += rng.uniform(0, 3000)  # a peak somewhere
        k = float(rng.uniform(0, 4.0))  # large k: no pixel may pass -> NaN
        want = _paper_centroid(p, k)
        n_nan += bool(np.isnan(want[0]))
        for got in (centroid_threshold(p, k=k), ThresholdCentroid(k)(p)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert 0 < n_nan < 40  # both branches were exercised


def test_threshold_matches_paper_equations():
    # eq. (3)-(5) written out: th = mu + k sigma of the window; I = f where f >= th; centroid of I
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 100, (11, 11))
    p[4:7, 5:8] += 900
    assert centroid_threshold(p, k=1.0) == pytest.approx(_paper_centroid(p, 1.0), abs=1e-12)


def test_pixel_centres_are_integers():
    p = np.zeros((5, 5))
    p[1, 3] = 7.0  # row 1, column 3 -> (x, y) = (3, 1)
    assert centroid_threshold(p) == (3.0, 1.0)
    assert centroid_weighted(p, sigma=1.0) == pytest.approx((3.0, 1.0), abs=1e-12)


def test_weighted_function_and_callable_agree_and_use_their_sigma():
    # a lone dot: both forms at the true centre for a narrow and a wide weight (measured errors
    # 2.6e-4 and 6e-6 px); a neighbour 6.2 px away: the narrow weight ignores it (measured 0.010
    # px off), the wide one is pulled towards it (measured 1.09 px): the sigma given is the one used
    lone = synthetic_patch(7.3, 6.6)
    pair = lone + synthetic_patch(13.5, 6.6, peak=1500.0, bg=0.0)
    for sigma in (1.2, 3.0):
        for p in (lone, pair):
            assert centroid_weighted(p, sigma=sigma, n_iter=4) == WeightedCentroid(sigma, n_iter=4)(p)
        x, y = WeightedCentroid(sigma)(lone)
        assert abs(x - 7.3) < 1e-3 and abs(y - 6.6) < 1e-3
    assert abs(centroid_weighted(pair, sigma=1.2)[0] - 7.3) < 0.02
    assert centroid_weighted(pair, sigma=3.0)[0] - 7.3 > 0.5


@pytest.mark.parametrize("cx, cy", CENTRES)
def test_weighted_is_unbiased_on_exact_dots(cx, cy):
    # pixel-integrated blurred square dot, noise-free and in float: the symmetric fixed point is
    # the centre; what is left is aliasing of a ~4 px dot, under 1e-3 px (max over the phases)
    x, y = WeightedCentroid(2.0)(synthetic_patch(cx, cy))
    assert abs(x - cx) < 1e-3 and abs(y - cy) < 1e-3


def test_threshold_has_pixel_phase_bias():
    # the thresholded centroid is pulled towards pixel centres: at a quarter-pixel phase its error
    # is a sizeable fraction of a pixel on the same exact dot (documented in detect.py)
    x, _ = centroid_threshold(synthetic_patch(7.25, 7.0))
    assert 0.02 < abs(x - 7.25) < 0.3


def test_weighted_background_pedestal_removed():
    a = WeightedCentroid(2.0)(synthetic_patch(7.3, 6.9, bg=0.0))
    b = WeightedCentroid(2.0)(synthetic_patch(7.3, 6.9, bg=3000.0))
    assert a == pytest.approx(b, abs=1e-9)


def test_flat_patch_and_bad_inputs():
    x, y = WeightedCentroid(1.5)(np.full((7, 7), 100.0))
    assert np.isnan(x) and np.isnan(y)
    with pytest.raises(InvalidInputError, match="square"):
        centroid_threshold(np.zeros((5, 6)))
    with pytest.raises(InvalidInputError, match="finite"):
        centroid_weighted(np.full((5, 5), np.nan))
    with pytest.raises(InvalidInputError, match="sigma"):
        WeightedCentroid(0.0)
    with pytest.raises(InvalidInputError, match="k must be finite"):
        ThresholdCentroid(np.inf)


# ----------------------------------------------------------------------------- measure_dots
def _image_with_dots(centres, shape=(60, 80)):
    img = np.full(shape, 64.0)
    for cx, cy in centres:
        x0, y0 = int(round(cx)) - 7, int(round(cy)) - 7
        img[y0 : y0 + 15, x0 : x0 + 15] += synthetic_patch(cx - x0, cy - y0, bg=0.0)
    return np.rint(img).astype(np.uint16)


def test_measure_dots_batch_equals_single_patches():
    centres = [(20.3, 15.6), (50.7, 20.2), (30.1, 44.9)]
    img = _image_with_dots(centres)
    pred = np.array(centres) + [[0.4, -0.3], [-0.2, 0.45], [0.0, 0.0]]
    for meth in (ThresholdCentroid(1.0), WeightedCentroid(1.8)):
        m = measure_dots(img, pred, half_window=6, centroid=meth)
        assert isinstance(m, DotMeasurement) and m.ok.all()
        for (px, py), got in zip(pred, m.xy):
            cx, cy = int(round(px)), int(round(py))
            patch = img[cy - 6 : cy + 7, cx - 6 : cx + 7]
            lx, ly = meth(patch)
            assert got == pytest.approx((cx - 6 + lx, cy - 6 + ly), abs=1e-12)
        assert (m.area > 0).all() and (m.flux > 0).all() and (m.peak > 1000).all()
        assert m.background == pytest.approx([64, 64, 64], abs=1)


def test_measure_dots_failures_carry_reasons():
    img = _image_with_dots([(20.3, 15.6)])
    m = measure_dots(img, [[20.3, 15.6], [2.0, 30.0], [np.nan, 3.0], [60.0, 40.0]], half_window=5,
                     centroid=WeightedCentroid(1.5))
    assert m.ok.tolist() == [True, False, False, False]
    assert m.reason.tolist()[:3] == ["ok", "window leaves the image", "prediction is not finite"]
    assert m.reason[3] in REASONS[3:]  # flat background: no signal
    assert np.isnan(m.xy[1:]).all()


def test_measure_dots_accepts_plain_callable():
    true = [(20.3, 15.6), (50.7, 20.2)]
    img = _image_with_dots(true)
    pred = [[20.0, 16.0], [51.0, 20.0]]
    a = measure_dots(img, pred, half_window=5, centroid=lambda p: centroid_threshold(p, k=1.0))
    b = measure_dots(img, pred, half_window=5, centroid=ThresholdCentroid(1.0))
    assert np.array_equal(a.xy, b.xy)
    for (px, py), got, (tx, ty) in zip(pred, a.xy, true):
        # full-image (x, y) = window origin + eq. (3)-(5) on the window, computed here
        win = img[int(py) - 5 : int(py) + 6, int(px) - 5 : int(px) + 6].astype(np.float64)
        lx, ly = _paper_centroid(win, 1.0)
        assert got == pytest.approx((px - 5 + lx, py - 5 + ly), abs=1e-9)
        assert abs(got[0] - tx) < 0.2 and abs(got[1] - ty) < 0.2  # the paper's bias: measured <= 0.12
        # the callable path's flux: the window's sum above its ring median (64 DN here)
        k = pred.index([px, py])
        assert a.background[k] == 64 and a.flux[k] == pytest.approx((win - 64).sum(), abs=1e-6)


def test_measure_dots_input_unchanged_and_invalid():
    img = _image_with_dots([(20.3, 15.6)])
    pred = np.array([[20.3, 15.6]])
    img0, pred0 = img.copy(), pred.copy()
    measure_dots(img, pred, half_window=5, centroid=WeightedCentroid())
    assert np.array_equal(img, img0) and np.array_equal(pred, pred0)
    with pytest.raises(InvalidInputError, match="half_window"):
        measure_dots(img, pred, half_window=0)
    with pytest.raises(InvalidInputError, match=r"\(N, 2\)"):
        measure_dots(img, np.zeros((3, 3)), half_window=3)
    with pytest.raises(InvalidInputError, match="dtype int32"):
        measure_dots(img.astype(np.int32), pred, half_window=3)
    with pytest.raises(InvalidInputError, match="centroider"):
        measure_dots(img, pred, half_window=3, centroid="weighted")


def test_large_coordinates():
    # a dot far from the origin: the local (centred) coordinates keep full precision
    img = np.full((40, 20000), 64, np.uint16)
    cx, cy = 19871.37, 21.62
    x0, y0 = int(round(cx)) - 7, int(round(cy)) - 7
    img[y0 : y0 + 15, x0 : x0 + 15] = np.rint(synthetic_patch(cx - x0, cy - y0)).astype(np.uint16)
    m = measure_dots(img, [[cx + 0.4, cy - 0.4]], half_window=6, centroid=WeightedCentroid(2.0))
    assert m.xy[0] == pytest.approx([cx, cy], abs=5e-3)  # 5e-3: DN rounding of the patch


# ----------------------------------------------------------------------------- simulator truth
@pytest.fixture(scope="module")
def sim_paper():
    rig, spec, clean = dot_capture("paper", 0.5, pitch=40, noise=False)  # 1920x1080 panel
    noisy = [dot_capture("paper", 0.5, s, pitch=40)[2].image for s in (1, 2)]
    fm = spec.fiducial_mask().ravel()
    truth = clean.dot_truth()[~fm]
    pred = truth + np.random.default_rng(5).uniform(-0.5, 0.5, truth.shape)
    return spec, rig, clean, noisy, truth, pred


def test_weighted_accuracy_on_simulator(sim_paper):
    # noise-free render (only the 12-bit DN rounding): per-dot max error <= 0.01 px (brief), mean
    # bias <= 0.002 px per axis over all 1292 ordinary dots; measured: max 0.0022, bias < 1e-4
    spec, rig, clean, noisy, truth, pred = sim_paper
    m = measure_dots(clean.image, pred, half_window=8, centroid=WeightedCentroid(2.0))
    assert m.ok.all()
    d = m.xy - truth
    assert np.hypot(*d.T).max() <= 0.01
    assert np.abs(d.mean(axis=0)).max() <= 0.002


def test_threshold_accuracy_on_simulator(sim_paper):
    # the paper's estimator: no mean bias over many dots (phases average out, |mean| <= 0.005 px),
    # but a per-dot pixel-phase error of RMS 0.05-0.12 px (hw 4-8; measured 0.08 at hw 6)
    spec, rig, clean, noisy, truth, pred = sim_paper
    m = measure_dots(clean.image, pred, half_window=6, centroid=ThresholdCentroid(1.0))
    assert m.ok.all()
    d = m.xy - truth
    rms = np.sqrt((d**2).sum(axis=1).mean())
    assert np.abs(d.mean(axis=0)).max() <= 0.005
    assert 0.03 <= rms <= 0.15


def _crlb(spec, rig, ph, truth, half=6):
    """Per-axis Cramér-Rao bound on a dot's x under shot + read noise, RMS over the dots."""
    dl = 0.02
    def exp_img(shift):
        r = preset_rig("paper", scale=0.5, shift_x=rig.shift_x + shift)
        return render_dot_capture(spec, r, noise=False, photometry=ph).expected.astype(np.float64)
    c0 = exp_img(0.0)
    dmu = (exp_img(dl) - exp_img(-dl)) / (2 * dl)
    var = ph.gain * np.maximum(c0 - ph.black_level, 0) + ph.read_noise**2 + 1 / 12
    fi = dmu**2 / var
    ci = np.rint(truth).astype(int)
    tot = np.array([fi[y - half : y + half + 1, x - half : x + half + 1].sum() for x, y in ci])
    return float(np.sqrt(np.mean(1 / tot)))


def test_weighted_scatter_near_shot_noise_limit(sim_paper):
    # scatter (std about the noise-free answer, x, 2 seeds x 1292 dots) within 1.5x the CRLB
    # (brief); measured 1.22x for sigma 2.0 at the default exposure
    spec, rig, clean, noisy, truth, pred = sim_paper
    lim = _crlb(spec, rig, Photometry(), truth)
    meth = WeightedCentroid(2.0)
    m0 = measure_dots(clean.image, pred, half_window=8, centroid=meth)
    dx = np.concatenate([measure_dots(im, pred, half_window=8, centroid=meth).xy[:, 0] - m0.xy[:, 0]
                         for im in noisy])
    assert np.isfinite(dx).all()
    assert dx.std() <= 1.5 * lim


# ----------------------------------------------------------------------------- invariants
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(cx=st.floats(6.0, 9.0), cy=st.floats(6.0, 9.0), dx=st.integers(-20, 20),
       dy=st.integers(-20, 20), weighted=st.booleans())
def test_integer_shift_equivariance(cx, cy, dx, dy, weighted):
    # moving the image content by whole pixels moves every centroid by exactly that much
    meth = WeightedCentroid(2.0) if weighted else ThresholdCentroid(1.0)
    img = np.full((60, 60), 64.0)
    img[20:35, 20:35] = synthetic_patch(cx, cy)
    shifted = np.roll(img, (dy, dx), axis=(0, 1))
    p = np.array([[27.0, 27.0]])
    a = measure_dots(img, p, half_window=7, centroid=meth).xy[0]
    b = measure_dots(shifted, p + [dx, dy], half_window=7, centroid=meth).xy[0]
    np.testing.assert_allclose(b - a, [dx, dy], atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(cx=st.floats(6.0, 8.0), cy=st.floats(6.0, 8.0))
def test_mirror_equivariance(cx, cy):
    # mirroring the patch mirrors the centroid: x -> (w - 1) - x (no built-in left/right bias)
    p = synthetic_patch(cx, cy)
    for f in (centroid_threshold, centroid_weighted):
        x, y = f(p)
        xm, ym = f(p[:, ::-1].copy())
        assert xm == pytest.approx(14 - x, abs=1e-9) and ym == pytest.approx(y, abs=1e-9)
