"""measure/frames.py: the noise model against the simulator's Photometry, the flat field, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from panelrectify.errors import InvalidInputError
from panelrectify.measure.frames import estimate_noise, prepare, prepare_frames
from panelrectify.simulate import preset_rig
from panelrectify.simulate.frames import render_flat, simulate_measurement_set
from panelrectify.simulate.render import sensor_pattern, vignetting_map

RIG = preset_rig("paper", scale=0.2)


@pytest.fixture(scope="module")
def ms():
    return simulate_measurement_set(RIG, S=3, n_dark=2, n_flat=4, seed=11)


def _raw(ms):
    return [c.image for c in ms.captures], [d.image for d in ms.darks], [f.image for f in ms.flats]


def test_noise_model_matches_the_simulated_camera(ms):
    caps, darks, flats = _raw(ms)
    ph = ms.photometry
    nm = estimate_noise(darks, flats)
    # gain from ~2 × 500 tiles of 1024 px: statistical error ≈ 0.3 %; 2 % is 6σ
    assert nm.gain == pytest.approx(ph.gain, rel=0.02)
    # effective read noise at zero signal: read noise, dark-current shot noise, rounding
    eff = np.sqrt(ph.read_noise**2 + ph.gain**2 * ph.dark_current + 1 / 12)
    assert nm.read_dn == pytest.approx(eff, rel=0.03)


def test_prepare_removes_dark_vignetting_prnu_and_dust(ms):
    caps, darks, flats = _raw(ms)
    ph = ms.photometry
    before = [c.copy() for c in caps]
    cor, nm, info = prepare_frames(caps, darks, flats, S=3)
    assert all(np.array_equal(a, b) for a, b in zip(before, caps))  # inputs unchanged
    assert len(cor) == 9 and cor[0].dtype == np.float32 and cor[0].shape == RIG.camera_shape
    resp, dark_e, _ = sensor_pattern(RIG.camera_shape, ph)
    V = vignetting_map(RIG, ph)
    truth_flat = V * resp / (V * resp).mean()
    # normalised flat vs the true response: per-pixel RMS error within 1.3× the flats' own shot
    # noise (4 flats, ~2200 DN above dark on average), i.e. the flat adds nothing but its noise
    err = nm.flat / truth_flat - 1
    noise = np.sqrt(ph.gain * 0.7 * ph.full_well * V * resp * ph.gain / 4) / (0.7 * ph.full_well * V * resp * ph.gain)
    assert np.sqrt(np.mean(err**2)) < 1.3 * np.sqrt(np.mean(noise**2))
    assert abs(np.mean(err)) < 1e-3
    # corrected capture vs the noise-free signal divided by the true flat: the ratio's median is
    # the common scale (mean(V × resp)) to 0.2 %, whatever the pixel's vignetting
    sig = (ms.captures[4].expected.astype(np.float64) - ph.black_level - dark_e * ph.gain)
    lit = sig > 200
    r = cor[4][lit] / (sig[lit] / (V * resp)[lit])
    scale = (V * resp).mean()
    assert np.median(r) == pytest.approx(scale, rel=2e-3)
    # and uniform over the field: centre vs corners within 0.5 %
    yy, xx = np.nonzero(lit)
    cx, cy = RIG.camera_shape[1] / 2, RIG.camera_shape[0] / 2
    rr = np.hypot(xx - cx, yy - cy)
    inner, outer = r[rr < np.percentile(rr, 30)], r[rr > np.percentile(rr, 70)]
    assert np.median(inner) / np.median(outer) == pytest.approx(1.0, abs=5e-3)
    # variance model of a corrected frame: predicted vs the pair difference of two flats
    assert info["hot_pixels"] == ph.hot_pixels


def test_noise_model_variance_predicts_corrected_flat_differences(ms):
    caps, darks, flats = _raw(ms)
    cor, nm = prepare(caps, darks, flats, S=3)
    ph = ms.photometry
    fa = render_flat(RIG, photometry=ph, level=0.3, seed=101).image
    fb = render_flat(RIG, photometry=ph, level=0.3, seed=102).image
    dark = np.mean([d.astype(np.float64) for d in darks], axis=0)
    ca, cb = (fa - dark) / nm.flat, (fb - dark) / nm.flat
    pred = nm.variance(((ca + cb) / 2).astype(np.float32))
    ratio = np.mean((ca - cb) ** 2 / 2) / np.mean(pred)
    assert ratio == pytest.approx(1.0, abs=0.03)


def _bad(ms, what):
    caps, darks, flats = (list(x) for x in _raw(ms))
    if what == "count":
        caps = caps[:8]
    elif what == "size":
        caps[3] = caps[3][:-2]
    elif what == "dtype":
        darks[0] = darks[0].astype(np.float32)
    elif what == "nan":
        caps = [c.astype(np.float32) for c in caps]
        darks = [d.astype(np.float32) for d in darks]
        flats = [f.astype(np.float32) for f in flats]
        caps[2][10, 20] = np.nan
    elif what == "flat-zero":
        flats[1] = flats[1].copy()
        flats[1][:, :5] = 0
    elif what == "flat-sat":
        flats[0] = flats[0].copy()
        flats[0][100:110, 100:110] = 4095
    elif what == "dark-bright":
        darks = [c + 500 for c in caps[:2]]
    elif what == "one-flat":
        flats = flats[:1]
    return caps, darks, flats


@pytest.mark.parametrize("what, match", [
    ("count", "--sparse 3 needs exactly 9 captures"),
    ("size", r"capture 3 is \d+x\d+ px .* same camera"),
    ("dtype", "all frames must come from one camera"),
    ("nan", "NaN or inf pixel.*first at camera x=20, y=10"),
    ("flat-zero", "at 0 DN"),
    ("flat-sat", "saturated pixel"),
    ("dark-bright", "darks .* are brighter than capture"),
    ("one-flat", "at least 2 flat frames"),
])
def test_bad_input_is_refused_with_what_to_do(ms, what, match):
    caps, darks, flats = _bad(ms, what)
    with pytest.raises(InvalidInputError, match=match):
        prepare(caps, darks, flats, S=3)


def test_full_field_takes_one_capture(ms):
    caps, darks, flats = _raw(ms)
    with pytest.raises(InvalidInputError, match="without --sparse, measure takes one full-field capture"):
        prepare(caps[:2], darks, flats)
