"""The luminance simulator: panel truth, dark and flat frames, the camera's fixed pattern, whole sets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from panelrectify.errors import InvalidInputError
from panelrectify.simulate import preset_rig
from panelrectify.simulate.frames import (
    measurement_photometry,
    render_dark,
    render_flat,
    simulate_measurement_set,
)
from panelrectify.measure.defects import LOCAL_WINDOW as LOCAL_MEDIAN
from panelrectify.simulate.panel import make_panel_truth
from panelrectify.simulate.render import sensor_pattern, vignetting_map

RIG = preset_rig("paper", scale=0.2)


def test_panel_truth_statistics():
    t = make_panel_truth((432, 768), seed=3, scatter=0.01)
    assert t.luminance.shape == (432, 768)
    assert abs(t.luminance.mean() - 1) < 0.005
    assert abs(t.mura.mean() - 1) < 1e-9
    assert 0.01 < np.ptp(t.mura) < 0.2  # blobs of ±3 % and a 2 % band
    bad = np.zeros(t.panel_shape, bool)
    bad[t.defect_xy[:, 1], t.defect_xy[:, 0]] = True
    scat = (t.luminance / t.mura - 1)[~bad]
    # per-pixel scatter: RMS 1 % within 2 % (330 000 samples give ±0.12 % at 1σ)
    assert scat.std() == pytest.approx(0.01, rel=0.02)
    assert abs(scat.mean()) < 2e-4
    kinds = {k: int((t.defect_kind == k).sum()) for k in ("dead", "dim", "bright")}
    assert all(v >= 2 for v in kinds.values())
    r = LOCAL_MEDIAN // 2
    for d in t.defects():
        x, y = d["x"], d["y"]
        med = np.median(t.luminance[max(y - r, 0):y + r + 1, max(x - r, 0):x + r + 1])
        assert t.luminance[y, x] / med == pytest.approx(d["relative"], rel=1e-12)
        lo, hi = {"dead": (0, 0.1), "dim": (0.3, 0.75), "bright": (1.28, 1.75)}[d["kind"]]
        assert lo <= d["relative"] <= hi
    dist = np.abs(t.defect_xy[:, None] - t.defect_xy[None]).max(-1) + np.eye(len(t.defect_xy), dtype=int) * 99
    assert dist.min() >= 10
    t2 = make_panel_truth((432, 768), seed=3, scatter=0.01)
    assert np.array_equal(t.luminance, t2.luminance)
    assert not np.array_equal(t.luminance, make_panel_truth((432, 768), seed=4).luminance)


def test_sparse_drives_tile_the_truth():
    t = make_panel_truth((64, 96), seed=0)
    total = sum(t.sparse_drive(3, dy, dx, 0.5) for dy in range(3) for dx in range(3))
    assert np.allclose(total, 0.5 * t.luminance, rtol=0, atol=0)
    d = t.sparse_drive(3, 1, 2)
    assert d[1, 2] == t.luminance[1, 2] and d[1, 3] == 0 and d[4, 5] == t.luminance[4, 5]
    with pytest.raises(InvalidInputError, match="dy, dx < S"):
        t.sparse_drive(3, 3, 0)


def test_dark_frame_statistics_match_the_model():
    ph = measurement_photometry(RIG)
    d1 = render_dark(RIG, photometry=ph, seed=1).image.astype(np.float64)
    d2 = render_dark(RIG, photometry=ph, seed=2).image.astype(np.float64)
    _, dark_e, hot_xy = sensor_pattern(RIG.camera_shape, ph)
    hot = np.zeros(RIG.camera_shape, bool)
    hot[hot_xy[:, 1], hot_xy[:, 0]] = True
    assert hot.sum() == ph.hot_pixels
    # mean: black level + gain × dark current, within 0.05 DN (≈ 500 000 pixels, σ 2.2 DN)
    assert d1[~hot].mean() == pytest.approx(ph.black_level + ph.gain * ph.dark_current, abs=0.05)
    # pair-difference variance / 2 = read² + gain² × dark shot noise + 1/12 (rounding), within 2 %
    want = ph.read_noise**2 + ph.gain**2 * ph.dark_current + 1 / 12
    assert np.var((d1 - d2)[~hot]) / 2 == pytest.approx(want, rel=0.02)
    # hot pixels: their dark signal (300..3000 e-) is there in every dark
    assert (d1[hot] - ph.black_level > 0.9 * 300 * ph.gain).all()
    assert np.allclose(d1[hot], d2[hot], rtol=0.15)


def test_flat_frames_photon_transfer_and_fixed_pattern():
    ph = measurement_photometry(RIG)
    f1 = render_flat(RIG, photometry=ph, seed=1)
    f2 = render_flat(RIG, photometry=ph, seed=2)
    resp, dark_e, _ = sensor_pattern(RIG.camera_shape, ph)
    V = vignetting_map(RIG, ph)
    # noise-free flat = level × FW × V × (PRNU × dust) + dark, exactly
    want = (0.7 * ph.full_well * V * resp + dark_e) * ph.gain + ph.black_level
    assert np.allclose(f1.expected, want, rtol=1e-6)
    assert np.array_equal(f1.expected, f2.expected)
    assert f1.image.max() < ph.adc_max  # never saturated
    # photon transfer: var(f1 − f2)/2 = gain × signal + read² + 1/12, per 32×32 tile, RMS of the
    # tile ratios within 2 % of 1 (each tile's variance has ±9 % scatter; ~500 tiles)
    a, b = f1.image.astype(np.float64), f2.image.astype(np.float64)
    sig = f1.expected.astype(np.float64) - ph.black_level
    t = 32
    H, W = (s // t * t for s in a.shape)
    def tiles(x):
        return x[:H, :W].reshape(H // t, t, W // t, t)
    var = tiles(a - b).var(axis=(1, 3)) / 2
    model = ph.gain * tiles(sig).mean(axis=(1, 3)) + ph.read_noise**2 + 1 / 12
    ratio = var / model
    assert np.median(ratio) == pytest.approx(1.0, abs=0.02)
    # PRNU is 0.5 % RMS and common to all frames of the camera (same camera_seed)
    prnu = resp / np.median(resp)
    assert np.std(prnu[np.abs(prnu - 1) < 0.05]) == pytest.approx(0.005, rel=0.05)
    other = dataclasses.replace(ph, camera_seed=ph.camera_seed + 1)
    assert not np.array_equal(sensor_pattern(RIG.camera_shape, other)[0], resp)


@pytest.fixture(scope="module")
def mset():
    return simulate_measurement_set(RIG, S=3, n_dark=2, n_flat=2, seed=5)


def test_measurement_set_levels_and_prnu_in_captures(mset):
    ph = mset.photometry
    peaks = [int(c.image.max()) for c in mset.captures]
    # well exposed, never saturated: the brightest pixel between 60 % and 90 % of the ADC range
    assert 0.6 * ph.adc_max < max(peaks) < 0.9 * ph.adc_max
    assert len(mset.captures) == 9 and len(mset.darks) == 2 and len(mset.flats) == 2
    # the captures carry the same PRNU/dust response as the flats: expected / (noise-free render
    # without the fixed pattern) is the response exactly
    bare = dataclasses.replace(ph, prnu=0.0, sensor_dust=0, dark_current=0.0, hot_pixels=0)
    from panelrectify.simulate import simulate_capture

    c0 = mset.captures[0]
    ref = simulate_capture(mset.truth.sparse_drive(3, 0, 0), RIG, photometry=bare, noise=False)
    resp, dark_e, _ = sensor_pattern(RIG.camera_shape, ph)
    lit = ref.expected - ph.black_level > 50
    got = (c0.expected.astype(np.float64) - ph.black_level - dark_e * ph.gain)[lit]
    assert np.allclose(got / (ref.expected[lit] - ph.black_level), resp[lit], rtol=1e-4)


def test_measurement_set_writes_files(tmp_path, mset):
    from panelrectify.io import read_image
    from panelrectify.measure.patterns import SparseSpec
    from panelrectify.simulate.frames import write_measurement_set

    paths = write_measurement_set(tmp_path / "ms", mset)
    assert len(paths["captures"]) == 9
    assert SparseSpec.load(tmp_path / "ms").S == 3
    img = read_image(paths["captures"][4])
    assert np.array_equal(img, mset.captures[4].image)
    z = np.load(paths["truth"], allow_pickle=False)
    assert np.array_equal(z["luminance"], mset.truth.luminance)
    assert z["defect_kind"].tolist() == mset.truth.defect_kind.tolist()
    assert z["map_x"].shape == RIG.panel_shape


def test_simulate_measurement_set_refuses_bad_options():
    with pytest.raises(InvalidInputError, match="S must be"):
        simulate_measurement_set(RIG, S=1)
    with pytest.raises(InvalidInputError, match="n_flat"):
        simulate_measurement_set(RIG, S=3, n_flat=0)


def test_measurement_set_has_a_seed_for_every_frame_at_large_S():
    # S = 8: 1 + 64 + 2 + 2 = 69 frames, more than the 64 seeds that were once drawn up front
    ms = simulate_measurement_set(preset_rig("paper", scale=0.1), S=8, n_dark=2, n_flat=2, seed=1)
    assert len(ms.captures) == 64 and len(ms.darks) == 2 and len(ms.flats) == 2
    # every frame its own noise: no two flats alike
    assert not np.array_equal(ms.flats[0].image, ms.flats[1].image)
