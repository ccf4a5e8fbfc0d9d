"""measure/defects.py and measure/mura.py on a truth map with known defects and mura."""

from __future__ import annotations

import numpy as np
import pytest

from panelrectify.errors import InvalidInputError
from panelrectify.measure.defects import DefectThresholds, find_defects, local_median_at, local_reference
from panelrectify.measure.mura import mura_map, mura_stats
from panelrectify.simulate.panel import make_panel_truth


def _noisy(truth, rel_noise, seed=1, scale=250.0):
    g = np.random.default_rng(seed)
    f = truth.luminance * (1 + rel_noise * g.standard_normal(truth.panel_shape)) * scale
    return f.astype(np.float32)


def _score(truth, found):
    want = {(d["x"], d["y"]): d["kind"] for d in truth.defects()}
    got = {(d["x"], d["y"]): d["kind"] for d in found}
    missed = set(want) - set(got)
    false = set(got) - set(want)
    wrong = [k for k in want if k in got and got[k] != want[k]]
    return missed, false, wrong


@pytest.mark.parametrize("seed", [0, 1])
def test_all_defects_found_with_their_kind_no_false_ones(seed):
    # 1080×1920 with 3× the default defect density; 0.7 % per-pixel noise (≈ the S = 3 estimate)
    t = make_panel_truth((1080, 1920), seed=seed, dead=8, dim=12, bright=12)
    f = _noisy(t, 0.007, seed)
    f[:, :4] = np.nan  # out of view: never a defect, never in a median
    keep = t.defect_xy[:, 0] >= 4 + 7
    found = find_defects(f)
    missed, false, wrong = _score(t, found)
    missed = {m for m in missed if m[0] >= 11}
    assert not missed and not wrong
    assert len(false) == 0
    rel = {(d["x"], d["y"]): d["relative"] for d in found}
    for d in t.defects():
        if (d["x"], d["y"]) in rel and d["kind"] != "dead":
            # relative to the local median, within 4 noise σ of the truth's (0.7 % × √(1 + π/(2·225)))
            assert rel[(d["x"], d["y"])] == pytest.approx(d["relative"], abs=0.03 * d["relative"] + 1e-3)
    assert keep.sum() >= 30


def test_thresholds_are_configurable_and_checked():
    f = np.ones((60, 60), np.float32)
    f[20, 20] = 0.8
    f[40, 40] = 1.1
    assert [d["kind"] for d in find_defects(f)] == ["dim"]
    th = DefectThresholds(dim=0.75, bright=1.05)
    assert [d["kind"] for d in find_defects(f, thresholds=th)] == ["bright"]
    with pytest.raises(InvalidInputError, match="dead < dim < 1 < bright"):
        DefectThresholds(dim=1.2)
    with pytest.raises(InvalidInputError, match="odd int"):
        DefectThresholds(window=14)


def test_sigma_gate_drops_unmeasurable_pixels():
    f = np.ones((40, 40), np.float32)
    f[10, 10] = 0.7
    s = np.full(f.shape, 0.01, np.float32)
    assert len(find_defects(f, sigma=s)) == 1
    s[10, 10] = 0.2  # a 0.3 step at 0.2 σ is 1.5 σ: not reported
    assert find_defects(f, sigma=s) == []


def test_local_reference_tracks_the_exact_median_on_mura():
    t = make_panel_truth((540, 960), seed=2)
    f = _noisy(t, 0.007)
    ref = local_reference(f)
    g = np.random.default_rng(0)
    xy = np.stack([g.integers(0, 960, 2000), g.integers(0, 540, 2000)], 1)
    exact = local_median_at(f, xy)
    dev = ref[xy[:, 1], xy[:, 0]] / exact - 1
    # the fast reference: within 1 % everywhere (p100) of the exact sliding median, so the 10 %
    # candidate margin never hides a defect
    assert np.abs(dev).max() < 0.01


def test_mura_map_recovers_the_low_frequency_truth():
    t = make_panel_truth((1080, 1920), seed=4)
    f = _noisy(t, 0.007)
    found = find_defects(f)
    m = mura_map(f, defects=found)
    assert m.dtype == np.float32 and m.shape == t.panel_shape
    inner = (slice(20, -20), slice(20, -20))  # the Gaussian's border
    err = m[inner] / (t.mura[inner] / t.luminance.mean()) - 1
    # σ = 8 px smoothing of 0.7 % noise and 1 % scatter: ≈ 1.2 % / (2√π·8) ≈ 0.04 % RMS; the
    # blobs' and band's curvature adds less; 0.1 % RMS, 0.5 % max
    assert np.sqrt(np.mean(err**2)) < 1e-3
    assert np.abs(err).max() < 5e-3
    s = mura_stats(f, m, defects=found)
    truth_lf = t.mura / t.mura.mean()
    assert s["uniformity"] == pytest.approx(truth_lf.min() / truth_lf.max(), abs=3e-3)
    assert s["rms"] == pytest.approx(np.sqrt(np.mean((truth_lf - 1) ** 2)), rel=0.05)
    # block std falls towards the mura's own spread as blocks grow
    st = s["std_at_scale"]
    assert st["1"] > st["4"] > st["16"] >= st["64"] * 0.98
    assert st["1"] == pytest.approx(np.sqrt(0.01**2 + 0.007**2 + s["rms"] ** 2), rel=0.05)


def test_mura_map_nan_policy():
    f = np.ones((50, 50), np.float32)
    f[:, :10] = np.nan
    m = mura_map(f)
    assert np.isnan(m[:, :10]).all() and np.allclose(m[:, 10:], 1.0, atol=1e-6)


@pytest.mark.slow
def test_full_size_defects_all_found_at_most_5_false():
    t = make_panel_truth((2160, 3840), seed=0)
    f = _noisy(t, 0.007)
    missed, false, wrong = _score(t, find_defects(f))
    assert not missed and not wrong and len(false) <= 5
