"""The README's promise end to end: capture → ``Calibration.from_capture`` → ``rectify`` of a later capture.

For each lens and method, against the simulator's exact truth (map error in panel px; the rectified
later capture of a textured panel in DN against the same capture resampled at the truth map), with
the figures and tolerances stored in ``bench/expected.json``: the file ``make bench`` prints and
compares, and the figures the README quotes. The computation is ``bench/bench_accuracy.py``'s, so
the text, the bench and the tests cannot drift apart. Small size (scale 0.25, 48x27 dots) here; full
size under ``slow``.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from helpers import ROOT, bench_module

acc = bench_module("bench_accuracy")
EXPECTED = acc.load_expected()
TOL = EXPECTED["tolerance"]


@pytest.fixture(scope="module", params=acc.LENSES)
def small_scene(request):
    return acc.make_scene(request.param, "small")


@pytest.fixture(scope="module", params=acc.LENSES)
def full_scene(request):
    return acc.make_scene(request.param, "full")


@pytest.mark.parametrize("variant", list(acc.VARIANTS))
def test_rectified_later_capture_matches_the_truth(small_scene, variant):
    """Every figure within its tolerance of the stored one (RMS 1.5x, p99 and max 2x, |gain| 2x or
    1e-4, coverage, dots found): a 5x map regression or a 1 % brightness error fails."""
    got = acc.figures(small_scene, variant)
    bad = acc.check(got, EXPECTED["small"][small_scene.lens][variant], TOL)
    assert not bad, f"{small_scene.lens} {variant}: " + "; ".join(bad)


@pytest.mark.slow
@pytest.mark.parametrize("variant", list(acc.VARIANTS))
def test_full_size_rectified_later_capture_matches_the_truth(full_scene, variant):
    got = acc.figures(full_scene, variant)
    bad = acc.check(got, EXPECTED["full"][full_scene.lens][variant], TOL)
    assert not bad, f"{full_scene.lens} {variant}: " + "; ".join(bad)


def test_the_check_catches_small_planted_errors():
    """The tolerances are tight enough for the bugs they are meant to catch (paper lens, smooth).

    Measured at this size: map RMS 0.0022 panel px, rectified 0.20 DN RMS, gain 3e-6. A 1 %
    brighter output shifts the gain by 1e-2 (100x the 1e-4 floor) and the DN RMS by ~10 DN; a map
    shifted by 0.01 camera px (0.008 panel px) raises the map RMS to ~0.008 (3.7x the stored).
    """
    from panelrectify import Calibration

    scene = acc.make_scene("paper", "small")
    want = EXPECTED["small"]["paper"]["smooth"]
    calib = Calibration.from_capture(scene.dots, scene.spec)
    d = calib.dense_map()
    rect = calib.rectify(scene.later)
    base = {"dots": calib.report["n_found"], **acc.map_figures(scene, d.map_x, d.map_y),
            **acc.dn_figures(scene, rect)}
    assert acc.check(base, want, TOL) == []

    bright = {**base, **acc.dn_figures(scene, rect * np.float32(1.01))}
    bad = acc.check(bright, want, TOL)
    assert any(b.startswith("dn_gain") for b in bad) and any(b.startswith("dn_rms") for b in bad)
    assert bright["dn_gain"] == pytest.approx(0.01, abs=1e-4)

    shifted = {**base, **acc.map_figures(scene, d.map_x + np.float32(0.01), d.map_y)}
    assert any(b.startswith("map_rms") for b in acc.check(shifted, want, TOL))
    assert 0.007 < shifted["map_rms"] < 0.009

    fewer = {**base, "dots": base["dots"] - 1}
    assert acc.check(fewer, want, TOL) == [f"dots {base['dots'] - 1} < {want['dots']} (stored)"]


def test_stored_figures_cover_every_lens_variant_and_statistic():
    keys = {"dots", "map_rms", "map_p99", "map_max", "map_coverage", "strip_rms", "strip_max",
            "dn_rms", "dn_p99", "dn_max", "dn_gain", "dn_coverage"}
    for size in ("small", "full"):
        assert set(EXPECTED[size]) == set(acc.LENSES), size
        for lens, rows in EXPECTED[size].items():
            assert set(rows) == set(acc.VARIANTS), (size, lens)
            for v, f in rows.items():
                assert set(f) == keys, (size, lens, v)
    # every tolerance factor is within 2x, as the house rules ask
    assert all(1.0 < f <= 2.0 for f in TOL["factor"].values())


def _readme_accuracy_rows() -> list[list[str]]:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"^\| lens \(corner displacement\) \|.*\n\|[-|: ]+\|\n((?:\|.*\|\n)+)", text, re.M)
    assert m, "README.md has no accuracy table headed '| lens (corner displacement) |'"
    return [[c.strip() for c in row.strip().strip("|").split("|")] for row in m.group(1).splitlines()]


def _agrees(printed: str, stored: float) -> bool:
    """``printed`` is ``stored`` rounded to the digits shown (one unit of the last digit of slack)."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return abs(float(printed) - stored) <= 10.0**-decimals + 1e-12


def test_readme_accuracy_table_quotes_the_stored_full_size_figures():
    """README's table (guided RMS / max, smooth RMS / max, smooth border strip RMS) = expected.json."""
    rows = _readme_accuracy_rows()
    assert len(rows) == len(acc.LENSES)
    full = EXPECTED["full"]
    for lens, (label, guided, smooth, strip) in zip(acc.LENSES, rows):
        assert lens in label.lower(), label
        g_rms, g_max = guided.split(" / ")
        s_rms, s_max = smooth.split(" / ")
        pairs = [(g_rms, full[lens]["guided"]["map_rms"]), (g_max, full[lens]["guided"]["map_max"]),
                 (s_rms, full[lens]["smooth"]["map_rms"]), (s_max, full[lens]["smooth"]["map_max"]),
                 (strip, full[lens]["smooth"]["strip_rms"])]
        for printed, stored in pairs:
            assert _agrees(printed, stored), (lens, printed, stored)
