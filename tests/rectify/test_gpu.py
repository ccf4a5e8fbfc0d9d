"""Tests of the ``"cuda"`` backend (panelrectify.rectify.gpu) against the CPU ``"numba"`` backend.

The ``gpu`` tests run on numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``, set by
tests/conftest.py), which runs every GPU thread in Python, so they rectify small windows (a few
hundred to a thousand panel pixels) of a real calibration: the paper's rig at 1/10 scale
(bench/gpu_check.py ``make_scene(tiny=True)``), calibrated by ``smooth``. ``make gpu-check`` runs
the same tests on a real GPU. They skip where numba.cuda has neither a GPU nor the simulator.

The CUDA kernel mirrors the CPU kernel operation for operation (no FMA contraction; docs/backends.md),
so the outputs are expected to be bit-identical; the issue's bound is 1e-3 DN, and both are asserted.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import tifffile

from panelrectify.calibrate.calibration import Calibration
from panelrectify.errors import InvalidInputError
from panelrectify.rectify import backends, device, gpu, rectify_many
from panelrectify.rectify.checks import check_device_apply

from helpers import ROOT

BOUND_DN = 1e-3  # the exactness target against the CPU backend


@pytest.fixture(scope="module")
def gpu_check():
    """bench/gpu_check.py, the script ``make gpu-check`` runs: its scene and map windows."""
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(ROOT / "bench"))
        return importlib.import_module("gpu_check")


@pytest.fixture(scope="module")
def cuda():
    try:
        from numba import cuda
    except ImportError as exc:  # pragma: no cover - numba always has it today
        pytest.skip(f"numba.cuda does not import ({exc})")
    if not cuda.is_available():
        pytest.skip("neither a CUDA GPU nor the simulator (NUMBA_ENABLE_CUDASIM=1) is available")
    return cuda


@pytest.fixture(scope="module")
def scene(gpu_check):
    """``(calibration, capture, crop_map)``: the paper's rig at 1/10 scale, calibrated by ``smooth``."""
    _, spec, capture = gpu_check.make_scene(tiny=True)
    return Calibration.from_capture(capture, spec), capture, gpu_check.crop_map


@pytest.fixture(scope="module")
def tiny():
    """``(calibration, capture)``: a homography on a 48x36 panel, 70x50 camera, that leaves the
    capture at a corner (so the fill shows)."""
    from panelrectify import DotGridSpec
    from panelrectify.mapping import Homography

    spec = DotGridSpec.for_panel(width=48, height=36, pitch=9, dot=3)
    H = Homography(np.array([[1.3, 0.02, 9.4], [-0.01, 1.2, 7.7], [1e-4, 2e-4, 1.0]]))
    cam = H(spec.dot_centers()).reshape(spec.rows, spec.cols, 2)
    calib = Calibration(spec=spec, method="global", camera_shape=(50, 70), model=H, H_cam_panel=H,
                        camera_xy=cam, report={})
    return calib, np.random.default_rng(0).integers(0, 4096, (50, 70)).astype(np.uint16)


def window(scene, rows=(100, 124), cols=(150, 190), **kw):
    """A window of the scene's compact map (:func:`gpu_check.crop_map`)."""
    calib, _, crop_map = scene
    return crop_map(calib.compact_map(), rows, cols, **kw)


def rgb(capture, seed=0):
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 40, capture.shape + (3,))
    return np.clip((capture[..., None] >> 4) + noise, 0, 255).astype(np.uint8)


def same(got, want):
    """Bit-identical (NaN where NaN), and within the issue's bound."""
    assert got.dtype == want.dtype and got.shape == want.shape
    d = np.abs(got.astype(np.float64) - want.astype(np.float64))
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.nanmax(d) <= BOUND_DN
    assert np.array_equal(got, want, equal_nan=True)  # measured: 0 of every pixel differs


# ---------------------------------------------------------------- against the CPU backend


@pytest.mark.gpu
def test_mono_uint16_to_float32_matches_cpu(cuda, scene):
    _, capture, _ = scene
    cm = window(scene)
    got = cm.apply(capture, backend="cuda")
    want = cm.apply(capture, backend="numba")
    assert np.isfinite(want).all() and want.min() < 200 and want.max() > 2000  # dots: steep edges
    same(got, want)
    # and the float64 reference (positions by numpy Horner): float32 rounding only, 1.22e-4 DN
    ref = cm.apply(capture, backend="reference")
    assert np.nanmax(np.abs(got.astype(np.float64) - ref)) <= 1.23e-4


@pytest.mark.gpu
def test_colour_uint8_both_output_dtypes(cuda, scene):
    _, capture, _ = scene
    cm = window(scene, rows=(60, 76), cols=(200, 240))
    img = rgb(capture)
    for dtype in (np.float32, np.uint16):
        got = cm.apply(img, backend="cuda", dtype=dtype)
        assert got.shape == cm.panel_shape + (3,)
        same(got, cm.apply(img, backend="numba", dtype=dtype))


