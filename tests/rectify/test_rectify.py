"""Tests of panelrectify.rectify: backend parity, edges, fill, dtypes, OpenCV limits, streaming."""

from __future__ import annotations

import doctest
from pathlib import Path

import numpy as np
import pytest
import tifffile
from hypothesis import given, settings
from hypothesis import strategies as st

from panelrectify.errors import InvalidInputError
from panelrectify.io import read_image, write_image
from panelrectify.rectify import Remapper, available_backends, get_backend, rectify_files

CAM = (260, 420)  # (H, W) scaled-down camera
PANEL = (200, 300)  # (H, W) scaled-down panel

# The exact path's tolerance: max |error| ≤ 1e-3 DN over every valid pixel (worst case, not RMS,
# because one wrong pixel is a wrong defect). For 12-bit data (< 4096 DN) the float32 output's
# own rounding is ≤ 1.22e-4 DN, so 1e-3 leaves room only for arithmetic bugs of < 0.001 DN.
EXACT_DN = 1e-3


def smooth_map(panel=PANEL, cam=CAM, *, dtype=np.float32):
    """A smooth panel → camera map (scale, roll, perspective, barrel) with non-integer offsets."""
    hp, wp = panel
    hc, wc = cam
    y, x = np.mgrid[0:hp, 0:wp].astype(np.float64)
    u = (x - (wp - 1) / 2) / wp
    v = (y - (hp - 1) / 2) / wp
    s, th = 1.17 * wp, 0.013
    w = 1 + 0.02 * u + 0.01 * v
    X = (s * np.cos(th) * u - s * np.sin(th) * v) / w
    Y = (s * np.sin(th) * u + s * np.cos(th) * v) / w
    k = 1 - 0.04 * (X**2 + Y**2) / (wc / 2) ** 2
    return (X * k + (wc - 1) / 2 - 0.37).astype(dtype), (Y * k + (hc - 1) / 2 + 0.23).astype(dtype)


def smooth_image(cam=CAM, *, dtype=np.uint16, channels=0, seed=0, sharp=False):
    """Random 12-bit data (0…4095), smooth (or, with sharp=True, per-pixel noise: worst case)."""
    rng = np.random.default_rng(seed)
    shape = cam + ((channels,) if channels else ())
    if sharp:
        f = rng.random(shape) * 4095
    else:
        from scipy.ndimage import zoom

        small = rng.random((cam[0] // 8 + 2, cam[1] // 8 + 2) + shape[2:])
        f = zoom(small, (cam[0] / small.shape[0], cam[1] / small.shape[1]) + (1,) * len(shape[2:]),
                 order=3)[: cam[0], : cam[1]]
        f = (f - f.min()) / (f.max() - f.min()) * 4095
    if dtype == np.uint8:
        f = f / 16
    return (np.rint(f) if np.dtype(dtype).kind == "u" else f).astype(dtype)


def truth_bilinear(img, mx, my):
    """Independent float64 bilinear (weights form, straight from the map; NaN outside [0, W-1])."""
    img = img.astype(np.float64)
    if img.ndim == 2:
        img = img[..., None]
    h, w = img.shape[:2]
    x = np.asarray(mx, np.float64)
    y = np.asarray(my, np.float64)
    ok = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    xs, ys = np.where(ok, x, 0), np.where(ok, y, 0)
    x0 = np.clip(np.floor(xs).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(ys).astype(int), 0, h - 2)
    ax, ay = (xs - x0)[..., None], (ys - y0)[..., None]
    v = ((1 - ax) * (1 - ay) * img[y0, x0] + ax * (1 - ay) * img[y0, x0 + 1]
         + (1 - ax) * ay * img[y0 + 1, x0] + ax * ay * img[y0 + 1, x0 + 1])
    v[~ok] = np.nan
    return v[..., 0] if v.shape[-1] == 1 and np.ndim(mx) == 2 and img.shape[2] == 1 else v


@pytest.fixture(scope="module")
def rig():
    mx, my = smooth_map()
    valid = np.ones(PANEL, bool)
    valid[:10, :25] = False  # a corner with no source
    return mx, my, valid, Remapper(mx, my, valid, CAM)


def max_err(a, b, mask):
    return float(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))[mask].max())


