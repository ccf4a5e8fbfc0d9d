"""The luminance estimator (issue #10): flux of every panel pixel from sparse frames, against the
simulator's exact truth; the PixelPSF's estimate and file form; the noise model; bad input.

One reduced rig (scale 0.2: 979x550 camera, 768x432 panel, 1.25 camera px per panel px as at full
size) is rendered once per module; the full-size table is bench/bench_measure_estimate.py's.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from panelrectify.calibrate.calibration import Calibration
from panelrectify.errors import InvalidInputError
from panelrectify.measure.estimate import FluxResult, measure_full, measure_sparse
from panelrectify.evaluation.footprints import exact_footprints
from panelrectify.measure.floor import noise_floor
from panelrectify.measure.noise import NoiseModel
from panelrectify.measure.psf import PixelPSF
from panelrectify.measure.psf_fit import estimate_pixel_psf
from panelrectify.simulate import Photometry, simulate_capture, vignetting_map

from helpers import dot_capture

SCALE = 0.2
FLOOR_STEP = 12


@functools.lru_cache(maxsize=4)
def _set(lens: str, S: int):
    rig, spec, cap = dot_capture(lens, SCALE, seed=1)
    H, W = rig.panel_shape
    calib = Calibration.from_capture(cap.image, spec)
    ph = Photometry()
    V = vignetting_map(rig, ph)
    flat = (V / V.mean()).astype(np.float32)
    rng = np.random.default_rng(7)
    truth = 0.95 * np.clip(1 + 0.03 * rng.standard_normal((H, W)), 0.5, 1.5)  # 3 % scatter
    yy, xx = np.mgrid[0:H, 0:W]
    frames, m, expected0 = [], 1, None
    for k in range(S * S):
        DY, DX = divmod(k, S)
        cap = simulate_capture(np.where((xx % S == DX) & (yy % S == DY), truth, 0.0), rig,
                               seed=200 + k, photometry=ph)
        frames.append(((cap.image.astype(np.float32) - ph.black_level) / flat).astype(np.float32))
        if k == 0:
            expected0 = (cap.expected - ph.black_level) / flat
            m = cap.subsamples
    nm = NoiseModel(ph.gain, ph.read_noise, flat)
    fy, fx = np.nonzero((yy % FLOOR_STEP == 0) & (xx % FLOOR_STEP == 0))
    F, org = exact_footprints(rig, ph, fx, fy, truth[fy, fx], subsamples=m, flat=flat)
    floor = noise_floor(F, org, nm.variance(expected0))
    return rig, calib, frames, nm, truth, floor[np.isfinite(floor)], m


@functools.lru_cache(maxsize=4)
def _result(lens: str, S: int) -> FluxResult:
    rig, calib, frames, nm, *_ = _set(lens, S)
    return measure_sparse(calib, frames, S, nm)


def _rel(res: FluxResult, truth: np.ndarray, calib: Calibration):
    """Relative error of the luminance (flux over the area of each pixel's image: the simulator
    renders by radiance) and the relative 1-σ: ``(rel, measured, median ratio, rel_sigma)``."""
    area = calib.compact_map().area_map()
    ratio = res.flux / area / truth
    m = np.isfinite(ratio)
    med = np.median(ratio[m])
    rsig = res.sigma / area / (med * truth)
    return np.where(m, ratio / med - 1, 0.0), m, med, rsig


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.mark.parametrize("lens", ["paper", "barrel"])
def test_sparse_s3_reaches_the_floor(lens):
    rig, calib, frames, nm, truth, floor, _ = _set(lens, 3)
    res = _result(lens, 3)
    rel, m, med, rsig = _rel(res, truth, calib)
    # per-pixel relative error RMS over every measured pixel against the RMS of the Cramér–Rao
    # floor (exact footprints) over a 1-in-144 sample: the target is 1.15x; an estimator
    # with a wrong footprint width (0.1 px) or a 5x5 box sum lands well above it
    ratio = _rms(rel[m]) / _rms(floor)
    assert 0.9 < ratio <= 1.10, ratio
    # low-frequency error: 31x31 mean of the relative error, RMS where the window is fully
    # measured; the noise alone gives ~floor/31 = 0.04 %, the target is 0.05 %
    cnt = uniform_filter(m.astype(float), 31, mode="constant")
    lf = uniform_filter(rel, 31, mode="constant") / np.maximum(cnt, 1e-12)
    assert _rms(lf[cnt > 1 - 1e-9]) <= 0.0006
    # coverage of the panel pixels in view (truth map)
    mx, my = rig.truth_map()
    Hc, Wc = rig.camera_shape
    view = (mx >= -0.5) & (mx <= Wc - 0.5) & (my >= -0.5) & (my <= Hc - 0.5)
    assert (m & view).sum() / view.sum() >= 0.99
    assert res.info["coverage"] >= 0.99
    # σ calibration: RMS of error / σ
    pull = rel[m] / rsig[m]
    assert 0.9 <= _rms(pull) <= 1.15
    assert np.isnan(res.sigma[~m]).all()
    assert res.flux.dtype == np.float32 and res.sigma.dtype == np.float32
    json.dumps(res.info)
    assert max(res.info["chi2_dof"]) < 1.2


def test_sparse_s4_with_a_given_psf():
    rig, calib, frames, nm, truth, floor, _ = _set("paper", 4)
    psf = _result("paper", 3).psf  # the PSF estimated at S = 3 serves the S = 4 frames
    res = measure_sparse(calib, frames, 4, nm, psf=psf)
    assert res.psf is psf and "psf" not in res.info["timings_s"]
    rel, m, _, _ = _rel(res, truth, calib)
    assert _rms(rel[m]) / _rms(floor) <= 1.10


def test_psf_estimate_matches_the_simulated_footprint():
    rig, calib, frames, nm, truth, floor, m = _set("paper", 3)
    # S = 3 lights 1/9 of the panel: the simulator renders it as a dense image, 2x2 sub-apertures
    # per pixel, whose second moment is the whole aperture's (s²M²/48 + (sM/4)² = s²M²/12)
    assert m == 2
    ph = Photometry()
    J = calib.compact_map().jacobian([[383.5, 215.5]])[0]
    mag = math.sqrt(abs(np.linalg.det(J)))
    # simulator: Gaussian of σ² = blur² + (aperture side · magnification)²/12, integrated over the
    # camera pixel (+1/12 px²); what the tables hold is that RMS width
    want = math.sqrt(ph.blur_sigma**2 + ph.fill_factor * mag**2 / 12 + 1 / 12)
    psf = _result("paper", 3).psf
    mom = psf.moments(psf.node_xy().reshape(-1, 2))
    widths = np.sqrt(mom[:, [2, 4]])
    assert np.abs(widths - want).max() < 0.015, (widths, want)
    assert np.abs(mom[:, :2]).max() < 0.02  # centred on the calibrated position (camera px)


def test_psf_from_estimate_pixel_psf_and_its_file_form():
    rig, calib, frames, nm, *_ = _set("paper", 3)
    psf = estimate_pixel_psf(calib, frames, 3, nm, grid=(2, 3), iterations=2, n_frames=1)
    # 1 frame of this small rig samples ~15 000 pixels: too few for more than one field node
    assert psf.grid == (1, 1) and psf.info["grid"] == [1, 1] and psf.info["method"] == "epsf-sparse"
    assert psf.info["frames_used"] == [0]
    d = json.loads(json.dumps(psf.to_dict()))
    back = PixelPSF.from_dict(d)
    assert np.array_equal(back.tables, psf.tables) and back.camera_shape == psf.camera_shape
    assert back.info == psf.info
    with pytest.raises(InvalidInputError, match="not a PixelPSF dict"):
        PixelPSF.from_dict({"schema": "other"})
    bad = dict(d, tables_shape=[1, 1, 5, 5])
    with pytest.raises(InvalidInputError, match="tables hold"):
        PixelPSF.from_dict(bad)


def test_noise_model_and_floor():
    nm = NoiseModel(gain=0.5, read_dn=3.0, flat=np.full((2, 2), 0.5, np.float32))
    # (gain · c · flat + read²) / flat² = (0.5 · 10 · 0.5 + 9) / 0.25
    assert np.allclose(nm.variance(np.full((2, 2), 10.0)), 46.0)
    assert np.allclose(nm.variance(np.full((2, 2), -5.0)), 36.0)  # negative expectation → 0
    with pytest.raises(InvalidInputError, match="gain"):
        NoiseModel(gain=0.0, read_dn=1.0)
    with pytest.raises(InvalidInputError, match="read_dn"):
        NoiseModel(gain=1.0, read_dn=float("nan"))
    F = np.zeros((1, 3, 3))
    F[0, 1, :] = 50.0  # two-thirds of the light... three pixels of 50 DN at variance 50: info 3·50
    assert math.isclose(noise_floor(F, np.array([[0, 0]]), np.full((3, 3), 50.0))[0], 1 / math.sqrt(150))


def test_bad_input_is_refused():
    rig, calib, frames, nm, *_ = _set("paper", 3)
    with pytest.raises(InvalidInputError, match="needs S² = 9 frames"):
        measure_sparse(calib, frames[:8], 3, nm)
    with pytest.raises(InvalidInputError, match="needs S² = 16 frames"):
        measure_sparse(calib, frames, 4, nm)
    small = [f[:-1] for f in frames]
    with pytest.raises(InvalidInputError, match=r"frames\[0\] is 979x549 px"):
        measure_sparse(calib, small, 3, nm)
    nan = list(frames)
    nan[4] = frames[4].copy()
    nan[4][10, 10] = np.nan
    with pytest.raises(InvalidInputError, match=r"frames\[4\] has 1 NaN"):
        measure_sparse(calib, nan, 3, nm)
    with pytest.raises(InvalidInputError, match="S must be an int in 2..16"):
        measure_sparse(calib, frames, 1, nm)
    with pytest.raises(InvalidInputError, match="S must be an int in 2..16"):  # the CLI's rule too
        measure_sparse(calib, frames, 20, nm)
    with pytest.raises(InvalidInputError, match="noise must be a NoiseModel"):
        measure_sparse(calib, frames, 3, {"gain": 1})
    with pytest.raises(InvalidInputError, match="calib must be a Calibration"):
        measure_sparse(object(), frames, 3, nm)
    other = PixelPSF.gaussian(0.8, camera_shape=(100, 100))
    with pytest.raises(InvalidInputError, match="psf was estimated for a 100x100 px camera"):
        measure_sparse(calib, frames, 3, nm, psf=other)
    wrong_flat = NoiseModel(nm.gain, nm.read_dn, np.ones((10, 10), np.float32))
    with pytest.raises(InvalidInputError, match="flat is 10x10 px"):
        measure_sparse(calib, frames, 3, wrong_flat)


def test_inputs_are_not_modified():
    rig, calib, frames, nm, *_ = _set("paper", 3)
    before = [f.copy() for f in frames]
    measure_sparse(calib, frames, 3, nm, psf=_result("paper", 3).psf, iterations=1)
    assert all(np.array_equal(a, b) for a, b in zip(before, frames))


def test_full_field_deconvolution():
    rig, calib, frames, nm, truth, floor, _ = _set("paper", 3)
    psf = _result("paper", 3).psf  # a full field has no isolated pixel: the sparse frames' PSF
    ph = Photometry()
    cap = simulate_capture(truth, rig, seed=300, photometry=ph)
    frame = ((cap.image.astype(np.float32) - ph.black_level) / nm.flat).astype(np.float32)
    res = measure_full(calib, frame, nm, psf=psf)
    rel, m, med, rsig = _rel(res, truth, calib)
    assert res.info["coverage"] >= 0.99 and res.info["mode"] == "full"
    # per-pixel: the deconvolution amplifies noise near the panel's Nyquist frequency and the
    # smoothness term trades it for resolution; measured 2.7 % RMS against a 3 % RMS per-pixel
    # scatter of the truth (a 1.24 % sparse floor); what a bilinear resample cannot reach at all
    assert _rms(rel[m]) < 0.032
    # low frequency (31x31 mean): the target is 0.2 % RMS; measured 0.053 %
    cnt = uniform_filter(m.astype(float), 31, mode="constant")
    lf = uniform_filter(rel, 31, mode="constant") / np.maximum(cnt, 1e-12)
    assert _rms(lf[cnt > 1 - 1e-9]) < 0.001
    # σ from the Fisher diagonal scaled by one noise-only solve: within 25 % of the real error
    pull = rel[m] / rsig[m]
    assert 0.8 <= _rms(pull) <= 1.25
    with pytest.raises(InvalidInputError, match="frame is 979x549 px"):
        measure_full(calib, frame[:-1], nm, psf=psf)
    with pytest.raises(InvalidInputError, match="regularization must be a number >= 0"):
        measure_full(calib, frame, nm, psf=psf, regularization=-1.0)


@pytest.mark.parametrize("name", ["noise", "psf", "floor"])
def test_docstring_examples(name):
    import doctest
    import importlib

    mod = importlib.import_module(f"panelrectify.measure.{name}")
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0 and res.attempted > 0, res


def test_psf_window_cut():
    psf = _result("paper", 3).psf
    # the simulated footprint (σ ≈ 0.82 px with the pixel box) keeps > 99.95 % in 7×7 at any phase
    assert psf.radius == 3 and psf.info["cropped_from_radius"] == 4
    assert 0 <= psf.info["light_outside"] < 5e-4
    wide = PixelPSF.gaussian(1.5, camera_shape=psf.camera_shape)
    assert wide.light_outside(3) > 5e-4  # a 1.5 px blur would keep the 9×9 window
    small = wide.cropped(2)
    assert small.n == 5 * 8 + 1 and np.allclose(small.tables, wide.tables[:, :, 16:-16, 16:-16])
    with pytest.raises(InvalidInputError, match="radius must be in 1..4"):
        wide.cropped(5)
