"""``panelrectify simulate`` (panelrectify.cli.simulate): the capture and truth files it writes
equal the library's render; --image, and its errors.

Rigs at ``scale=0.25`` (camera 1224×688, panel 960×540; 24×13 dots at pitch 40).
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from panelrectify.cli import simulate as simulate_cli
from panelrectify.errors import InvalidInputError, PatternSpecError
from panelrectify.simulate import Defects, Rig, preset_rig, render_dot_capture, simulate_capture

from helpers import dot_spec

SCALE = 0.25


def small_spec(rig: Rig):
    return dot_spec(rig, pitch=40)



def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="panelrectify simulate")
    simulate_cli.add_arguments(p)
    return p


def test_cli_writes_capture_and_truth(tmp_path, capsys):
    from panelrectify.io import read_image

    rig = preset_rig("barrel", scale=SCALE, k1=-0.5)
    spec = small_spec(rig)
    spec.save(tmp_path / "pattern.json")
    out, truth = tmp_path / "capture.tiff", tmp_path / "truth.npz"
    args = _parser().parse_args([
        "--pattern", str(tmp_path / "pattern.json"), "-o", str(out), "--truth", str(truth),
        "--lens", "barrel", "--scale", "0.25", "--k1", "-0.5", "--seed", "7",
        "--missing-dots", "0.05", "--dust", "2", "--hot-pixels", "3",
    ])
    assert simulate_cli.run(args) == 0
    assert "capture.tiff" in capsys.readouterr().out
    img = read_image(out)
    ref = render_dot_capture(spec, rig, seed=7, defects=Defects(missing_dots=0.05, dust=2, hot_pixels=3))
    assert img.dtype == np.uint16
    assert np.array_equal(img, ref.image)
    z = np.load(truth, allow_pickle=False)
    mx, my = rig.truth_map()
    assert z["map_x"].dtype == np.float64
    assert np.array_equal(z["map_x"], mx) and np.array_equal(z["map_y"], my)
    assert np.array_equal(z["missing_dots"], ref.defects_applied["missing_dots"])
    assert Rig.from_dict(__import__("json").loads(str(z["rig"]))) == rig
    np.testing.assert_array_equal(z["dots_xy"], ref.dot_truth())


def test_cli_image_and_errors(tmp_path):
    from panelrectify.io import write_image

    rig = preset_rig("paper", scale=SCALE)
    spec = small_spec(rig)
    spec.save(tmp_path / "pattern.json")
    photo = (np.random.default_rng(0).random(rig.panel_shape) * 255).astype(np.uint8)
    write_image(tmp_path / "photo.png", photo)
    out = tmp_path / "c.tiff"
    p = _parser()
    args = p.parse_args(["--pattern", str(tmp_path), "--image", str(tmp_path / "photo.png"),
                         "-o", str(out), "--scale", "0.25", "--no-noise"])
    assert simulate_cli.run(args) == 0
    ref = simulate_capture(photo, rig, noise=False)
    from panelrectify.io import read_image

    assert np.array_equal(read_image(out), ref.image)
    with pytest.raises(InvalidInputError, match="cannot be combined with --image"):
        simulate_cli.run(p.parse_args(["--pattern", str(tmp_path), "--image", str(tmp_path / "photo.png"),
                               "-o", str(out), "--scale", "0.25", "--missing-dots", "0.1"]))
    with pytest.raises(InvalidInputError, match="at --scale 1 has a 3840x2160 px panel"):
        simulate_cli.run(p.parse_args(["--pattern", str(tmp_path), "-o", str(out)]))
    with pytest.raises(PatternSpecError, match="does not exist"):
        simulate_cli.run(p.parse_args(["--pattern", str(tmp_path / "nope.json"), "-o", str(out)]))