# ---------------------------------------------------------------- parity


def test_backend_registry_names_working_backends(rig):
    """Each registered name gets its own backend, and each agrees with the independent bilinear
    truth to the exact tolerance (float32 out; OpenCV measured 2.4e-4 DN); 'auto' is numba."""
    mx, my, _, r = rig
    names = available_backends()
    assert {"reference", "numba", "opencv", "cuda"} <= set(names)
    img = smooth_image(seed=4)
    truth = truth_bilinear(img, mx, my)
    for name in set(names) - {"cuda"}:  # cuda: compact maps only, tests/rectify/test_gpu.py
        assert get_backend(name).name == name
        assert max_err(r.apply(img, backend=name), truth, r.valid) <= EXACT_DN, name
    assert get_backend("auto") is get_backend("numba")
    with pytest.raises(InvalidInputError, match=r"backend='vulkan' is not a known backend; use one of 'auto', "):
        get_backend("vulkan")


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("channels", [0, 3])
def test_numba_and_reference_match_independent_truth(rig, dtype, channels):
    mx, my, valid, r = rig
    img = smooth_image(dtype=dtype, channels=channels, seed=3)
    truth = truth_bilinear(img, mx, my)
    mask = r.valid if not channels else r.valid[..., None].repeat(channels, -1)
    for backend in ("reference", "numba"):
        res = r.apply(img, backend=backend)
        assert res.dtype == np.float32 and res.shape == PANEL + ((channels,) if channels else ())
        assert max_err(res, truth, mask) <= EXACT_DN, backend
        assert np.isnan(res[~mask]).all()


def test_numba_exact_on_worst_case_sharp_image(rig):
    # per-pixel noise: gradients up to 4095 DN/px, where any position error would show
    _, _, _, r = rig
    img = smooth_image(sharp=True, seed=5)
    ref = r.apply(img, backend="reference")
    res = r.apply(img, backend="numba")
    assert max_err(res, ref, r.valid) <= 1.25e-4  # half an ulp of float32 below 4096
    # uint16 output: same float64 value, same rounding → bit-identical
    assert np.array_equal(r.apply(img, backend="numba", dtype=np.uint16),
                          r.apply(img, backend="reference", dtype=np.uint16))


def test_uint16_output_rounds_and_clips(rig):
    mx, my, valid, r = rig
    img = smooth_image(dtype=np.float32, seed=2) * 20 - 8000  # values from -8000 to 73900
    truth = truth_bilinear(img, mx, my)
    expect = np.clip(np.rint(truth), 0, 65535)
    for backend in ("reference", "numba"):
        res = r.apply(img, backend=backend, dtype=np.uint16)
        assert res.dtype == np.uint16
        # the truth's own float64 error (≈1e-11 DN) can flip a tie; allow one such pixel in 10^4
        diff = np.abs(res.astype(np.float64) - expect)[r.valid]
        assert diff.max() <= 1 and (diff > 0).mean() < 1e-4
        assert res[r.valid].min() == 0 and res[r.valid].max() == 65535  # clipping happened
        assert (res[~r.valid] == 0).all()


def test_nan_input_pixels(rig):
    _, _, _, r = rig
    img = smooth_image(dtype=np.float32)
    img[130, 210] = np.nan  # near the image centre: sampled
    f = r.apply(img, backend="numba")
    u = r.apply(img, backend="numba", dtype=np.uint16)
    hit = np.isnan(f) & r.valid
    assert 1 <= hit.sum() <= 4  # the panel pixels whose 2×2 neighbourhood holds it
    assert (u[hit] == 0).all()  # uint16 output: NaN → 0, documented