@pytest.mark.gpu
def test_uint16_out_and_float32_in(cuda, scene):
    _, capture, _ = scene
    cm = window(scene, rows=(150, 170), cols=(20, 60))
    same(cm.apply(capture, backend="cuda", dtype=np.uint16), cm.apply(capture, backend="numba", dtype=np.uint16))
    f32 = capture.astype(np.float32) * np.float32(0.731)  # non-integer DN: the rounding is exercised
    got = cm.apply(f32, backend="cuda", dtype=np.uint16)
    same(got, cm.apply(f32, backend="numba", dtype=np.uint16))
    assert len(np.unique(got)) > 50


@pytest.mark.gpu
def test_valid_region_edges_and_fill(cuda, scene):
    """Spans that start and end mid-row (a hole in the support, the capture's edge), rows with no
    span at all, and the fill value everywhere else."""
    calib, capture, _ = scene
    rows, cols = (90, 114), (300, 340)
    support = np.ones((24, 40), bool)
    support[3:6] = False  # fully invalid rows
    support[8:16, 12:20] = False  # two spans per row
    support[16:21, :7] = False  # spans that start mid-row
    # cut the capture where the window's column 30 samples it: the spans end mid-row there
    x30 = calib.compact_map().points([[cols[0] + 30, rows[0] + 12]])[0, 0]
    cut = (capture.shape[0], int(x30) + 1)
    cm = window(scene, rows, cols, camera_shape=cut, support=support)
    sp = cm.spans
    counts = np.diff(sp.ptr)
    assert (counts == 0).sum() >= 3 and (counts == 2).any()  # what this test is about is there
    assert (sp.spans[:, 0] > 0).any() and (sp.spans[:, 1] < 40).all()
    img = np.ascontiguousarray(capture[:, : cut[1]])
    inside = sp.mask()
    for dtype, fill in ((np.float32, None), (np.uint16, 9)):
        got = cm.apply(img, backend="cuda", dtype=dtype, fill=fill)
        same(got, cm.apply(img, backend="numba", dtype=dtype, fill=fill))
        outside = got[~inside]
        if fill is None:
            assert np.isnan(outside).all() and np.isfinite(got[inside]).all()
        else:
            assert (outside == fill).all() and (got[inside] != fill).all()


@pytest.mark.gpu
def test_device_array_in_stays_on_device(cuda, scene):
    _, capture, _ = scene
    cm = window(scene, rows=(30, 46), cols=(100, 150))
    want = cm.apply(capture, backend="numba", dtype=np.uint16, fill=3)
    d_img = cuda.to_device(capture)
    got = cm.apply(d_img, backend="cuda", dtype=np.uint16, fill=3)
    assert not isinstance(got, np.ndarray) and got.shape == cm.panel_shape  # a device array
    same(got.copy_to_host(), want)
    d_out = cuda.device_array(cm.panel_shape, dtype=np.uint16)
    assert cm.apply(d_img, out=d_out, dtype=np.uint16, fill=3) is d_out  # "auto" takes device arrays to cuda
    same(d_out.copy_to_host(), want)
    with pytest.raises(InvalidInputError, match="CUDA device array, which backend='numba' cannot read"):
        cm.apply(d_img, backend="numba")
    with pytest.raises(InvalidInputError, match="out is a CUDA device array but image is a numpy array"):
        cm.apply(capture, out=d_out, backend="cuda")
    with pytest.raises(InvalidInputError, match=r"out must have shape \(16, 50\) and dtype float32"):
        cm.apply(d_img, out=d_out, backend="cuda")
    with pytest.raises(InvalidInputError, match="image is 90x275 px"):
        cm.apply(cuda.to_device(np.ascontiguousarray(capture[:, :90])), backend="cuda")


@pytest.mark.gpu
def test_cupy_and_torch_arrays_stay_on_the_device(cuda, scene):
    """Arrays of other libraries through ``__cuda_array_interface__`` (real GPU only: the
    simulator's device arrays are numpy arrays in disguise)."""
    from numba.core import config

    if config.ENABLE_CUDASIM:
        pytest.skip("CuPy and PyTorch arrays need a real GPU")
    _, capture, _ = scene
    cm = window(scene)
    f32 = capture.astype(np.float32)
    want = cm.apply(f32, backend="numba")
    ran = []
    if importlib.util.find_spec("cupy") is not None:
        import cupy

        x = cupy.asarray(f32)
        same(cupy.asnumpy(cupy.asarray(cm.apply(x))), want)
        out = cupy.empty(cm.panel_shape, cupy.float32)
        assert cm.apply(x, out=out) is out
        same(cupy.asnumpy(out), want)
        ran.append("cupy")
    if importlib.util.find_spec("torch") is not None:
        import torch

        if torch.cuda.is_available():
            t = torch.from_numpy(f32).cuda()
            same(torch.as_tensor(cm.apply(t), device="cuda").cpu().numpy(), want)
            out = torch.empty(cm.panel_shape, dtype=torch.float32, device="cuda")
            assert cm.apply(t, out=out) is out
            same(out.cpu().numpy(), want)
            with pytest.raises(InvalidInputError, match="non-contiguous CUDA device array"):
                cm.apply(torch.from_numpy(np.ascontiguousarray(f32.T)).cuda().T)
            ran.append("torch")
    if not ran:
        pytest.skip("neither CuPy nor PyTorch (with CUDA) is installed")


