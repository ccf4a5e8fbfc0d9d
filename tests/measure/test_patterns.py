"""Luminance patterns: the interleaved sparse frames, sparse.json and the full-field frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from panelrectify.cli import main
from panelrectify.errors import PatternSpecError
from panelrectify.io import read_image
from panelrectify.measure.patterns import SparseSpec, render_full, render_sparse


@pytest.mark.parametrize("S", [2, 3, 4])
def test_sparse_frames_light_every_pixel_exactly_once(S):
    sp = SparseSpec(width=37, height=23, S=S, level=200)
    total = np.zeros(sp.panel_shape, np.int64)
    yy, xx = np.mgrid[0:23, 0:37]
    for dy, dx in sp.frames():
        img = render_sparse(sp, dy, dx)
        lit = img > 0
        assert np.array_equal(lit, (xx % S == dx) & (yy % S == dy))
        assert set(np.unique(img).tolist()) == {0, 200}
        total += lit
    assert (total == 1).all()


def test_pattern_sparse_command_writes_frames_and_json(tmp_path, capsys):
    out = tmp_path / "lp"
    assert main(["pattern", "--panel", "64x48", "--sparse", "3", "--level", "180", "-o", str(out)]) == 0
    d = json.loads((out / "sparse.json").read_text())
    assert d["kind"] == "sparse" and d["S"] == 3 and d["level"] == 180
    assert [(f["dy"], f["dx"]) for f in d["frames"]] == [(dy, dx) for dy in range(3) for dx in range(3)]
    for f in d["frames"]:
        img = read_image(out / f["file"])
        assert img.shape == (48, 64) and img.dtype == np.uint8
        assert f["file"] == f"sparse-3-{f['dy']}-{f['dx']}.png"
        assert int(img[f["dy"], f["dx"]]) == 180 and int(img.sum()) == 180 * int((img > 0).sum())
        assert int((img > 0).sum()) == len(range(f["dy"], 48, 3)) * len(range(f["dx"], 64, 3))
    assert SparseSpec.load(out) == SparseSpec(width=64, height=48, S=3, level=180)


def test_pattern_full_command(tmp_path):
    out = tmp_path / "f"
    assert main(["pattern", "--panel", "40x30", "--full", "--level", "128", "-o", str(out)]) == 0
    img = read_image(out / "full.png")
    assert img.shape == (30, 40) and (img == 128).all()
    assert np.array_equal(render_full(40, 30, 128), img)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--sparse", "1"], "S must be an int in 2..16"),
        (["--sparse", "3", "--level", "0"], "level must be"),
        (["--full", "--level", "300"], "level must be"),
        (["--level", "100"], "--level applies to --sparse and --full only"),
    ],
)
def test_bad_luminance_pattern_options_one_line_nothing_written(tmp_path, capsys, argv, match):
    out = tmp_path / "bad"
    assert main(["pattern", "--panel", "64x48", *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("panelrectify: error:") and match in err[0]
    assert not out.exists()


def test_sparse_spec_load_refuses_other_files(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"kind": "dot_grid", "schema_version": 1}))
    with pytest.raises(PatternSpecError, match="not a sparse pattern spec"):
        SparseSpec.load(p)
    with pytest.raises(PatternSpecError, match="frame"):
        render_sparse(SparseSpec(width=8, height=8, S=3), 3, 0)