# ---------------------------------------------------------------- valid, fill, edges


def test_fill_values(rig):
    _, _, valid, r = rig
    img = smooth_image()
    assert not r.valid[~valid].any()
    assert np.isnan(r.apply(img)[~valid]).all()
    assert (r.apply(img, fill=-1.0)[~valid] == -1).all()
    assert (r.apply(img, dtype=np.uint16)[~valid] == 0).all()
    assert (r.apply(img, dtype=np.uint16, fill=7)[~valid] == 7).all()
    assert (r.apply(img, dtype="uint16", fill=7.0, backend="opencv")[~valid] == 7).all()
    with pytest.raises(InvalidInputError, match=r"fill=1\.5 cannot be stored in a uint16"):
        r.apply(img, dtype=np.uint16, fill=1.5)
    with pytest.raises(InvalidInputError, match="integer in \\[0, 65535\\]"):
        r.apply(img, dtype=np.uint16, fill=70000)
    with pytest.raises(InvalidInputError, match="fill=nan"):
        r.apply(img, dtype=np.uint16, fill=np.nan)


def test_nan_map_entries_are_invalid():
    mx, my = smooth_map()
    mx[50, 60] = np.nan
    my[70, 80] = np.nan
    r = Remapper(mx, my, None, CAM)
    assert not r.valid[50, 60] and not r.valid[70, 80] and r.valid.sum() == mx.size - 2
    for backend in ("reference", "numba", "opencv"):
        res = r.apply(smooth_image(), backend=backend)
        assert np.isnan(res[50, 60]) and np.isnan(res[70, 80])
        assert np.isfinite(res[r.valid]).all()


def test_edge_samples():
    h, w = CAM
    img = smooth_image(sharp=True)
    xs = np.array([[0.0, w - 1.0, -0.25, w - 1 + 1e-3, 5.5, 5.5, -1e-4, 17.25]], np.float32)
    ys = np.array([[0.0, h - 1.0, 3.0, 3.0, h - 1.0, h - 1 + 0.3, 4.0, -0.5]], np.float32)
    r = Remapper(xs, ys, None, CAM)
    # only samples with the whole 2×2 neighbourhood in the image are valid (documented choice)
    assert r.valid.tolist() == [[True, True, False, False, True, False, False, False]]
    assert r.n_outside == 5
    for backend in ("reference", "numba", "opencv"):
        res = r.apply(img, backend=backend)
        assert res[0, 0] == img[0, 0] and res[0, 1] == img[h - 1, w - 1]
        assert abs(res[0, 4] - (img[h - 1, 5] / 2 + img[h - 1, 6] / 2)) <= 2.5e-4
        assert np.isnan(res[0, [2, 3, 5, 6, 7]]).all()


def test_float64_map_uses_its_fractions():
    mx, my = smooth_map(dtype=np.float64)
    r = Remapper(mx, my, None, CAM)
    img = smooth_image(sharp=True)
    truth = truth_bilinear(img, mx, my)  # at the float64 positions, not the float32-rounded ones
    # the float32 fraction is within 3e-8 px of the float64 one: ≤ 4095 DN/px × 3e-8 px + rounding
    assert max_err(r.apply(img), truth, r.valid) <= EXACT_DN


# ---------------------------------------------------------------- OpenCV, pinned


def test_opencv_parity_and_measured_error(rig):
    mx, my, _, r = rig
    img = smooth_image(sharp=True)
    ref = r.apply(img, backend="reference")
    # float32 output: OpenCV 5.1 interpolates float32 images at unquantised float-map positions
    # in float32 arithmetic: measured ≤ 2.4e-4 DN at full size; stated tolerance 1e-3 DN.
    assert max_err(r.apply(img, backend="opencv"), ref, r.valid) <= EXACT_DN
    # uint16 output: OpenCV rounds to whole DN (plus a sliver: 0.5002 DN measured); ≤ 1 DN.
    u = r.apply(img, backend="opencv", dtype=np.uint16)
    e = max_err(u, ref, r.valid)
    assert 0.49 < e <= 1.0


