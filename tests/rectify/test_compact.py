"""Tests of the compact map (panelrectify.rectify.CompactMap): patches against the model, the
kernel against the float64 reference, valid spans, fill, dtypes, the point evaluator, errors.

Models are fitted to the simulator's exact dot positions plus 0.02 camera px noise on rigs at
``scale=0.25`` (panel 960×540, 24×13 dots at pitch 40; camera 1224×688), the layout of
tests/mapping/test_models.py; the full-size figures are in bench/bench_rectify.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panelrectify.calibrate.calibration import Calibration
from panelrectify.errors import InvalidInputError
from panelrectify.mapping import CellBilinearMap, Homography, ParametricMap, SmoothMap
from panelrectify.pattern import DotGridSpec
from panelrectify.rectify import CompactMap, Remapper, Spans, compact_map
from panelrectify.simulate import preset_rig

SPEC = DotGridSpec.for_panel(width=960, height=540, pitch=40, dot=3)
MODELS = {"smooth": SmoothMap, "parametric": ParametricMap, "bilinear": CellBilinearMap}


def rig_for(lens: str):
    extra = {"ripple_period": 700.0} if lens == "mustache" else {}  # as tests/mapping/test_models.py
    return preset_rig(lens, scale=0.25, **extra)


def fitted(lens: str, kind: str, *, drop=None):
    rig = rig_for(lens)
    cam = rig(SPEC.dot_centers())
    cam = cam + np.random.default_rng(1).normal(0.0, 0.02, cam.shape)
    cam = cam.reshape(SPEC.rows, SPEC.cols, 2)
    if drop is not None:
        cam[drop] = np.nan
    return rig, MODELS[kind].from_estimate(SPEC, cam)


def every_pixel(shape, row_step=1):
    yy, xx = np.mgrid[0 : shape[0] : row_step, 0 : shape[1]].astype(np.float64)
    return np.stack([xx.ravel(), yy.ravel()], axis=1)


def image(shape, *, dtype=np.uint16, seed=0, channels=0, sharp=False):
    rng = np.random.default_rng(seed)
    full = shape + ((channels,) if channels else ())
    if sharp:
        f = rng.random(full) * 4095
    else:
        from scipy.ndimage import zoom

        small = rng.random((shape[0] // 8 + 2, shape[1] // 8 + 2) + full[2:])
        f = zoom(small, (shape[0] / small.shape[0], shape[1] / small.shape[1]) + (1,) * len(full[2:]),
                 order=3)[: shape[0], : shape[1]]
        f = (f - f.min()) / (f.max() - f.min()) * 4095
    if dtype == np.uint8:
        f = f / 16
    return (np.rint(f) if np.dtype(dtype).kind == "u" else f).astype(dtype)


@pytest.fixture(scope="module")
def barrel_smooth():
    rig, m = fitted("barrel", "smooth")
    return rig, m, compact_map(m, SPEC, rig.camera_shape)


# ---------------------------------------------------------------- patches against the model


@pytest.mark.parametrize(("lens", "kind"), [("barrel", "smooth"), ("fisheye", "smooth"),
                                            ("mustache", "smooth"), ("fisheye", "parametric"),
                                            ("mustache", "bilinear")])
def test_patches_match_the_model_at_every_pixel(lens, kind):
    rig, m = fitted(lens, kind)
    cm = compact_map(m, SPEC, rig.camera_shape)
    P = every_pixel(SPEC.panel_shape, row_step=3)  # every pixel of every 3rd row: 173k points
    e = np.abs(cm.points(P) - m(P)).max()
    # spline patches: built to 1e-5 camera px at the cell centres; measured max over these pixels
    # 1.1e-6 (mustache, 10 px knots) to 7.4e-6 (barrel, 40 px knots). The bilinear cells are the
    # model's own polynomials: measured 2e-12 px (rounding).
    assert e <= (1e-9 if kind == "bilinear" else 1e-5), cm.source
    # the kernels' positions (the dense export) are the same numbers, bit for bit
    mx, my, valid = cm.dense_map(dtype=np.float64)
    v = cm.points(P)
    assert valid.all()
    assert np.array_equal(mx[::3].ravel(), v[:, 0]) and np.array_equal(my[::3].ravel(), v[:, 1])


def test_homography_patches_and_support():
    H = Homography(np.array([[1.2, 0.02, 40.3], [-0.01, 1.21, 30.7], [2e-5, 1e-5, 1.0]]))
    cm = compact_map(H, SPEC, (700, 1250))
    P = every_pixel(SPEC.panel_shape)
    assert np.abs(cm.points(P) - H(P)).max() <= 5e-9  # measured 1.9e-9: a homography is smooth
    # a homography that maps a panel column behind the camera (w <= 0) cannot be patched
    behind = Homography(np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0 / 500, 0, 1.0]]))
    with pytest.raises(InvalidInputError, match="not finite everywhere on the panel"):
        compact_map(behind, SPEC, (700, 1250))


def test_jacobian_and_points_api(barrel_smooth):
    rig, m, cm = barrel_smooth
    rng = np.random.default_rng(4)
    P = np.stack([rng.uniform(0, 959, 300), rng.uniform(0, 539, 300)], axis=1)
    J, Jm = cm.jacobian(P), m.jacobian(P)
    # analytic patch derivatives against the model's (lens analytic + spline central differences)
    assert np.abs(J - Jm).max() <= 1e-5  # measured 3e-7 (1.25 camera px per panel px)
    assert np.isnan(cm.points([[np.nan, 3.0]])).all() and cm.points([2.0, 3.0]).shape == (1, 2)
    assert cm.valid_points([[5.0, 5.0], [-3.0, 5.0], [np.nan, 1.0]]).tolist() == [True, False, False]
    with pytest.raises(InvalidInputError, match=r"\(N, 2\) array of \(x, y\)"):
        cm.points(np.zeros((3, 3)))


# ---------------------------------------------------------------- kernel against the reference


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("channels", [0, 3])
def test_kernel_equals_reference(barrel_smooth, dtype, channels):
    rig, _, cm = barrel_smooth
    img = image(rig.camera_shape, dtype=dtype, channels=channels, sharp=True, seed=3)
    ref = cm.apply(img, backend="reference")
    res = cm.apply(img)
    assert res.dtype == np.float32 and res.shape == SPEC.panel_shape + ((channels,) if channels else ())
    ok = np.isfinite(ref)
    assert np.array_equal(ok, np.isfinite(res))
    # same float64 value, rounded once to float32: ≤ half an ulp below 4096 (1.22e-4 DN)
    assert np.abs(res[ok].astype(np.float64) - ref[ok]).max() <= 1.25e-4
    # uint16 output: same float64 value, same rounding → bit-identical
    assert np.array_equal(cm.apply(img, dtype=np.uint16), cm.apply(img, dtype=np.uint16, backend="reference"))


def test_reference_matches_independent_bilinear_at_the_model(barrel_smooth):
    rig, m, cm = barrel_smooth
    img = image(rig.camera_shape, dtype=np.float32, seed=5)
    P = every_pixel(SPEC.panel_shape)
    q = m(P)  # the model itself, not the patches
    x, y = q[:, 0], q[:, 1]
    hc, wc = rig.camera_shape
    x0 = np.clip(np.floor(x).astype(int), 0, wc - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, hc - 2)
    ax, ay = x - x0, y - y0
    f = img.astype(np.float64)
    truth = ((1 - ax) * (1 - ay) * f[y0, x0] + ax * (1 - ay) * f[y0, x0 + 1]
             + (1 - ax) * ay * f[y0 + 1, x0] + ax * ay * f[y0 + 1, x0 + 1]).reshape(SPEC.panel_shape)
    res = cm.apply(img)
    ok = np.isfinite(res)
    # the patches are within 1e-5 px of the model (7.4e-6 measured): the difference is the float32
    # rounding (≤ 1.22e-4 DN) plus the steepest gradient times 1e-5 px (measured 3.1e-3 DN where
    # this image's gradients reach ~400 DN/px)
    grad = max(np.abs(np.diff(f, axis=0)).max(), np.abs(np.diff(f, axis=1)).max())
    assert np.abs(res[ok] - truth[ok]).max() <= 1.25e-4 + 2 * grad * 1e-5


def test_uint16_output_rounds_and_clips(barrel_smooth):
    rig, _, cm = barrel_smooth
    img = image(rig.camera_shape, dtype=np.float32, seed=2) * 20 - 8000  # -8000 … 73900
    img[300, 600] = np.nan
    ref = cm.apply(img, backend="reference")
    u = cm.apply(img, dtype=np.uint16)
    ok = np.isfinite(ref)
    assert np.array_equal(u, cm.apply(img, dtype=np.uint16, backend="reference"))
    # rint of the float64 value; the float32 reference is within half its ulp (≤ 0.004 DN here)
    assert np.abs(u[ok] - np.clip(ref[ok], 0, 65535)).max() <= 0.51
    assert u.min() == 0 and u.max() == 65535
    assert 1 <= (np.isnan(ref) & cm.spans.mask()).sum() <= 4  # the NaN pixel's neighbours
    assert (u[np.isnan(ref)] == 0).all()  # NaN → 0, out of view → fill 0


# ---------------------------------------------------------------- spans, fill, partial view


def test_spans_are_support_and_inside_and_fill_is_written():
    # the camera sees only part of the panel (shifted by 300 px), a border row of dots is missing
    rig = preset_rig("barrel", scale=0.25, shift_x=300.0)
    cam = rig(SPEC.dot_centers()).reshape(SPEC.rows, SPEC.cols, 2)
    cam[-1] = np.nan
    m = SmoothMap.from_estimate(SPEC, cam)
    cm = compact_map(m, SPEC, rig.camera_shape)
    mx, my, support = m.dense_map(SPEC.panel_shape, dtype=np.float64)
    hc, wc = rig.camera_shape
    with np.errstate(invalid="ignore"):
        inside = (mx >= 0) & (mx <= wc - 1) & (my >= 0) & (my <= hc - 1)
    assert np.array_equal(cm.support.mask(), support)
    # the patches move positions by < 1e-5 px: only pixels within that of the edge may differ
    diff = cm.spans.mask() ^ (support & inside)
    assert diff.sum() <= 2
    assert 0.3 < cm.spans.mask().mean() < 0.9 and not support[-5:].any()
    img = image(rig.camera_shape, seed=7)
    out = cm.apply(img)
    assert np.array_equal(np.isnan(out), ~cm.spans.mask())
    assert (cm.apply(img, dtype=np.uint16, fill=7)[~cm.spans.mask()] == 7).all()
    assert (cm.apply(img, fill=-1.0)[~cm.spans.mask()] == -1).all()
    # the old dense-table path agrees (float32 map positions: ≤ 2.4e-4 px → ≤ 0.05 DN here)
    d = Remapper(*cm.dense_map(), rig.camera_shape)
    r = d.apply(img)
    both = np.isfinite(r) & np.isfinite(out)
    assert both.sum() >= 0.999 * cm.n_valid
    assert np.abs(r[both] - out[both]).max() <= 0.05


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.booleans(), min_size=7, max_size=7), min_size=1, max_size=6))
def test_spans_round_trip(rows):
    mask = np.array(rows, dtype=bool)
    s = Spans.from_mask(mask)
    assert np.array_equal(s.mask(), mask) and s.count() == mask.sum()
    assert (s.spans[:, 1] > s.spans[:, 0]).all()


def test_out_argument_inputs_unchanged_and_errors(barrel_smooth):
    rig, _, cm = barrel_smooth
    img = image(rig.camera_shape)
    img0 = img.copy()
    out = np.empty(SPEC.panel_shape, np.float32)
    assert cm.apply(img, out=out) is out and np.array_equal(img, img0)
    big = np.zeros(rig.camera_shape + (2,), np.uint16)
    big[..., 1] = img
    assert np.array_equal(cm.apply(big[..., 1]), out, equal_nan=True)  # a strided view works
    with pytest.raises(InvalidInputError, match="dtype float64, expected uint8, uint16 or float32"):
        cm.apply(img.astype(np.float64))
    with pytest.raises(InvalidInputError, match=r"image is 1223x688 px \(width x height\), expected 1224x688"):
        cm.apply(img[:, :-1])
    with pytest.raises(InvalidInputError, match="fill=1.5 cannot be stored in a uint16"):
        cm.apply(img, dtype=np.uint16, fill=1.5)
    with pytest.raises(InvalidInputError, match=r"out must have shape \(540, 960\)"):
        cm.apply(img, out=np.empty((5, 5), np.float32))
    with pytest.raises(InvalidInputError, match="backend='opencv' resamples dense maps only"):
        cm.apply(img, backend="opencv")
    with pytest.raises(InvalidInputError, match="step must be a positive number"):
        compact_map(cm, SPEC, rig.camera_shape, step=0)
    printed = DotGridSpec(cols=5, rows=4, pitch_x=10.0, pitch_y=10.0, origin_x=0.0, origin_y=0.0,
                          dot_size=2.0, unit="mm")
    with pytest.raises(InvalidInputError, match="needs a display pattern spec"):
        compact_map(cm, printed, rig.camera_shape)
    with pytest.raises(InvalidInputError, match="compact map arrays disagree"):
        CompactMap(cm.coef[:, :-1], cm.ox, cm.oy, cm.bx, cm.by, cm.support, SPEC.panel_shape, (9, 9))
    with pytest.raises(InvalidInputError, match="2\\*\\*31 pixels or more"):  # int32 indices
        CompactMap(cm.coef, cm.ox, cm.oy, cm.bx, cm.by, cm.support, SPEC.panel_shape, (46341, 46341))
    assert "bicubic spline patches every 40 px" in repr(cm) and cm.nbytes < 1_000_000


# ---------------------------------------------------------------- through the calibration


def test_calibration_rectify_uses_the_compact_map(monkeypatch):
    rig, m = fitted("fisheye", "smooth")
    cal = Calibration(spec=SPEC, method="smooth", camera_shape=rig.camera_shape, model=m,
                      H_cam_panel=Homography(np.eye(3)), camera_xy=np.full((SPEC.rows, SPEC.cols, 2), np.nan))
    img = image(rig.camera_shape, seed=11)

    def no_dense_tables(self):
        raise AssertionError("Calibration.rectify built the dense tables (Calibration.remapper)")

    with monkeypatch.context() as mp:  # no dense tables are built to rectify
        mp.setattr(Calibration, "remapper", no_dense_tables)
        res = cal.rectify(img)
    assert np.array_equal(res, cal.compact_map().apply(img), equal_nan=True)
    # the dense export is the same map: float32 rounding of the patches, the model's valid
    d = cal.dense_map()
    mx, my, valid = m.dense_map(SPEC.panel_shape)
    assert np.array_equal(d.valid, valid)
    assert np.nanmax(np.abs(d.map_x - mx)) <= 5e-4 and np.nanmax(np.abs(d.map_y - my)) <= 5e-4
    # "opencv" needs dense maps: it goes through the remapper; float32 maps → ≤ 0.05 DN here
    cv = cal.rectify(img, backend="opencv")
    ok = np.isfinite(cv) & np.isfinite(res)
    assert ok.mean() > 0.99 and np.abs(cv[ok] - res[ok]).max() <= 0.05
    u = cal.rectify(img, dtype="uint16", fill=3)
    assert u.dtype == np.uint16 and (u[np.isnan(res)] == 3).all()
