"""Tests of the dot-grid map models: CellBilinearMap, ParametricMap, SmoothMap.

Truth comes from :mod:`panelrectify.simulate`: exact dot positions ``rig(spec.dot_centers())``
plus Gaussian noise, and the rig's exact map at every panel pixel. Most tests use rigs at
``scale=0.25`` (panel 960×540, 24×13 dots at pitch 40); the accuracy targets are checked at full
size (panel 3840×2160, 96×54 dots), where they are defined.

Map errors are Euclidean camera-px errors divided by the rig's local magnification
``sqrt|det J|``, i.e. panel px (docs/conventions.md). "Inside the grid" is the rectangle of the
outermost dot centres; the "border strip" is the rest of the panel.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panelrectify.errors import InvalidInputError
from panelrectify.mapping import (
    CellBilinearMap,
    FailedEstimation,
    ParametricMap,
    SmoothMap,
)
from panelrectify.mapping import grid as map_grid
from panelrectify.pattern import DotGridSpec
from panelrectify.records import RejectedDot
from panelrectify.simulate import preset_rig

SCALE = 0.25
FULL = DotGridSpec.for_panel(width=3840, height=2160, pitch=40, dot=3)
SMALL = DotGridSpec.for_panel(width=960, height=540, pitch=40, dot=3)
NOISE = 0.02  # camera px, per axis: the detector's typical dot noise


def small_rig(kind: str):
    # the ripple period would scale to 175 camera px (3.4 dots) at scale 0.25: keep it at 700 px
    # so that the scaled grid samples the ripple as the full-size grid does
    extra = {"ripple_period": 700.0} if kind == "mustache" else {}
    return preset_rig(kind, scale=SCALE, **extra)


def dots(spec: DotGridSpec, rig, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    cam = rig(spec.dot_centers())
    if noise:
        cam = cam + np.random.default_rng(seed).normal(0.0, noise, cam.shape)
    return cam.reshape(spec.rows, spec.cols, 2)


def sample_points(spec: DotGridSpec, step: int, offset: float = 0.0):
    h, w = spec.panel_shape
    xs = np.arange(offset, w, step, dtype=np.float64)
    ys = np.arange(offset, h, step, dtype=np.float64)
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    x0, y0, x1, y1 = spec.grid_bounds()
    inside = (P[:, 0] >= x0) & (P[:, 0] <= x1) & (P[:, 1] >= y0) & (P[:, 1] <= y1)
    return P, inside


def panel_err(model, rig, P: np.ndarray) -> np.ndarray:
    """Euclidean map error at panel points, in panel px."""
    mag = np.sqrt(np.abs(np.linalg.det(rig.jacobian(P))))
    return np.sqrt(((model(P) - rig(P)) ** 2).sum(axis=1)) / mag


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


# ============================================================================ CellBilinearMap
def bilinear_truth(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    return np.stack([1.27 * x + 0.031 * y + 2.1e-6 * x * y + 25.7,
                     -0.022 * x + 1.26 * y - 1.3e-6 * x * y + 13.2], axis=1)


def test_bilinear_exact_on_bilinear_map():
    # a globally bilinear map is bilinear in every cell, so the model must reproduce it exactly
    cam = bilinear_truth(SMALL.dot_centers()).reshape(SMALL.rows, SMALL.cols, 2)
    m = CellBilinearMap.from_estimate(SMALL, cam)
    assert m, m
    P, _ = sample_points(SMALL, 7, 0.3)
    assert np.abs(m(P) - bilinear_truth(P)).max() < 1e-9  # max, camera px
    mx, my, valid = m.dense_map(SMALL.panel_shape, dtype=np.float64)
    assert valid.all() and mx.dtype == np.float64
    yy, xx = np.mgrid[0 : SMALL.panel_shape[0], 0 : SMALL.panel_shape[1]]
    t = bilinear_truth(np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64))
    assert np.abs(mx.ravel() - t[:, 0]).max() < 1e-9
    assert np.abs(my.ravel() - t[:, 1]).max() < 1e-9
    # float32 output: only rounding (ulp at ~1250 px is 1.2e-4)
    mx32, _, _ = m.dense_map(SMALL.panel_shape)
    assert mx32.dtype == np.float32 and np.abs(mx32.ravel() - t[:, 0]).max() < 2e-4


def test_bilinear_coefficients_are_the_papers_c1_to_c8():
    rig = small_rig("barrel")
    m = CellBilinearMap.from_estimate(SMALL, dots(SMALL, rig))
    c = m.coefficients()
    assert c.shape == (SMALL.rows - 1, SMALL.cols - 1, 8)
    j, i = 4, 7
    x = SMALL.origin_x + (i + 0.3) * SMALL.pitch_x
    y = SMALL.origin_y + (j + 0.8) * SMALL.pitch_y
    u = c[j, i, 0] * x + c[j, i, 1] * y + c[j, i, 2] * x * y + c[j, i, 3]
    v = c[j, i, 4] * x + c[j, i, 5] * y + c[j, i, 6] * x * y + c[j, i, 7]
    np.testing.assert_allclose(m([[x, y]])[0], [u, v], atol=1e-8)
    # and the cell passes exactly through its four corner dots
    corners = SMALL.dot_centers().reshape(SMALL.rows, SMALL.cols, 2)[j : j + 2, i : i + 2]
    np.testing.assert_allclose(m(corners.reshape(-1, 2)), dots(SMALL, rig)[j : j + 2, i : i + 2]
                               .reshape(-1, 2), atol=1e-9)


def test_bilinear_dense_map_equals_call_and_covers_the_border():
    rig = small_rig("mustache")
    m = CellBilinearMap.from_estimate(SMALL, dots(SMALL, rig, NOISE))
    mx, my, valid = m.dense_map(SMALL.panel_shape, dtype=np.float64)
    assert valid.all()  # every dot measured: the border strip is extrapolated and valid
    P, _ = sample_points(SMALL, 5)
    q = m(P)
    ix, iy = P[:, 0].astype(int), P[:, 1].astype(int)
    assert np.abs(mx[iy, ix] - q[:, 0]).max() < 1e-9
    assert np.abs(my[iy, ix] - q[:, 1]).max() < 1e-9


def test_bilinear_round_trip():
    rig = small_rig("fisheye")
    m = CellBilinearMap.from_estimate(SMALL, dots(SMALL, rig, NOISE))
    P, _ = sample_points(SMALL, 11, 0.37)
    back = m.inverse(m(P))
    assert np.isfinite(back).all()
    assert np.abs(back - P).max() < 1e-4  # max, panel px


@settings(max_examples=25, deadline=None)
@given(st.floats(0.9, 1.6), st.floats(-0.05, 0.05), st.floats(-3e-5, 3e-5),
       st.floats(-20.0, 20.0), st.floats(0.5, 959.5), st.floats(0.5, 539.5))
def test_bilinear_round_trip_property(s, shear, xy, t, px, py):
    def f(p):
        x, y = p[:, 0], p[:, 1]
        return np.stack([s * x + shear * y + xy * x * y + t, -shear * x + s * y + t], axis=1)

    m = CellBilinearMap.from_estimate(SMALL, f(SMALL.dot_centers()).reshape(SMALL.rows, SMALL.cols, 2))
    p = np.array([[px, py]])
    np.testing.assert_allclose(m(p), f(p), atol=1e-8)
    np.testing.assert_allclose(m.inverse(m(p)), p, atol=1e-6)


def test_bilinear_missing_dots_filled_and_border_row_invalid():
    rig = small_rig("paper")
    exact = dots(SMALL, rig)
    cam = exact.copy()
    rng = np.random.default_rng(3)
    lost = rng.random(cam.shape[:2]) < 0.05
    lost[0] = True  # the top dot row is out of view
    cam[lost] = np.nan
    m = CellBilinearMap.from_estimate(SMALL, cam)
    assert m
    # interior missing dots are filled from a local quadratic fit; on a smooth lens that is
    # within 0.01 camera px (max) of the truth
    filled = m.support & ~m.measured
    assert filled.sum() >= 0.8 * lost[1:].sum() and (filled <= lost).all()
    assert not m.support[0].any()
    assert np.abs(m.grid_xy[filled] - exact[filled]).max() < 0.01
    mx, my, valid = m.dense_map(SMALL.panel_shape)
    # pixels whose cell touches the lost top row (y < 59) are invalid and NaN, the rest valid
    y_row1 = int(SMALL.origin_y + SMALL.pitch_y)
    assert not valid[:y_row1].any() and np.isnan(mx[:y_row1]).all() and np.isnan(my[:y_row1]).all()
    assert valid[y_row1:].all() and np.isfinite(mx[y_row1:]).all()
    assert np.isnan(m([[100.0, 10.0]])).all()


def test_bilinear_degenerate_input():
    nan = np.full((SMALL.rows, SMALL.cols, 2), np.nan)
    r = CellBilinearMap.from_estimate(SMALL, nan)
    assert isinstance(r, FailedEstimation) and not r
    assert "all dots are missing" in r.reason
    cam = dots(SMALL, small_rig("paper"))
    sparse = np.full_like(cam, np.nan)
    sparse[::3, ::3] = cam[::3, ::3]  # isolated dots: no complete cell
    r = CellBilinearMap.from_estimate(SMALL, sparse)
    assert not r and "no cell of 4 neighbouring dots" in r.reason


@pytest.mark.parametrize("model", [CellBilinearMap, ParametricMap, SmoothMap])
def test_invalid_input_raises(model):
    cam = dots(SMALL, small_rig("paper"))
    with pytest.raises(InvalidInputError, match=r"camera_xy must have shape \(rows, cols, 2\)"):
        model.from_estimate(SMALL, cam.reshape(-1, 2))
    with pytest.raises(InvalidInputError, match=r"camera_xy must have shape"):
        model.from_estimate(SMALL, cam[:, :-1])
    bad = cam.copy()
    bad[2, 3, 0] = np.inf
    with pytest.raises(InvalidInputError, match="infinite"):
        model.from_estimate(SMALL, bad)
    with pytest.raises(InvalidInputError, match="sigma must be a scalar or an array"):
        model.from_estimate(SMALL, cam, sigma=np.ones(5))
    with pytest.raises(InvalidInputError, match="sigma must be finite and > 0"):
        model.from_estimate(SMALL, cam, sigma=0.0)
    with pytest.raises(InvalidInputError, match="spec must be a panelrectify.pattern.DotGridSpec"):
        model.from_estimate("spec", cam)
    m = model.from_estimate(SMALL, cam)
    with pytest.raises(InvalidInputError, match=r"must be an \(N, 2\) array"):
        m(np.zeros((3, 3)))
    with pytest.raises(InvalidInputError, match="panel_shape must be"):
        m.dense_map((540,))
    with pytest.raises(InvalidInputError, match="dtype must be float32 or float64"):
        m.dense_map(SMALL.panel_shape, dtype=np.int16)


def test_smooth_invalid_options():
    cam = dots(SMALL, small_rig("paper"))
    with pytest.raises(InvalidInputError, match="radial must be"):
        SmoothMap.from_estimate(SMALL, cam, radial="spline")
    with pytest.raises(InvalidInputError, match="orders must be"):
        SmoothMap.from_estimate(SMALL, cam, orders=(9,))
    with pytest.raises(InvalidInputError, match="lambdas must be"):
        SmoothMap.from_estimate(SMALL, cam, lambdas=[-1.0])
    m = SmoothMap.from_estimate(SMALL, cam)
    with pytest.raises(InvalidInputError, match="units must be"):
        m.map_uncertainty(np.zeros((1, 2)), units="mm")
    with pytest.raises(InvalidInputError, match="step must be a positive integer"):
        m.dense_map(SMALL.panel_shape, step=0)


@pytest.mark.parametrize("model", [CellBilinearMap, ParametricMap, SmoothMap])
def test_inputs_unchanged(model):
    cam = dots(SMALL, small_rig("barrel"), NOISE)
    cam[3, 4] = np.nan
    cam[5, 6, 1] = np.nan  # half-NaN dot: missing as a whole
    sigma = np.full(cam.shape[:2], NOISE)
    cam0, sigma0 = cam.copy(), sigma.copy()
    m = model.from_estimate(SMALL, cam, sigma=sigma)
    assert m
    np.testing.assert_array_equal(cam, cam0)
    np.testing.assert_array_equal(sigma, sigma0)
    P = np.array([[100.0, 200.0], [300.5, 17.25]])
    P0 = P.copy()
    q = m(P)
    m.inverse(q)
    np.testing.assert_array_equal(P, P0)


# ============================================================================ ParametricMap
def test_parametric_exact_on_a_lens_that_follows_its_polynomial():
    rig = small_rig("barrel")
    m = ParametricMap.from_estimate(SMALL, dots(SMALL, rig))
    assert m, m
    P, _ = sample_points(SMALL, 9, 0.5)
    # the rig is a homography plus OpenCV radial/tangential distortion: the model holds it
    assert panel_err(m, rig, P).max() < 1e-5  # max, panel px
    assert np.abs(m.inverse(m(P)) - P).max() < 1e-6


def test_parametric_degenerate():
    cam = dots(SMALL, small_rig("paper"))
    few = np.full_like(cam, np.nan)
    few[2:5, 2:8] = cam[2:5, 2:8]  # 18 dots
    r = ParametricMap.from_estimate(SMALL, few)
    assert not r and "at least 30 measured dots, got 18" in r.reason
    r = ParametricMap.from_estimate(SMALL, np.full_like(cam, np.nan))
    assert not r and "all dots are missing" in r.reason


# ============================================================================ SmoothMap
def test_smooth_exact_dots_small():
    # exact dots on a lens that no polynomial holds (ripple): the fit interpolates the dots and
    # the cubic spline between them is close to the truth
    rig = small_rig("mustache")
    m = SmoothMap.from_estimate(SMALL, dots(SMALL, rig))
    assert m, m
    P, inside = sample_points(SMALL, 3, 0.5)
    e = panel_err(m, rig, P)
    assert rms(e[inside]) < 0.002 and e[inside].max() < 0.01  # RMS / max, panel px
    assert rms(e[~inside]) < 0.02


def test_smooth_round_trip():
    rig = small_rig("fisheye")
    m = SmoothMap.from_estimate(SMALL, dots(SMALL, rig, NOISE))
    P, _ = sample_points(SMALL, 13, 0.41)
    back = m.inverse(m(P))
    assert np.isfinite(back).all()
    assert np.abs(back - P).max() < 1e-4  # max, panel px


def test_smooth_degenerate():
    cam = dots(SMALL, small_rig("paper"))
    r = SmoothMap.from_estimate(SMALL, np.full_like(cam, np.nan))
    assert not r and "all dots are missing" in r.reason
    three = np.full_like(cam, np.nan)
    three[4:7] = cam[4:7]  # 72 dots but only 3 rows
    r = SmoothMap.from_estimate(SMALL, three)
    assert not r and "spanning 4 rows and 4 columns; got 72 dots in 3 rows" in r.reason
    tiny = DotGridSpec.for_panel(width=160, height=160, pitch=40, dot=3)
    r = SmoothMap.from_estimate(tiny, np.zeros((tiny.rows, tiny.cols, 2)) + 5.0)
    assert not r and "at least 30 measured dots" in r.reason


def test_smooth_dense_map_matches_call():
    # the coarse-grid + cubic-spline evaluation of dense_map must not cost accuracy (< 0.001 px)
    rig = small_rig("mustache")
    m = SmoothMap.from_estimate(SMALL, dots(SMALL, rig, NOISE))
    mx, my, valid = m.dense_map(SMALL.panel_shape, dtype=np.float64)
    assert valid.all()
    P, _ = sample_points(SMALL, 1)
    q = m(P)
    d = np.maximum(np.abs(mx.ravel() - q[:, 0]), np.abs(my.ravel() - q[:, 1]))
    assert d.max() < 1e-4  # max over every pixel, camera px
    mx32, my32, _ = m.dense_map(SMALL.panel_shape)
    assert mx32.dtype == np.float32 and np.abs(mx32.ravel() - q[:, 0]).max() < 2e-4


def test_smooth_missing_dots():
    rig = small_rig("mustache")
    cam = dots(SMALL, rig, NOISE, seed=4)
    rng = np.random.default_rng(7)
    lost = rng.random(cam.shape[:2]) < 0.05
    lost[-1] = True  # the bottom dot row is out of view
    cam[lost] = np.nan
    m = SmoothMap.from_estimate(SMALL, cam)
    assert m, m
    assert int(m.measured.sum()) == int((~lost).sum())
    mx, my, valid = m.dense_map(SMALL.panel_shape)
    # last measured row; a pixel on a dot row belongs to the cell below it, here invalid
    y_last = int(SMALL.origin_y + (SMALL.rows - 2) * SMALL.pitch_y)
    assert not valid[y_last:].any() and np.isnan(mx[y_last:]).all()
    assert valid[:y_last].all()
    P, inside = sample_points(SMALL, 3, 0.5)
    ok = m.valid_points(P)
    e = panel_err(m, rig, P)
    # scaled grid: 24×13 dots, a third of them on the grid's edge where fewer neighbours average
    # the noise (and a lost row makes a new edge): RMS with 1.5x headroom over the full-size
    # target, p99 and max in proportion (measured: RMS 0.0103, p99 0.022, max 0.068)
    assert rms(e[ok & inside]) < 0.012
    assert np.percentile(e[ok & inside], 99) < 0.045
    assert e[ok & inside].max() < 0.1


def test_smooth_rejects_outliers():
    rig = small_rig("barrel")
    cam = dots(SMALL, rig, NOISE, seed=2)
    clean = SmoothMap.from_estimate(SMALL, cam)
    bad = cam.copy()
    hits = [(3, 5), (10, 8), (20, 2)]  # (i, j)
    for i, j in hits:
        bad[j, i] += [1.5, -1.0]
    m = SmoothMap.from_estimate(SMALL, bad)
    assert "3 rejected" in repr(m)
    assert sorted((r.i, r.j) for r in m.rejected) == sorted(hits)
    assert all(isinstance(r, RejectedDot) and (r.x, r.y) == tuple(bad[r.j, r.i]) and r.residual > 1.0
               for r in m.rejected)
    d = m.rejected[0].to_dict()  # the JSON report form
    assert set(d) == {"i", "j", "x", "y", "residual", "reason", "code"} and "exceeds" in d["reason"]
    assert d["code"] == "residual"
    json.dumps(d)
    P, inside = sample_points(SMALL, 5, 0.5)
    # after rejection the map is as good as without the outliers
    e, e0 = panel_err(m, rig, P), panel_err(clean, rig, P)
    assert rms(e[inside]) < 1.2 * rms(e0[inside]) + 1e-4


def test_smooth_uses_sigma_weights():
    # dots of one half are 5x noisier; telling the fit so must help
    rig = small_rig("paper")
    sig = np.full((SMALL.rows, SMALL.cols), NOISE)
    sig[:, SMALL.cols // 2 :] = 5 * NOISE
    rng = np.random.default_rng(11)
    cam = dots(SMALL, rig) + rng.normal(0, 1, (SMALL.rows, SMALL.cols, 2)) * sig[:, :, None]
    P, inside = sample_points(SMALL, 5, 0.5)
    e_w = rms(panel_err(SmoothMap.from_estimate(SMALL, cam, sigma=sig), rig, P)[inside])
    # (unweighted, the noisy half's tail looks like outliers against the median scale and some
    # of its dots are rejected)
    e_u = rms(panel_err(SmoothMap.from_estimate(SMALL, cam), rig, P)[inside])
    assert e_w < e_u


# barrel: CV keeps the lens model alone (λ = inf), so this checks the lens-fit propagation;
# mustache (ripple): the residual smoother is active (order 4), here with 5 % of dots missing
@pytest.mark.parametrize(("kind", "missing"), [("barrel", False), ("mustache", True)])
def test_smooth_uncertainty_matches_monte_carlo(kind, missing):
    rig = small_rig(kind)
    exact = dots(SMALL, rig)
    rng = np.random.default_rng(21)
    lost = (rng.random(exact.shape[:2]) < 0.05) if missing else np.zeros(exact.shape[:2], bool)
    P, inside = sample_points(SMALL, 10, 0.5)

    def draw() -> np.ndarray:
        c = exact + rng.normal(0.0, NOISE, exact.shape)
        c[lost] = np.nan
        return c

    m0 = SmoothMap.from_estimate(SMALL, draw())
    pred = m0.map_uncertainty(P, units="camera", per_axis=True)
    # Monte Carlo with the smoothing fixed at the first fit's choice (the propagation is for
    # fixed smoothing); 40 draws give each per-point σ to ±11 %, the RMS over points far better
    errs = np.array([
        SmoothMap.from_estimate(SMALL, draw(), orders=(m0.order,), lambdas=[m0.lam])(P) - rig(P)
        for _ in range(40)
    ])
    emp = errs.std(axis=0)
    ratio = rms(pred[inside]) / rms(emp[inside])
    assert 0.77 < ratio < 1.3, ratio  # predicted vs observed RMS σ agree within 30 %
    per_point = np.median(pred[inside] / emp[inside])
    assert 0.77 < per_point < 1.3, per_point
    # the shape variant interpolates the same numbers; panel units divide by the magnification
    grid = m0.map_uncertainty(SMALL.panel_shape, units="camera", per_axis=True)
    assert grid.shape == SMALL.panel_shape + (2,)
    iy, ix = P[:, 1].astype(int), P[:, 0].astype(int)
    np.testing.assert_allclose(grid[iy, ix], m0.map_uncertainty(
        np.stack([ix, iy], axis=1).astype(float), units="camera", per_axis=True), rtol=0.05)
    panel = m0.map_uncertainty(P[:5], per_axis=True)
    mag = np.sqrt(np.abs(np.linalg.det(m0.jacobian(P[:5]))))
    np.testing.assert_allclose(panel * mag[:, None], pred[:5], rtol=1e-9)
    # default: one number per pixel, the quadrature mean of the two axes, panel px
    scalar = m0.map_uncertainty(SMALL.panel_shape)
    assert scalar.shape == SMALL.panel_shape
    np.testing.assert_allclose(m0.map_uncertainty(P[:5]),
                               np.sqrt(0.5 * (panel**2).sum(axis=1)), rtol=1e-12)


@pytest.mark.parametrize("model", [CellBilinearMap, ParametricMap, SmoothMap])
def test_serialisation_round_trip(model):
    rig = small_rig("mustache")
    cam = dots(SMALL, rig, NOISE, seed=9)
    cam[4, 4] = np.nan
    m = model.from_estimate(SMALL, cam)
    arrays, params = m.to_arrays(), m.params()
    assert all(isinstance(v, np.ndarray) for v in arrays.values())
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(params)), **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as f:
        loaded = {k: f[k] for k in f.files if k != "meta"}
        params2 = json.loads(str(f["meta"]))
    m2 = model.from_arrays(loaded, params2, SMALL)
    P, _ = sample_points(SMALL, 17, 0.5)
    np.testing.assert_array_equal(m2(P), m(P))
    a, b = m.dense_map(SMALL.panel_shape), m2.dense_map(SMALL.panel_shape)
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)
    if model is SmoothMap:
        np.testing.assert_allclose(m2.map_uncertainty(P[:20]), m.map_uncertainty(P[:20]),
                                   rtol=1e-10)
    assert type(m).__name__ in repr(m2)
    with pytest.raises(InvalidInputError, match="expected"):
        model.from_arrays(loaded, {"model": "Other", "version": 1}, SMALL)
    with pytest.raises(InvalidInputError, match="lack"):
        model.from_arrays({}, params2, SMALL)
    broken = dict(loaded, measured=loaded["measured"][:-1])
    with pytest.raises(InvalidInputError, match="measured must have shape"):
        model.from_arrays(broken, params2, SMALL)


@pytest.mark.parametrize("name", ["panelrectify.mapping.bilinear", "panelrectify.mapping.smooth"])
def test_docstring_examples(name):
    import doctest
    import importlib

    res = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert res.failed == 0 and res.attempted > 0


def test_support_mask_rules():
    m = np.ones((6, 8), dtype=bool)
    m[2, 3] = False  # interior: bracketed
    m[0, :] = False  # whole border row: not fillable
    m[5, 7] = False  # lone corner with measured neighbours: fillable
    s = map_grid.support_mask(m)
    assert s[2, 3] and s[5, 7] and not s[0].any()


# ============================================================================ full size
@pytest.fixture(scope="module")
def full_points():
    # every 5th panel pixel in x and y (83k points in the grid, 10k in the border strip)
    return sample_points(FULL, 5, 0.0)


# targets in panel px (RMS, max inside the grid), dot noise 0.02 camera px
TARGETS = {"paper": (0.004, 0.02), "barrel": (0.008, 0.04), "mustache": (0.008, 0.04),
           "fisheye": (0.008, 0.04)}


@pytest.mark.parametrize("kind", ["paper", pytest.param("barrel", marks=pytest.mark.slow),
                                  pytest.param("mustache", marks=pytest.mark.slow), "fisheye"])
def test_full_size_accuracy_targets(kind, full_points):
    P, inside = full_points
    rig = preset_rig(kind)
    cam = dots(FULL, rig, NOISE, seed=1)
    sm = SmoothMap.from_estimate(FULL, cam)
    pm = ParametricMap.from_estimate(FULL, cam)
    bm = CellBilinearMap.from_estimate(FULL, cam)
    e_s, e_p, e_b = (panel_err(m, rig, P) for m in (sm, pm, bm))
    rms_t, max_t = TARGETS[kind]
    # RMS over ~320k pixels is stable across noise draws (±5 %). The max is not: it sits at a
    # grid corner, where the predicted 1-σ is ~3.6x the centre's (mustache: 0.013 vs 0.0036
    # panel px per axis); over 5 draws the mustache max was 0.021-0.041 (see the report)
    assert rms(e_s[inside]) <= rms_t, (kind, rms(e_s[inside]))
    assert e_s[inside].max() <= max_t, (kind, e_s[inside].max())
    assert rms(e_s[~inside]) <= 0.05  # border strip, RMS
    # never worse than the pure parametric fit (up to 5 % + 0.0002 px: which of two fits of the
    # same noise wins is itself noise), nor than the per-cell bilinear map
    assert rms(e_s[inside]) <= 1.05 * rms(e_p[inside]) + 2e-4
    assert rms(e_s[inside]) <= rms(e_b[inside])


def test_full_size_dense_map(full_points):
    rig = preset_rig("mustache")
    m = SmoothMap.from_estimate(FULL, dots(FULL, rig, NOISE, seed=2))
    mx, my, valid = m.dense_map(FULL.panel_shape)
    assert mx.shape == FULL.panel_shape and mx.dtype == np.float32 and valid.all()
    P, inside = full_points
    ix, iy = P[:, 0].astype(int), P[:, 1].astype(int)
    q = m(P)
    # the evaluation trick costs < 0.001 px; float32 rounding (ulp 2.4e-4 near 4000 px) included
    assert np.abs(mx[iy, ix] - q[:, 0]).max() < 1e-3
    assert np.abs(my[iy, ix] - q[:, 1]).max() < 1e-3
    mapped = np.stack([mx[iy, ix], my[iy, ix]], axis=1).astype(np.float64)
    mag = np.sqrt(np.abs(np.linalg.det(rig.jacobian(P))))
    e = np.sqrt(((mapped - rig(P)) ** 2).sum(axis=1)) / mag
    assert rms(e[inside]) <= 0.008 and e[inside].max() <= 0.04


def test_full_size_exact_dots():
    rig = preset_rig("barrel")
    m = SmoothMap.from_estimate(FULL, dots(FULL, rig))
    P, inside = sample_points(FULL, 23, 0.5)
    e = panel_err(m, rig, P)
    assert e.max() < 1e-4  # max, panel px: the lens model holds this rig exactly
    b = CellBilinearMap.from_estimate(FULL, dots(FULL, rig))
    eb = panel_err(b, rig, P)
    # the paper's per-cell map bends at every cell border even with exact dots (issue text:
    # ~0.02 px RMS under strong barrel)
    assert 0.01 < rms(eb[inside]) < 0.03