@pytest.mark.gpu
def test_calibration_rectify_of_a_device_array(cuda, tiny):
    calib, img = tiny
    got = calib.rectify(cuda.to_device(img))  # "auto": a device array goes to cuda, stays there
    assert not isinstance(got, np.ndarray)
    same(got.copy_to_host(), calib.rectify(img, backend="numba"))


@pytest.mark.gpu
def test_rectify_many_keeps_order_and_values(cuda, scene):
    _, capture, _ = scene
    cm = window(scene, rows=(200, 208), cols=(100, 140))
    rng = np.random.default_rng(2)
    frames = [np.clip(capture.astype(np.int32) + rng.integers(-300, 300, capture.shape), 0, 4095)
              .astype(np.uint16) for _ in range(4)]
    want = [cm.apply(f, backend="numba") for f in frames]
    assert not all(np.array_equal(want[0], w) for w in want[1:])  # order would show
    for got, w in zip(rectify_many(cm, iter(frames), streams=2), want, strict=True):
        same(got, w)
    ring = []
    for got, w in zip(rectify_many(cm, frames, streams=2, copy=False), want, strict=True):
        same(got, w)
        ring.append(got)
    assert ring[0] is ring[2] and ring[1] is ring[3] and ring[0] is not ring[1]  # pinned buffers reused
    bad = rectify_many(cm, [frames[0], frames[1].astype(np.float32)])  # raised when frame 1 is reached
    with pytest.raises(InvalidInputError, match="frame 1 has shape .* dtype float32, but frame 0"):
        list(bad)
    with pytest.raises(InvalidInputError, match="streams must be an integer from 1 to 8"):
        rectify_many(cm, frames, streams=0)


@pytest.mark.gpu
def test_cli_rectify_backend_cuda_writes_the_cpu_bytes(cuda, tiny, tmp_path):
    from panelrectify import cli

    calib, img = tiny
    calib.save(tmp_path / "c.npz")
    tifffile.imwrite(tmp_path / "cap.tiff", img)
    for backend in ("cuda", "numba"):
        rc = cli.main(["rectify", str(tmp_path / "c.npz"), str(tmp_path / "cap.tiff"), "-o",
                       str(tmp_path / backend), "--backend", backend])
        assert rc == 0
    got, want = (tifffile.imread(tmp_path / b / "cap.tiff") for b in ("cuda", "numba"))
    assert np.isnan(want).any() and np.isfinite(want).sum() > 500  # the map leaves the capture
    same(got, want)


@pytest.mark.gpu
def test_cuda_evaluates_compact_maps_only(cuda, tiny):
    from panelrectify.rectify import Remapper

    calib, img = tiny
    d = calib.dense_map()
    with pytest.raises(InvalidInputError, match="backend='cuda' evaluates the compact map only"):
        Remapper(d.map_x, d.map_y, d.valid, calib.camera_shape).apply(img, backend="cuda")


# ---------------------------------------------------------------- the compiled code (real numba-cuda)


