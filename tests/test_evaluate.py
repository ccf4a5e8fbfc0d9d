"""The evaluation: the paper's Tables I-III on a simulated rig (half size), JSON and figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from panelrectify.cli import main
from panelrectify.evaluate import evaluate, format_tables, make_test_images, truth_error_panel_px


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    return evaluate(lens="barrel", scale=0.5, plot_dir=out), out


def test_methods_rank_and_meet_their_figures(results):
    res, _ = results
    m = res["methods"]
    rms = {k: v["truth_every_pixel_panel_px"]["rms"] for k, v in m.items()}
    # barrel at half size: ~90 camera px at the corners; a homography cannot follow it
    assert rms["none"] > rms["global"] > 1.0
    assert rms["global"] > 10 * rms["guided"]
    assert rms["guided"] > rms["smooth"]
    assert rms["smooth"] <= 0.008 and m["smooth"]["truth_every_pixel_panel_px"]["max"] <= 0.04
    assert m["smooth"]["truth_border_strip_panel_px"]["rms"] <= 0.05
    assert m["smooth"]["truth_coverage_of_grid"] == 1.0
    # in-sample (a) and held-out (b) re-detection agree with the truth (c) to within the
    # re-detection's own floor (bilinear resampling phase + noise, ~0.03 px RMS)
    for k in ("guided", "smooth"):
        a = m[k]["in_sample_dots_panel_px"]["rms"]
        b = m[k]["held_out_dots_panel_px"]["rms"]
        assert abs(a - b) < 0.03 and b < rms[k] + 0.05
        assert m[k]["dots_found"] == m[k]["dots_expected"]


def test_psnr_table_orders_methods(results):
    res, _ = results
    p = res["psnr_db"]
    for k in ("few", "medium", "many"):
        assert p["smooth"][k] >= p["global"][k] - 0.05
        assert p["global"][k] > p["none"][k]
    assert p["smooth"]["medium"] > p["none"]["medium"] + 3  # text and lines show misregistration
    assert all(15 < v < 60 for row in p.values() for v in row.values())


def test_tables_and_figures(results):
    res, out = results
    text = format_tables(res)
    for head in ("Table I", "Table II", "Table III", "22.37", "(b) held-out", "(c) vs truth map"):
        assert head in text
    for f in ("detected_dots.png", "distortion_field.png", "map_error.png"):
        assert (out / f).stat().st_size > 10_000
    json.dumps(res)  # every number is JSON-able


def test_truth_error_is_in_panel_px():
    # a map offset by 1.25 camera px in x, where the truth has 1.25 camera px per panel px -> 1 px
    y, x = np.mgrid[0:20, 0:30].astype(float)
    tx, ty = 1.25 * x + 3, 1.25 * y - 2
    e = truth_error_panel_px(tx + 1.25, ty, tx, ty)
    assert np.allclose(e, 1.0)


def test_test_images_have_the_panel_shape():
    imgs = make_test_images((108, 192))
    assert set(imgs) == {"few", "medium", "many", "white"}
    assert all(v.shape == (108, 192) and v.dtype == np.uint8 for v in imgs.values())
    # "many" (a photograph) has more edges than "few"
    edges = {k: float(np.abs(np.diff(v.astype(float), axis=1)).mean()) for k, v in imgs.items()}
    assert edges["many"] > edges["few"]


def test_cli_evaluate_json(tmp_path, capsys):
    code = main(["evaluate", "--scale", "0.5", "--no-psnr", "--methods", "global,guided",
                 "--json", str(tmp_path / "r.json")])
    assert code == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "Table III" not in out
    r = json.loads((tmp_path / "r.json").read_text())
    assert set(r["methods"]) == {"global", "guided"}
    assert main(["evaluate", "--methods", "magic"]) == 2
    assert "unknown method(s) magic" in capsys.readouterr().err