def test_opencv_quantisation_is_what_docs_say():
    """Pins the numbers in docs/backends.md: if OpenCV changes, this test says so."""
    import cv2

    k = np.arange(1025, dtype=np.float32)
    mx = np.repeat((10 + k / 1024)[None, :], 2, axis=0).astype(np.float32)
    my = np.ones_like(mx)
    ramp = np.tile(np.arange(64, dtype=np.float32), (4, 1))
    flags = dict(interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    # fixed-point maps: positions quantised to 1/32 px (INTER_TAB_SIZE): 33 levels over 1 px
    m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    fixed = cv2.remap(ramp, m1, m2, **flags)[0]
    assert len(np.unique(fixed)) == 33
    assert np.abs(fixed - mx[0]).max() == pytest.approx(1 / 64)
    # float maps with a float32 image: not quantised in OpenCV 5.1 (4.x: 33 levels)
    flt = cv2.remap(ramp, mx, my, **flags)[0]
    assert len(np.unique(flt)) == 1025
    # ... but with a float64 image they are
    assert len(np.unique(cv2.remap(ramp.astype(np.float64), mx, my, **flags)[0])) == 33
    # uint16 output is rounded to whole DN: error up to 0.5 DN on a 1000 DN/px ramp
    r16 = cv2.remap((ramp * 1000).astype(np.uint16), mx, my, **flags)[0].astype(np.float64)
    assert np.abs(r16 - mx[0] * 1000.0).max() == pytest.approx(0.5, abs=0.01)
    # fixed-point maps on a realistic image are far off the exact path's tolerance
    img = smooth_image(sharp=True)
    fmx, fmy = smooth_map()
    a, b = cv2.convertMaps(fmx, fmy, cv2.CV_16SC2)
    res = cv2.remap(img.astype(np.float32), a, b, **flags)
    assert np.nanmax(np.abs(res - truth_bilinear(img, fmx, fmy))) > 100 * EXACT_DN


def test_opencv_size_limit():
    import cv2

    flags = dict(interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    tiny = np.zeros((1, 4), np.float32)
    cv2.remap(np.zeros((2, 32766), np.uint16), tiny, tiny, **flags)  # 32766 works
    with pytest.raises(cv2.error, match="SHRT_MAX"):
        cv2.remap(np.zeros((2, 32767), np.uint16), tiny, tiny, **flags)
    r = Remapper(tiny + 3, tiny, None, (2, 32767))
    img = np.zeros((2, 32767), np.uint16)
    with pytest.raises(InvalidInputError, match="every side <= 32766 px; use backend='numba'"):
        r.apply(img, backend="opencv")
    assert (r.apply(img, backend="numba") == 0).all()


# ---------------------------------------------------------------- arguments


def test_inputs_unchanged_and_out_argument(rig):
    mx, my, valid, _ = rig
    mx0, my0, v0 = mx.copy(), my.copy(), valid.copy()
    r = Remapper(mx, my, valid, CAM)
    img = smooth_image()
    img0 = img.copy()
    out = np.full(PANEL, 5.0, np.float32)
    for backend in ("reference", "numba", "opencv"):
        assert r.apply(img, out=out, backend=backend) is out
    assert np.array_equal(img, img0) and np.array_equal(mx, mx0) and np.array_equal(my, my0)
    assert np.array_equal(valid, v0)
    # non-contiguous view input
    big = np.zeros(CAM + (2,), np.uint16)
    big[..., 1] = img
    assert np.array_equal(r.apply(big[..., 1]), r.apply(img), equal_nan=True)


def test_argument_errors(rig):
    mx, my, valid, r = rig
    img = smooth_image()
    with pytest.raises(InvalidInputError, match="dtype float64, expected uint8, uint16 or float"):
        r.apply(img.astype(np.float64))
    with pytest.raises(InvalidInputError, match="dtype int32"):
        r.apply(img.astype(np.int32))
    with pytest.raises(InvalidInputError,
                       match=r"image is 419x260 px \(width x height\), expected 420x260"):
        r.apply(img[:, :-1])
    with pytest.raises(InvalidInputError, match="must be a numpy array, got list"):
        r.apply(img.tolist())
    with pytest.raises(InvalidInputError, match="expected a mono"):
        r.apply(img[None, :, :, None])
    with pytest.raises(InvalidInputError, match="dtype must be numpy.float32 or numpy.uint16"):
        r.apply(img, dtype=np.int8)
    with pytest.raises(InvalidInputError, match="backend='gpu' is not a known backend"):
        r.apply(img, backend="gpu")
    with pytest.raises(InvalidInputError, match=r"out must have shape \(200, 300\) and dtype"):
        r.apply(img, out=np.empty((10, 10), np.float32))
    with pytest.raises(InvalidInputError, match="map_y has shape"):
        Remapper(mx, my[:-1], None, CAM)
    with pytest.raises(InvalidInputError, match="map_x must be float32 or float64"):
        Remapper(mx.astype(np.int32), my, None, CAM)
    with pytest.raises(InvalidInputError, match="valid must be a boolean array"):
        Remapper(mx, my, valid.astype(np.uint8), CAM)
    with pytest.raises(InvalidInputError, match="camera_shape must be"):
        Remapper(mx, my, valid, (260,))
    with pytest.raises(InvalidInputError, match="camera_shape must be"):
        Remapper(mx, my, valid, (260.5, 420))
    assert "panel 300x200 px <- camera 420x260 px" in repr(r)
    assert get_backend("auto").name == "numba"


def test_docstring_examples_run():
    import panelrectify.rectify.remapper as mod

    res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0


# ---------------------------------------------------------------- streaming


def _write_inputs(folder: Path, n: int = 3, bad: dict[int, str] | None = None) -> list[Path]:
    folder.mkdir(exist_ok=True)
    paths = []
    for i in range(n):
        suffix = (bad or {}).get(i, ".tif")
        img = smooth_image(seed=10 + i)
        if suffix.startswith("wrongsize"):
            img = img[:-1]
            suffix = suffix[len("wrongsize"):]
        p = folder / f"cap{i}{suffix}"
        write_image(p, img) if suffix != ".npy" else np.save(p, img)
        paths.append(p)
    return paths


def test_rectify_files_writes_each_result(rig, tmp_path):
    _, _, _, r = rig
    inputs = _write_inputs(tmp_path / "in", 4)
    out = rectify_files(r, inputs, tmp_path / "out", dtype="uint16", progress=False)
    assert [p.name for p in out] == ["cap0.tiff", "cap1.tiff", "cap2.tiff", "cap3.tiff"]
    for p_in, p_out in zip(inputs, out):
        got = read_image(p_out)
        assert got.dtype == np.uint16
        assert np.array_equal(got, r.apply(read_image(p_in), dtype=np.uint16))
    outf = rectify_files(r, inputs[:2], tmp_path / "outf", progress=False)
    # float32 output holds NaN fill: read it with tifffile (read_image refuses NaN pixels)
    got = tifffile.imread(outf[1])
    assert got.dtype == np.float32
    assert np.array_equal(got, r.apply(read_image(inputs[1])), equal_nan=True)


def test_rectify_files_wrong_size_named_before_anything_is_written(rig, tmp_path):
    _, _, _, r = rig
    inputs = _write_inputs(tmp_path / "in", 3, bad={2: "wrongsize.tif"})
    with pytest.raises(InvalidInputError, match=r"cap2\.tif' is 420x259 px .* expected 420x260"):
        rectify_files(r, inputs, tmp_path / "out", progress=False)
    assert list((tmp_path / "out").glob("*")) == []


def test_rectify_files_bad_file_found_while_streaming(rig, tmp_path):
    _, _, _, r = rig
    # a PNG's size is only known once it is read: earlier outputs are complete, nothing partial
    inputs = _write_inputs(tmp_path / "in", 3, bad={1: "wrongsize.png"})
    with pytest.raises(InvalidInputError, match=r"cap1\.png' is 420x259 px"):
        rectify_files(r, inputs, tmp_path / "out", progress=False)
    left = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert left in ([], ["cap0.tiff"])  # no temporary or partial file
    if left:
        assert np.array_equal(tifffile.imread(tmp_path / "out" / "cap0.tiff"),
                              r.apply(read_image(inputs[0])), equal_nan=True)


def test_rectify_files_argument_errors(rig, tmp_path):
    _, _, _, r = rig
    inputs = _write_inputs(tmp_path / "in", 2)
    twin = tmp_path / "in" / "cap0.npy"
    np.save(twin, smooth_image())
    with pytest.raises(InvalidInputError, match="would both be written to"):
        rectify_files(r, [inputs[0], twin], tmp_path / "out", progress=False)
    with pytest.raises(InvalidInputError, match="missing.tif' does not exist"):
        rectify_files(r, [tmp_path / "missing.tif"], tmp_path / "out", progress=False)
    with pytest.raises(InvalidInputError, match="camera_shape"):
        rectify_files(r, inputs, tmp_path / "out", camera_shape=(10, 10), progress=False)
    with pytest.raises(InvalidInputError, match="dtype must be numpy.float32 or numpy.uint16"):
        rectify_files(r, inputs, tmp_path / "out", dtype="int8", progress=False)
    with pytest.raises(InvalidInputError, match="fill=0.5 cannot be stored"):
        rectify_files(r, inputs, tmp_path / "out", dtype="uint16", fill=0.5, progress=False)
    assert not any((tmp_path / "out").glob("*"))


def test_rectify_files_progress_bar(rig, tmp_path, capsys):
    _, _, _, r = rig
    inputs = _write_inputs(tmp_path / "in", 2)
    rectify_files(r, inputs, tmp_path / "out")  # progress=None: stderr is not a terminal here
    assert capsys.readouterr().err == ""
    rectify_files(r, inputs, tmp_path / "out2", progress=True)
    err = capsys.readouterr().err
    assert "2/2" in err and err.endswith("\n")


# ---------------------------------------------------------------- full size


def test_full_size_parity():
    """The real case: 4896×2752 uint16 → 3840×2160 float32, every pixel within 1e-3 DN."""
    cam, panel = (2752, 4896), (2160, 3840)
    mx, my = smooth_map(panel, cam)
    r = Remapper(mx, my, None, cam)
    assert r.valid.all()
    img = smooth_image(cam, sharp=True, seed=9)
    ref = r.apply(img, backend="reference")
    res = r.apply(img, backend="numba")
    assert max_err(res, ref, r.valid) <= 1.25e-4  # half an ulp of float32 below 4096


def test_opencv_colour_parity(rig):
    _, _, _, r = rig
    img = smooth_image(channels=3, seed=4)
    ref = r.apply(img, backend="reference")
    mask = r.valid[..., None].repeat(3, -1)
    assert max_err(r.apply(img, backend="opencv"), ref, mask) <= EXACT_DN
    assert np.isnan(r.apply(img, backend="opencv")[~mask]).all()


@settings(max_examples=30, deadline=None)
@given(
    a=st.floats(0.5, 2.0), b=st.floats(-0.3, 0.3), c=st.floats(-0.3, 0.3), d=st.floats(0.5, 2.0),
    tx=st.floats(-20.0, 60.0), ty=st.floats(-20.0, 60.0), seed=st.integers(0, 2**16),
)
def test_numba_equals_reference_on_random_affine_maps(a, b, c, d, tx, ty, seed):
    # property: for any affine map (partly outside the image) the fast path is the reference
    yy, xx = np.mgrid[0:23, 0:37].astype(np.float64)
    mx = (a * xx + b * yy + tx).astype(np.float32)
    my = (c * xx + d * yy + ty).astype(np.float32)
    r = Remapper(mx, my, None, (50, 70))
    img = smooth_image((50, 70), sharp=True, seed=seed)
    f_ref, f_nb = r.apply(img, backend="reference"), r.apply(img, backend="numba")
    assert np.array_equal(np.isnan(f_ref), ~r.valid) and np.array_equal(np.isnan(f_nb), ~r.valid)
    if r.n_valid:
        assert max_err(f_nb, f_ref, r.valid) <= 1.25e-4
        assert max_err(f_nb, truth_bilinear(img, mx, my), r.valid) <= EXACT_DN
    assert np.array_equal(r.apply(img, backend="numba", dtype=np.uint16),
                          r.apply(img, backend="reference", dtype=np.uint16))


# ---------------------------------------------------------------- rectify_file (rectify and batch)


def _homography_calibration():
    from panelrectify import DotGridSpec
    from panelrectify.calibrate.calibration import Calibration
    from panelrectify.mapping import Homography

    spec = DotGridSpec.for_panel(width=PANEL[1], height=PANEL[0], pitch=20, dot=3)
    H = Homography(np.array([[1.3, 0.013, 38.4], [-0.012, 1.16, 14.6], [2e-5, 1e-5, 1.0]]))
    cam = H(spec.dot_centers()).reshape(spec.rows, spec.cols, 2)
    return Calibration(spec=spec, method="global", camera_shape=CAM, model=H, H_cam_panel=H,
                       camera_xy=cam, report={})


def test_rectify_file_is_calibration_rectify_written_atomically(tmp_path):
    from panelrectify.rectify import output_path, rectify_file

    calib = _homography_calibration()
    src = _write_inputs(tmp_path / "in", 1)[0]
    (tmp_path / "out").mkdir()
    got = rectify_file(calib, src, tmp_path / "out")
    assert got == output_path(src, tmp_path / "out") == tmp_path / "out" / "cap0.tiff"
    want = calib.rectify(read_image(src))
    assert np.isnan(want).any()  # the map leaves the capture at a corner: NaN fill is checked
    assert np.array_equal(tifffile.imread(got), want, equal_nan=True)
    got16 = rectify_file(calib, src, tmp_path / "out", dtype="uint16", fill=9)  # rewrites in place
    assert np.array_equal(tifffile.imread(got16), calib.rectify(read_image(src), dtype="uint16", fill=9))
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["cap0.tiff"]


def test_rectify_file_refusals_write_nothing(tmp_path):
    from panelrectify.rectify import rectify_file

    calib = _homography_calibration()
    ok, small = _write_inputs(tmp_path / "in", 2, bad={1: "wrongsize.tif"})
    (tmp_path / "out").mkdir()
    with pytest.raises(InvalidInputError, match=r"cap1\.tif' is 420x259 px .* expected 420x260"):
        rectify_file(calib, small, tmp_path / "out")
    with pytest.raises(InvalidInputError, match="dtype must be 'float32' or 'uint16', got 'int8'"):
        rectify_file(calib, ok, tmp_path / "out", dtype="int8")
    with pytest.raises(InvalidInputError, match="fill=0.5 cannot be stored"):
        rectify_file(calib, ok, tmp_path / "out", dtype="uint16", fill=0.5)
    with pytest.raises(InvalidInputError, match="folder .* does not exist"):
        rectify_file(calib, ok, tmp_path / "nowhere")
    tiff_in = tmp_path / "in" / "same.tiff"
    write_image(tiff_in, smooth_image())
    with pytest.raises(InvalidInputError, match="would overwrite its input"):
        rectify_file(calib, tiff_in, tmp_path / "in")
    assert list((tmp_path / "out").iterdir()) == []