@pytest.mark.gpu
def test_ptx_has_no_fused_multiply_add(monkeypatch):
    """With numba-cuda (the ``gpu`` extra) the kernel compiles to PTX for sm_90, for every input and
    output dtype, with no ``fma``: every product is ``mul.rn.f64`` (explicitly rounded, left
    unfused). Needs NVVM, not a GPU."""
    if importlib.util.find_spec("numba_cuda") is None:
        pytest.skip("needs the gpu extra (numba-cuda and its NVVM)")
    from numba.core import config

    if config.ENABLE_CUDASIM:
        pytest.skip("the simulator compiles nothing (NUMBA_ENABLE_CUDASIM=0 to run this)")
    from numba import cuda, types

    if not cuda.is_available():  # no driver: device functions ask the current device for its cc
        import numba.cuda.dispatcher as dispatcher

        class Hopper:
            compute_capability = (9, 0)

        monkeypatch.setattr(dispatcher, "get_current_device", lambda: Hopper())
    kernel = gpu.rectify_kernel()
    a = types.Array
    f64, i64 = types.float64, types.int64
    for image_t in (types.uint8, types.uint16, types.float32):  # every dtype compiles (the
        for out_t in (types.float32, types.uint16):             # simulator types nothing)
            sig = (a(image_t, 2, "C"), i64, i64, a(f64, 5, "C"), a(f64, 1, "C"), a(f64, 1, "C"),
                   a(i64, 1, "C"), a(i64, 1, "C"), a(i64, 1, "C"), a(i64, 2, "C"), a(out_t, 3, "C"),
                   f64, types.boolean)
            ptx, _ = cuda.compile_ptx(kernel.py_func, sig, cc=(9, 0))
            assert "fma." not in ptx, (image_t, out_t)
            # measured 60 mul.rn.f64 each (numba-cuda 0.30.4, NVVM 12.9): 30 for the position, 3 per
            # blend, the channel loop unrolled; at least the 33 of one channel must be there
            assert ptx.count("mul.rn.f64") >= 33, (image_t, out_t)


# ---------------------------------------------------------------- "auto", and checks with no device


def test_auto_takes_cuda_only_for_a_real_gpu(monkeypatch):
    from numba.core import config

    if config.ENABLE_CUDASIM or importlib.util.find_spec("numba_cuda") is None:
        assert device.gpu_available() is False  # the simulator, or no gpu extra, is never a GPU
        assert backends.resolve_backend_name("auto", compact=True) == "numba"
    monkeypatch.setattr(device, "gpu_available", lambda: True)
    assert backends.resolve_backend_name("auto", compact=True) == "cuda"
    assert backends.resolve_backend_name("auto") == "numba"  # dense maps: never cuda
    monkeypatch.setattr(device, "gpu_available", lambda: False)
    assert backends.resolve_backend_name("auto", compact=True) == "numba"


def test_cuda_backend_without_a_device_is_a_clear_error(monkeypatch, tiny, tmp_path, capsys):
    from numba import cuda

    from panelrectify import cli

    monkeypatch.setattr(cuda, "is_available", lambda: False)
    # registering again drops the backend made before, so that it is made anew here (a later
    # test makes a fresh one, as on first use)
    backends.register_backend("cuda", "panelrectify.rectify.gpu", "CudaBackend")
    with pytest.raises(InvalidInputError, match=r"backend='cuda' cannot be used: .* backend='numba'"):
        backends.get_backend("cuda")
    calib, img = tiny
    calib.save(tmp_path / "c.npz")
    tifffile.imwrite(tmp_path / "cap.tiff", img)
    rc = cli.main(["rectify", str(tmp_path / "c.npz"), str(tmp_path / "cap.tiff"), "-o",
                   str(tmp_path / "out"), "--backend", "cuda"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("panelrectify: error: backend='cuda' cannot be used")
    assert err.count("\n") == 1 and not (tmp_path / "out").exists()  # one line, nothing written


class _CAI:
    """A stand-in for a device array: only ``__cuda_array_interface__``."""

    def __init__(self, shape, typestr, ptr=1 << 20, strides=None, readonly=False):
        self.__cuda_array_interface__ = {"shape": shape, "typestr": typestr, "strides": strides,
                                         "data": (ptr, readonly), "version": 3}


def test_device_array_checks_from_metadata():
    kw = dict(camera_shape=(20, 30), panel_shape=(8, 10), what="CompactMap")
    img = _CAI((20, 30), "<u2")
    image, o, fill, dt = check_device_apply(img, None, None, "float32", **kw)
    assert image is img and o is None and np.isnan(fill) and dt == np.float32
    out = _CAI((8, 10), "<f4", ptr=1 << 30)
    assert check_device_apply(img, out, 2.0, np.float32, **kw)[1] is out
    cases = [
        (_CAI((20, 30), "<u2", strides=(4, 2)), None, "image is a non-contiguous CUDA device array"),
        (_CAI((20, 30), "<i4"), None, "image has dtype int32, expected uint8, uint16 or float32"),
        (_CAI((30, 20), "<u2"), None, "image is 20x30 px .* expected 30x20 px"),
        (img, _CAI((8, 10), "<f4", readonly=True, ptr=1 << 30), "out is a read-only device array"),
        (img, _CAI((8, 10), "<f4", ptr=(1 << 20) + 64), "out shares memory with image"),
        (img, _CAI((8, 10), "<u2", ptr=1 << 30), r"out must have shape \(8, 10\) and dtype float32"),
        (img, np.zeros((8, 10), np.float32), "image is a CUDA device array, so out must be one too"),
    ]
    for image, o, msg in cases:
        with pytest.raises(InvalidInputError, match=msg):
            check_device_apply(image, o, None, np.float32, **kw)
