"""The σ map's systematic and model terms (issue 16) against the simulator's exact truth.

Rendered captures at scale 0.25 (1224x688 camera, 960x540 panel, 48x27 dots at pitch 20) of
several lenses and exposures: the predicted σ against the real map error (not against noise
repeats), the gradient correction against the noise-free centre error, and each estimator of
:mod:`panelrectify.uncertainty` on synthetic data with a known answer. Full size:
``bench/bench_uncertainty.py`` (``docs/results.md``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from panelrectify import DotGridSpec
from panelrectify.calibrate.calibration import Calibration
from panelrectify.errors import InvalidInputError
from panelrectify.mapping import SmoothMap
from panelrectify.simulate import Photometry, preset_rig
from panelrectify.calibrate.uncertainty import difference_noise, model_gap, phase_curve

from helpers import bench_module, dot_capture

B = bench_module("bench_uncertainty")


@functools.lru_cache(maxsize=4)
def _case(lens: str, exposure: str):
    spec, cap = B.scene(lens, exposure, "small")
    new = Calibration.from_capture(cap.image, spec)
    old = Calibration.from_capture(cap.image, spec, systematics="off")
    return spec, cap, new, old


# ------------------------------------------------------------------ predicted against the truth
@functools.lru_cache(maxsize=8)
def _seed_compare(lens: str, exposure: str, seed: int):
    spec, cap = B.scene(lens, exposure, "small", seed)
    xs, ys = B.grid_points(spec, 4)
    return B.compare(Calibration.from_capture(cap.image, spec), cap.rig, xs, ys)


@pytest.mark.parametrize("lens,exposure", [("paper", "bright"),
                                           pytest.param("barrel", "vignetted", marks=pytest.mark.slow),
                                           pytest.param("mustache", "dim", marks=pytest.mark.slow)])
def test_predicted_sigma_bounds_the_real_error(lens, exposure):
    spec, cap, new, old = _case(lens, exposure)
    xs, ys = B.grid_points(spec, 4)
    f = B.compare(new, cap.rig, xs, ys)
    # issue 16's targets: RMS ratio 0.7-1.4 on one capture (measured at this size 0.93-1.03)
    assert 0.7 <= f["ratio"] <= 1.4, f
    # 12x8 blocks p10-p90 within 0.4-2.5, each block pooled over seeds 0-2 (σ² and error²
    # averaged before the ratio, as bench_uncertainty.py --seeds): where the noise dominates, one
    # capture's error is one smooth field with k ~ 2-4 degrees of freedom per block, whose ratio
    # 1 / sqrt(χ²_k / k) has p90 2.2-3.1 even for an exact σ (paper bright, seeds 0-5 alone:
    # 2.33-3.64, its noise-free error 0.00006 against 0.00045 px); three seeds give k ~ 6-12,
    # p90 1.5-1.7 for an exact σ. Measured: paper bright 0.81-2.10, barrel vignetted 0.73-1.41
    # (seed 1 alone 3.23), mustache dim 0.82-1.13
    runs = [f] + [_seed_compare(lens, exposure, s) for s in (1, 2)]
    p10, p90 = B.pooled_blocks(runs)
    assert p10 >= 0.4 and p90 <= 2.5, (p10, p90)


def test_noise_alone_understates_and_the_correction_cuts_the_error():
    spec, cap, new, old = _case("paper", "bright")
    xs, ys = B.grid_points(spec, 4)
    f_new, f_old = B.compare(new, cap.rig, xs, ys), B.compare(old, cap.rig, xs, ys)
    # before: σ (noise only) 0.27x the real error, which the vignetting's gradient bias dominates
    # (measured 0.00154 panel px per axis against 0.00042 of noise); after the correction the
    # real error falls to the noise (measured 0.00042, 3.7x less)
    assert f_old["ratio"] < 0.5, f_old
    assert f_new["real"] < 0.5 * f_old["real"], (f_new, f_old)


@pytest.mark.parametrize("centroid", ["weighted", "threshold"])
def test_gradient_correction_against_the_noise_free_centre_error(centroid):
    """The correction is measured for whichever estimator found the dots: against its own bias."""
    ph = Photometry(vignetting=0.85)
    rig, spec, cap = dot_capture("paper", 0.25, photometry=ph)
    _, _, quiet = dot_capture("paper", 0.25, photometry=ph, noise=False)
    c = Calibration.from_capture(cap.image, spec, centroid=centroid, systematics="measure")
    c0 = Calibration.from_capture(quiet.image, spec, centroid=centroid, systematics="off")
    truth = quiet.dot_truth().reshape(spec.rows, spec.cols, 2)
    bias = c0.camera_xy - truth  # the estimator's error without noise
    g = c.report["systematics"]["gradient"]
    assert g["corrected"] is False  # "measure": the dots are used as measured
    from panelrectify.calibrate.uncertainty import flux_gradient, gradient_response
    # rebuild the correction from the public pieces and compare it with the noise-free bias
    from panelrectify.detection import detect_grid, remeasure

    det = detect_grid(cap.image, spec, centroid=centroid)
    beta = gradient_response(cap.image, lambda im: remeasure(det, im), det.camera_xy)
    ok = np.isfinite(beta).all(axis=(2, 3)) & np.isfinite(bias).all(axis=2) & ~spec.fiducial_mask()
    b_med = np.median(beta[ok], axis=0)  # (2, 2): B_ij, shift along i per log-gradient along j
    assert np.diag(b_med) == pytest.approx(g["beta_px2"], rel=1e-6)
    grad = flux_gradient(spec, det.measurement.flux.reshape(spec.rows, spec.cols),
                         det.found, c.model.jacobian)
    corr = np.einsum("ij,rcj->rci", b_med, grad)
    before = np.sqrt(np.mean(bias[ok] ** 2))
    after = np.sqrt(np.mean((bias - corr)[ok] ** 2))
    ph = c.report["systematics"]["phase"]
    if centroid == "weighted":
        # measured 0.0044 -> 0.00023 px RMS (19x less; what is left is its pixel phase, ~2e-4)
        assert after < before / 8, (before, after)
    else:
        # the paper's thresholded centroid: its bias (0.034 px RMS, measured) is mostly not the
        # gradient's, so the correction hardly moves it (0.0341 -> 0.0339) and must not add to
        # it; its pixel-phase S-curve is found (measured RMS 0.0016 / 0.0012 px, > 2 SE)
        assert after <= before, (before, after)
        assert ph["detected"] == [True, True] and min(ph["rms"]) > 5e-4, ph


# ------------------------------------------------------------------ the estimators, known answers
def _grid_field(rows=40, cols=60, seed=0, sigma=0.01):
    rng = np.random.default_rng(seed)
    jj, ii = np.mgrid[0:rows, 0:cols]
    smooth = 0.05 * np.sin(ii / 9.0)[..., None] + 0.03 * np.cos(jj / 7.0)[..., None]
    return smooth + rng.normal(0, sigma, (rows, cols, 2)), np.ones((rows, cols), bool)


def test_difference_noise_sees_the_noise_not_the_smooth_field():
    r, use = _grid_field(sigma=0.01)
    s, local, m = difference_noise(r, use)
    # 4 x 40 x 60 x ~0.9 differences: relative standard error ~1.5 %; 4 % is 2.7 SE
    assert s == pytest.approx(0.01, rel=0.04) and m > 8000
    assert np.sqrt(np.median(local)) == pytest.approx(0.01, rel=0.06)
    r[:, 30:] += np.random.default_rng(1).normal(0, 0.02, (40, 30, 2))  # a noisier half
    _, local, _ = difference_noise(r, use)
    assert np.sqrt(local[:, 45].mean()) > 1.8 * np.sqrt(local[:, 10].mean())


def test_phase_curve_recovers_an_s_curve_and_sees_none_in_noise():
    rng = np.random.default_rng(2)
    rows, cols = 50, 80
    xy = rng.uniform(10, 1000, (rows, cols, 2))
    phi = xy - np.round(xy)
    use = np.ones((rows, cols), bool)
    noise = rng.normal(0, 0.005, (rows, cols, 2))
    s_curve = 0.002 * np.sin(2 * math.pi * phi)
    got = phase_curve(noise + s_curve, xy, use)
    assert got["detected"] == [True, True]
    # RMS of 0.002 sin: 0.00141; standard error of the fit ~ 0.005 / sqrt(4000 / 2) = 1.1e-4
    assert got["rms"][0] == pytest.approx(0.002 / math.sqrt(2), abs=3e-4)
    assert got["coef"][0][0] == pytest.approx(0.002, abs=3e-4)
    none = phase_curve(noise, xy, use)
    assert none["detected"] == [False, False] and max(none["rms"]) < 3e-4


def _lens_dots(bump: float):
    spec = DotGridSpec.for_panel(width=960, height=540, pitch=20, dot=3)
    p = spec.dot_centers()
    cam = preset_rig("paper", scale=0.25)(p)  # a lens the lens model holds exactly
    d2 = ((p - [480.0, 270.0]) ** 2).sum(axis=1)
    cam[:, 0] += bump * np.exp(-d2 / (2 * 60.0**2))  # a bump the lens model cannot follow
    rng = np.random.default_rng(4)
    return spec, (cam + rng.normal(0, 0.005, cam.shape)).reshape(spec.rows, spec.cols, 2)


@pytest.mark.parametrize("bump,detected", [(0.0, False), (0.03, True)])
def test_model_gap_finds_what_the_smoother_misses(bump, detected):
    spec, cam = _lens_dots(bump)
    m = SmoothMap.from_estimate(spec, cam, lambdas=[np.inf], reject_sigma=1e9)  # lens model only
    src = spec.dot_centers().reshape(spec.rows, spec.cols, 2)
    use = m.measured
    resid = np.where(use[:, :, None], cam - m(src.reshape(-1, 2)).reshape(cam.shape), np.nan)
    _, local, n = difference_noise(resid, use)
    gap = model_gap(m, resid, use, local, n)
    assert gap["detected"] is detected, gap
    if detected:
        # where the bump is, the model term is largest (dot (24, 13) is the panel centre)
        j, i = np.unravel_index(np.argmax(gap["field"]), gap["field"].shape)
        assert abs(i - 24) <= 4 and abs(j - 13) <= 4


# ------------------------------------------------------------------ files, options, report
def test_terms_survive_the_file_and_old_files_load_with_noise_only(tmp_path):
    spec, cap, new, _ = _case("paper", "bright")
    assert new.model.error_terms == ("noise", "systematic", "model")
    new.save(tmp_path / "c.npz")
    back = Calibration.load(tmp_path / "c.npz")
    p = spec.dot_centers()[::7] + 0.3
    for part in ("total", "noise", "systematic", "model"):
        np.testing.assert_allclose(back.model.map_uncertainty(p, part=part),
                                   new.model.map_uncertainty(p, part=part), rtol=1e-12)
    assert back.report["systematics"]["sigma_panel_px"]["total"]["rms"] > 0
    # a file of before issue 16: no term arrays
    with np.load(tmp_path / "c.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k not in ("model/sigma_systematic", "model/sigma_model")}
    np.savez(tmp_path / "old.npz", **arrays)
    old = Calibration.load(tmp_path / "old.npz")
    assert old.model.error_terms == ("noise",)
    assert np.isnan(old.model.map_uncertainty(p, part="systematic")).all()
    np.testing.assert_allclose(old.model.map_uncertainty(p), new.model.map_uncertainty(p, part="noise"))


def test_bad_options_say_what_to_do():
    spec, cap, new, _ = _case("paper", "bright")
    with pytest.raises(InvalidInputError, match="part must be 'total', 'noise'"):
        new.model.map_uncertainty(spec.dot_centers()[:3], part="bias")
    with pytest.raises(InvalidInputError, match="systematics must be 'correct', 'measure' or 'off'"):
        Calibration.from_capture(cap.image, spec, systematics="yes")
    with pytest.raises(InvalidInputError, match="needs method 'smooth'.*systematics='off'"):
        Calibration.from_capture(cap.image, spec, method="guided", systematics="correct")
    before = new.model.map_uncertainty(spec.dot_centers()[:3])
    with pytest.raises(InvalidInputError, match="sigma_model must be finite and >= 0"):
        new.model.set_error_terms(new.model.sigma_systematic, -np.ones((spec.rows, spec.cols)))
    assert new.model.error_terms == ("noise", "systematic", "model")  # a bad call changes nothing
    np.testing.assert_array_equal(new.model.map_uncertainty(spec.dot_centers()[:3]), before)


def test_report_parts_and_notes():
    from panelrectify.report.adapter import sigma_parts

    spec, cap, new, old = _case("paper", "bright")
    xs = np.linspace(50, 900, 30)
    ys = np.linspace(40, 500, 20)
    valid = np.ones((20, 30), bool)
    parts, note = sigma_parts(new, xs, ys, valid)
    assert [p.name for p in parts] == ["total", "noise", "systematic", "model"]
    tot = parts[0].sigma
    quad = np.sqrt(sum(p.sigma**2 for p in parts[1:]))
    np.testing.assert_allclose(tot, quad, rtol=1e-9)
    assert "measured from the data" in note and "not detected" in note  # the model term, here
    parts0, note0 = sigma_parts(old, xs, ys, valid)
    assert [p.name for p in parts0] == ["noise"] and "only the noise part" in note0


# ------------------------------------------------------------------ full size (make test-slow)
@pytest.mark.slow
@pytest.mark.parametrize("lens,exposure", [("paper", "bright"), ("mustache", "bright"),
                                           ("fisheye", "vignetted")])
def test_full_size_predicted_sigma_against_the_real_error(lens, exposure):
    """The issue's own setting: 4896x2752 camera, 96x54 dots (bench/bench_uncertainty.py)."""
    r = B.run_one(lens, exposure, "full")
    f, old = r["new"], r["old"]
    # issue 16's RMS target; measured (seed 0): paper bright 1.10, the others in docs/results.md
    assert 0.7 <= f["ratio"] <= 1.4, f
    # the gradient correction never makes the map worse than before (measured: 2x better on
    # paper, 4x with strong vignetting)
    assert f["real"] <= 1.05 * old["real"], (f, old)
