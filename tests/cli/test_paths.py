"""Command-line paths through ``panelrectify.cli.main`` (and one process), each against the library call.

``demo`` at a small scale, ``simulate``, ``python -m panelrectify``, ``calibrate --method`` and
``--centroid``, ``rectify --dtype uint16``: the output of each is compared with what the library
gives for the same input, so a flag that is parsed but ignored fails.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys

import numpy as np
import pytest
import tifffile

from panelrectify import Calibration, DotGridSpec, render_pattern
from panelrectify.calibrate.calibration import METHODS
from panelrectify.cli import main
from panelrectify.io import read_image, write_image
from panelrectify.simulate import preset_rig, render_dot_capture, simulate_capture

from helpers import dot_capture, dot_spec

SCALE = 0.25  # 1224x688 camera, 960x540 panel; 48x27 dots at pitch 20 (3x3 px dots, as at full size)


@functools.lru_cache(maxsize=1)
def _scene():
    """(spec, dot capture, later capture of a textured panel) for the paper lens at SCALE."""
    rig, spec, cap = dot_capture("paper", SCALE)
    h, w = rig.panel_shape
    dots = cap.image
    yy, xx = np.mgrid[0:h, 0:w]
    panel = 0.5 + 0.3 * np.sin(xx / 3.1) * np.cos(yy / 4.3)  # drive 0.2..0.8, edges every few px
    later = simulate_capture(panel, rig, seed=1).image
    return spec, dots, later


@pytest.fixture
def files(tmp_path):
    spec, dots, later = _scene()
    spec.save(tmp_path / "pattern.json")
    write_image(tmp_path / "dots.tiff", dots)
    write_image(tmp_path / "later.tiff", later)
    return tmp_path


def _one_error_line(err: str) -> None:
    assert err.count("\n") == 1 and err.startswith("panelrectify: error:"), err


# ---------------------------------------------------------------------------------- demo
def test_demo_at_a_small_scale_prints_the_tables_it_writes(tmp_path, capsys):
    """``demo --scale 0.1`` (19x10 dots): every method runs; the printed Table I is the JSON's.

    Measured (paper lens, scale 0.1, seed 0): truth RMS inside the grid none 0.31, global 0.051,
    guided 0.035, smooth 0.0053 panel px; PSNR 'medium' smooth 24.97 dB, none 24.30 dB.
    """
    assert main(["demo", "--scale", "0.1", "--json", str(tmp_path / "demo.json")]) == 0
    out = capsys.readouterr().out
    res = json.loads((tmp_path / "demo.json").read_text())
    assert res["rig"]["camera_shape"] == [275, 490] and res["rig"]["pattern"]["cols"] == 19
    assert set(res["methods"]) == {"none", *METHODS}
    for name, m in res["methods"].items():
        s = m["truth_every_pixel_panel_px"]
        row = f"| {name} | (c) vs truth map, every pixel inside the dot grid | {s['max']:.4f} | "
        assert row in out, row
        assert f"| {s['rms']:.4f} | {s['count']} |" in out.split(row)[1].splitlines()[0]
        assert m["truth_coverage_of_grid"] == 1.0
    rms = {k: v["truth_every_pixel_panel_px"]["rms"] for k, v in res["methods"].items()}
    assert rms["smooth"] <= 1.5 * 0.0053  # RMS: 1.5x the measured figure
    assert rms["none"] > 4 * rms["global"] > 4 * rms["smooth"]
    psnr = res["psnr_db"]
    for name, row in psnr.items():
        assert f"| {name} | {row['few']:.2f} | {row['medium']:.2f} | {row['many']:.2f} |" in out
    assert psnr["smooth"]["medium"] > psnr["none"]["medium"] + 0.3  # measured +0.67 dB
    assert "22.37" in out and "Table II" in out


# ---------------------------------------------------------------------------------- simulate
def test_simulate_through_main_equals_the_library(tmp_path, capsys):
    rig = preset_rig("fisheye", scale=SCALE)
    spec = dot_spec(rig)
    spec.save(tmp_path / "pattern.json")
    argv = ["simulate", "--pattern", str(tmp_path / "pattern.json"), "-o", str(tmp_path / "c.tiff"),
            "--truth", str(tmp_path / "t.npz"), "--lens", "fisheye", "--scale", str(SCALE),
            "--seed", "3"]
    assert main(argv) == 0
    assert "c.tiff" in capsys.readouterr().out
    ref = render_dot_capture(spec, rig, seed=3)
    assert np.array_equal(read_image(tmp_path / "c.tiff"), ref.image)
    with np.load(tmp_path / "t.npz", allow_pickle=False) as z:
        tx, ty = rig.truth_map()
        assert np.array_equal(z["map_x"], tx) and np.array_equal(z["map_y"], ty)
    # a pattern for another panel size: exit 2, one line, nothing written
    bad = argv[:]
    bad[bad.index(str(SCALE))] = "0.5"
    bad[bad.index(str(tmp_path / "c.tiff"))] = str(tmp_path / "c2.tiff")
    assert main(bad) == 2
    _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "c2.tiff").exists()


# ---------------------------------------------------------------------------------- python -m
def test_python_dash_m_runs_the_tool(tmp_path):
    run = functools.partial(subprocess.run, capture_output=True, text=True, timeout=120)
    r = run([sys.executable, "-m", "panelrectify", "pattern", "--panel", "320x240", "--pitch", "20",
             "-o", str(tmp_path / "pat")])
    assert r.returncode == 0, r.stderr
    assert "16x12 = 192 dots" in r.stdout
    got = DotGridSpec.load(tmp_path / "pat" / "pattern.json")
    assert got == DotGridSpec.for_panel(width=320, height=240, pitch=20)
    assert np.array_equal(read_image(tmp_path / "pat" / "pattern.png"), render_pattern(got))
    r = run([sys.executable, "-m", "panelrectify", "calibrate", str(tmp_path / "missing.tiff"),
             "--pattern", str(tmp_path / "pat" / "pattern.json"), "-o", str(tmp_path / "c.npz")])
    assert r.returncode == 2 and "missing.tiff" in r.stderr and "Traceback" not in r.stderr
    _one_error_line(r.stderr)
    assert not (tmp_path / "c.npz").exists()


# ---------------------------------------------------------------------------------- calibrate
def _cli_calibration(files, *extra: str) -> Calibration:
    out = files / "c.npz"
    assert main(["calibrate", str(files / "dots.tiff"), "--pattern", str(files / "pattern.json"),
                 "-o", str(out), *extra]) == 0
    return Calibration.load(out)


@pytest.mark.parametrize("method", METHODS)
def test_calibrate_method_flag_gives_the_library_result(files, capsys, method):
    spec, dots, _ = _scene()
    got = _cli_calibration(files, "--method", method)
    want = Calibration.from_capture(dots, spec, method=method)
    assert got.method == method and type(got.model) is type(want.model)
    assert f"method {method} (centroid {want.report['centroid']})" in capsys.readouterr().out
    np.testing.assert_array_equal(got.camera_xy, want.camera_xy)
    p = spec.dot_centers()[::7]
    # the model, written and read back, maps like the library's (float64 round trip)
    assert np.abs(got.to_camera(p) - want.to_camera(p)).max() < 1e-9


@pytest.mark.parametrize("method, centroid", [("guided", "weighted"), ("smooth", "threshold")])
def test_calibrate_centroid_flag_is_used(files, method, centroid):
    spec, dots, _ = _scene()
    got = _cli_calibration(files, "--method", method, "--centroid", centroid)
    assert got.report["centroid"] == centroid
    want = Calibration.from_capture(dots, spec, method=method, centroid=centroid)
    np.testing.assert_array_equal(got.camera_xy, want.camera_xy)
    default = Calibration.from_capture(dots, spec, method=method)
    # the two estimators differ by the thresholded centroid's pixel-phase bias (~0.05 camera px)
    assert np.nanmax(np.abs(got.camera_xy - default.camera_xy)) > 0.01


# ---------------------------------------------------------------------------------- rectify
@pytest.mark.parametrize("dtype", ["float32", "uint16"])
def test_rectify_dtype_equals_the_library_call(files, dtype):
    spec, dots, later = _scene()
    calib = Calibration.from_capture(dots, spec)
    calib.save(files / "c.npz")
    argv = ["rectify", str(files / "c.npz"), str(files / "later.tiff"), "-o", str(files / "r")]
    assert main(argv + (["--dtype", dtype] if dtype != "float32" else [])) == 0
    got = tifffile.imread(files / "r" / "later.tiff")
    want = calib.rectify(later, dtype=dtype)
    assert got.dtype == np.dtype(dtype) and got.shape == spec.panel_shape
    np.testing.assert_array_equal(got, want)
    if dtype == "uint16":  # rounded from the exact value: within 0.5 DN of the float32 output
        f = calib.rectify(later)
        ok = np.isfinite(f)
        assert ok.mean() > 0.99
        assert np.abs(got[ok] - f[ok].astype(np.float64)).max() <= 0.5 + 1e-3
