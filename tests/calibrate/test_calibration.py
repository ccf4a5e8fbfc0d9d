"""Calibration end to end on simulated captures: accuracy against the truth map, placement, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from panelrectify import DotGridSpec
from panelrectify.calibrate.calibration import Calibration
from panelrectify.cli import main
from panelrectify.errors import InvalidInputError, PatternNotFoundError
from panelrectify.evaluation.paper import grid_region, truth_error_panel_px
from panelrectify.io import write_image

from helpers import dot_capture, nanrms

SCALE = 0.5  # 2448x1376 camera, 1920x1080 panel, 96x54 dots at pitch 20: the full-size layout, halved


def _capture(lens: str, seed: int = 0, **overrides):
    return dot_capture(lens, SCALE, seed, **overrides)


def _truth_error(calib: Calibration, rig, spec) -> np.ndarray:
    tx, ty = rig.truth_map()
    d = calib.dense_map()
    ys, xs = grid_region(spec, spec.panel_shape)
    return truth_error_panel_px(d.map_x[ys, xs], d.map_y[ys, xs], tx[ys, xs], ty[ys, xs])


@pytest.mark.parametrize("lens", ["paper", "barrel"])
def test_smooth_default_meets_accuracy_targets(lens):
    rig, spec, cap = _capture(lens)
    calib = Calibration.from_capture(cap.image, spec)
    assert calib.method == "smooth"
    assert calib.report["n_found"] == spec.n_dots  # every dot found and identified
    e = _truth_error(calib, rig, spec)
    # issue 5 targets, inside the dot grid, panel px: paper RMS 0.004 / max 0.02, others 0.008 / 0.04
    rms_tol, max_tol = (0.004, 0.02) if lens == "paper" else (0.008, 0.04)
    assert np.isfinite(e).mean() == 1.0
    assert nanrms(e) <= rms_tol and np.nanmax(e) <= max_tol


def test_paper_methods_rank_as_expected():
    rig, spec, cap = _capture("paper")
    errs = {}
    for method, centroid in (("global", None), ("local", None), ("guided", None), ("guided", "weighted")):
        c = Calibration.from_capture(cap.image, spec, method=method, centroid=centroid)
        errs[(method, centroid)] = nanrms(_truth_error(c, rig, spec))
    # a homography cannot follow the lens (paper-like: ~6 camera px at the corners)
    assert errs[("global", None)] > 0.2
    # per-cell bilinear follows it; guided beats unguided; the unbiased centroid beats eq. (3)-(5)
    assert errs[("guided", None)] < 0.05 < errs[("global", None)]
    assert errs[("guided", "weighted")] < 0.5 * errs[("guided", None)]
    # issue 3 target for the guided map with unbiased centres: RMS <= 0.015 panel px
    assert errs[("guided", "weighted")] <= 0.015


def test_points_round_trip_and_match_the_truth():
    rig, spec, cap = _capture("barrel")
    calib = Calibration.from_capture(cap.image, spec)
    rng = np.random.default_rng(3)
    x0, y0, x1, y1 = spec.grid_bounds()
    p = np.stack([rng.uniform(x0, x1, 500), rng.uniform(y0, y1, 500)], axis=1)
    q = calib.to_camera(p)
    assert np.abs(calib.to_panel(q) - p).max() <= 1e-4  # issue 4: round trip <= 1e-4 px
    # camera px against the simulator's exact geometry (1.25 camera px per panel px)
    assert np.sqrt(np.mean(np.sum((q - rig(p)) ** 2, axis=1))) <= 0.01


def test_upside_down_camera_is_identified():
    rig, spec, cap = _capture("paper", 0, rotation_deg=180.0)
    calib = Calibration.from_capture(cap.image, spec, method="guided", centroid="weighted")
    assert abs(calib.report["orientation_deg"] - 180) < 5
    assert calib.report["n_found"] == spec.n_dots
    truth = rig(spec.dot_centers()).reshape(spec.rows, spec.cols, 2)
    assert np.nanmax(np.abs(calib.camera_xy - truth)) < 0.1  # never a map shifted by one dot


# measured: the panel's corners leave the frame (margin -89 / -89 / -215 camera px); dots found
# 96.4 % / 96.4 % / 82.2 %, max error 0.030 / 0.027 / 0.026 camera px. Calibration must succeed
# (it did), find at least the measured share less 2 points, and be within 2x the measured error
# (an index shift by one dot would be 25 camera px).
@pytest.mark.parametrize("overrides, found_min", [({"rotation_deg": 5.0}, 0.94),
                                                  ({"rotation_deg": -5.0}, 0.94),
                                                  ({"shift_x": 240.0, "shift_y": -130.0}, 0.80)])
def test_rotated_and_off_centre_cameras(overrides, found_min):
    rig, spec, cap = _capture("paper", 1, **overrides)
    calib = Calibration.from_capture(cap.image, spec, method="guided", centroid="weighted")
    truth = rig(spec.dot_centers()).reshape(spec.rows, spec.cols, 2)
    found = np.isfinite(calib.camera_xy[..., 0])
    assert found.mean() >= found_min
    assert np.abs(calib.camera_xy[found] - truth[found]).max() < 0.06


def test_bad_input_is_refused_clearly():
    rig, spec, cap = _capture("paper")
    with pytest.raises(InvalidInputError, match="dtype int32"):
        Calibration.from_capture(cap.image.astype(np.int32), spec)
    with pytest.raises(InvalidInputError, match="method must be one of"):
        Calibration.from_capture(cap.image, spec, method="magic")
    blank = np.full(cap.image.shape, 64, np.uint16)
    with pytest.raises(PatternNotFoundError, match=r"96x54 dots, but only 0 bright blobs.*peak 64 DN"):
        Calibration.from_capture(blank, spec)
    noise = np.random.default_rng(0).integers(60, 70, cap.image.shape).astype(np.uint16)
    with pytest.raises(PatternNotFoundError, match=r"only 0 bright blobs.*exposure right.*peak 69 DN"):
        Calibration.from_capture(noise, spec)
    wrong = DotGridSpec.for_panel(width=1920, height=1080, pitch=40, dot=3)
    with pytest.raises(PatternNotFoundError, match=r"48x27 = 1296 dots, but 5184 blobs.*does the spec match"):
        Calibration.from_capture(cap.image, wrong)


def test_cli_pipeline_and_refusals(tmp_path, capsys):
    rig, spec, cap = _capture("paper")
    spec.save(tmp_path / "pattern.json")
    write_image(tmp_path / "capture.tiff", cap.image)
    calib_path = tmp_path / "calib.npz"
    assert main(["calibrate", str(tmp_path / "capture.tiff"), "--pattern", str(tmp_path / "pattern.json"),
                 "-o", str(calib_path)]) == 0
    out = capsys.readouterr().out
    assert f"{spec.n_dots} of {spec.n_dots} dots" in out
    calib = Calibration.load(calib_path)
    assert calib.method == "smooth"
    e = _truth_error(calib, rig, spec)
    assert nanrms(e) <= 0.004  # the loaded file gives the same accuracy
    assert main(["rectify", str(calib_path), str(tmp_path / "capture.tiff"), "-o", str(tmp_path / "r")]) == 0
    import tifffile

    rect = tifffile.imread(tmp_path / "r" / "capture.tiff")
    assert rect.shape == spec.panel_shape and rect.dtype == np.float32
    # a rectified dot sits on its panel pixel: its 3x3 block is brighter than the ring around it
    x, y = spec.dot_centers()[spec.cols * 10 + 10].astype(int)
    assert rect[y, x] > 4 * np.nanmedian(rect[y - 8 : y + 9, x - 8 : x + 9])
    capsys.readouterr()

    # refusals: exit 2, one line, nothing written
    blank = np.full(cap.image.shape, 64, np.uint16)
    write_image(tmp_path / "blank.tiff", blank)
    write_image(tmp_path / "small.tiff", cap.image[:100, :100])
    (tmp_path / "junk.tiff").write_bytes(b"II*\x00" + b"\x01" * 50)
    for img in ("blank.tiff", "junk.tiff"):
        code = main(["calibrate", str(tmp_path / img), "--pattern", str(tmp_path / "pattern.json"),
                     "-o", str(tmp_path / "bad.npz")])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and err.startswith("panelrectify: error:")
        assert not (tmp_path / "bad.npz").exists()
    code = main(["rectify", str(calib_path), str(tmp_path / "small.tiff"), "-o", str(tmp_path / "r2")])
    err = capsys.readouterr().err
    assert code == 2 and "small.tiff" in err and "100x100" in err
    assert not (tmp_path / "r2").exists() or not list((tmp_path / "r2").iterdir())
