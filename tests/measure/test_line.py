"""A measurement that survives the line: the rig moved since the calibration (registration of the
frames) and the panel's light varying from frame to frame (frame gains), against the simulator's
exact truth (``simulate.line``). Full size: bench/bench_line.py.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from panelrectify.calibrate import Calibration
from panelrectify.errors import InvalidInputError
from panelrectify.measure.frames import prepare_frames
from panelrectify.measure.gains import apply_gains, frame_gains, reference_gains
from panelrectify.measure.register import register_frames
from panelrectify.measure.run import measure_arrays
from panelrectify.simulate import preset_rig
from panelrectify.simulate.frames import simulate_measurement_set
from panelrectify.simulate.line import LineConditions, parse_drift

SCALE = 0.2
#: a rig knocked by about a pixel and turned, warming up (a little more per frame), and a panel
#: whose light flickers 0.4 % (1 σ) from frame to frame
LINE = LineConditions(drift=(0.8, -0.55, 0.02), drift_step=(0.01, 0.005, 0.0005), gain_sigma=0.004,
                      reference=True, seed=5)


@functools.lru_cache(maxsize=2)
def _set(moved: bool):
    rig = preset_rig("paper", scale=SCALE)
    ms = simulate_measurement_set(rig, S=3, n_dark=2, n_flat=2, seed=4, conditions=LINE if moved else None)
    calib = Calibration.from_capture(ms.dots.image, ms.spec)
    corrected, _, _ = prepare_frames([c.image for c in ms.captures], [d.image for d in ms.darks],
                                     [f.image for f in ms.flats], S=3)
    return ms, calib, corrected


def _truth_field(ms, calib, k, n=25):
    """Frame ``k``'s true displacement (camera px) at panel points, and where the map puts them."""
    hp, wp = ms.rig.panel_shape
    g = np.stack(np.meshgrid(np.linspace(0, wp - 1, n), np.linspace(0, hp - 1, n)), -1).reshape(-1, 2)
    return LINE.rig(ms.rig, k)(g) - ms.rig(g), calib.compact_map().points(g)


def test_registration_finds_each_frames_drift_to_a_hundredth_of_a_pixel():
    ms, calib, corrected = _set(True)
    reg = register_frames(calib, corrected, 3)
    for k in range(9):
        true, at = _truth_field(ms, calib, k)
        err = np.hypot(*(reg.displacement(k, at) - true).T)
        # max over a 25x25 grid of the panel against the simulator's own moved rig: the target is
        # 0.02 px; measured 0.004-0.008 px (the calibration's own error is ~0.001 px RMS)
        assert err.max() <= 0.012, (k, err.max())
        f = reg.frames[k]
        assert f["centre_px"] == pytest.approx(ms.info["conditions"]["frames"][k]["centre_px"], abs=0.01)
        assert f["turn_deg"] == pytest.approx(LINE.pose(k)[2], abs=5e-4)
        assert f["kept"] > 0.95


def test_registration_follows_an_integer_shift_exactly():
    ms, calib, corrected = _set(True)
    reg = register_frames(calib, corrected, 3)
    # the same frames moved by exactly one camera px to the left (back to about -0.2 px): one px
    # less, everywhere, to 0.01 px (max over a 25x25 grid)
    reg1 = register_frames(calib, [np.roll(c, -1, axis=1) for c in corrected], 3)
    _, at = _truth_field(ms, calib, 0)
    for k in range(9):
        d = reg1.displacement(k, at) - reg.displacement(k, at)
        assert np.abs(d - [-1.0, 0.0]).max() <= 0.01, (k, np.abs(d - [-1.0, 0.0]).max())


def test_drift_and_flicker_are_corrected_and_reported():
    ms, calib, _ = _set(True)
    out = measure_arrays(calib, [c.image for c in ms.captures], [d.image for d in ms.darks],
                         [f.image for f in ms.flats], S=3)
    truth = ms.truth.luminance
    good = np.ones(truth.shape, bool)
    good[ms.truth.defect_xy[:, 1], ms.truth.defect_xy[:, 0]] = False
    r = out.luminance / truth
    m = np.isfinite(r) & good
    med = np.median(r[m])
    rel = r / med - 1
    # the error against the estimator's own 1-σ (the photon floor with the footprints it solved
    # with): 1.0-1.1 on undisturbed sets (test_estimate); the drift uncorrected gives 2.5
    pull = rel[m] / (out.sigma[m] / (med * truth[m]))
    assert 0.9 <= float(np.sqrt(np.mean(pull ** 2))) <= 1.12
    # the S x S periodic error (mean relative error per frame's pixels, less their mean): 0.4 %
    # flicker left in prints ~0.5 %; the target is 0.05 %
    ph = np.array([[rel[dy::3, dx::3][m[dy::3, dx::3]].mean() for dx in range(3)] for dy in range(3)])
    assert np.abs(ph - ph.mean()).max() <= 5e-4
    rep = out.report
    assert rep["registration"]["applied"] and len(rep["registration"]["frames"]) == 9
    g_true = np.array([f["gain"] for f in ms.info["conditions"]["frames"][:9]])
    assert np.ravel(rep["frame_gains"]["gains"]) == pytest.approx(g_true / g_true.mean(), abs=2e-4)
    assert any("registered and corrected" in w for w in rep["warnings"])  # 1.2 px > 0.25 px
    assert rep["psf"]["centre_offset_px"] < 0.02  # no PSF centre warning: the footprints are where the light is


def test_a_swapped_frame_is_still_refused_after_the_rig_moved():
    ms, calib, _ = _set(True)
    caps = [c.image for c in ms.captures]
    caps[1], caps[2] = caps[2], caps[1]
    with pytest.raises(InvalidInputError, match="holds the light of sparse frame"):
        measure_arrays(calib, caps, [d.image for d in ms.darks], [f.image for f in ms.flats], S=3)


def test_a_drift_beyond_the_lattice_is_refused():
    from panelrectify.measure.line import registration_step

    ms, calib, corrected = _set(True)
    # 0.8 + 2 camera px: beyond half the lattice (1.9 px), the fits lock onto the neighbouring
    # site, a whole lattice step (3 panel px) off; the panel's left edge then reads dark
    with pytest.raises(InvalidInputError, match="whole lattice step .* calibrate again"):
        registration_step(calib, [np.roll(c, 2, axis=1) for c in corrected], 3, None, True)


def _column_panel(period, S=3, shape=(360, 480), amp=0.01, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:shape[0], :shape[1]]
    smooth = 1 + 0.03 * np.sin(xx / 97.0) * np.cos(yy / 61.0)
    pattern = 1 + amp * np.cos(2 * np.pi * xx / period)
    scatter = 1 + 0.01 * rng.standard_normal(shape)
    return smooth * pattern * scatter, pattern


@pytest.mark.parametrize("period", [2, 4, 5, 7.5])
def test_frame_gains_keep_a_panel_column_pattern_of_another_period(period):
    lum, pattern = _column_panel(period)
    g = 1 + 0.004 * np.random.default_rng(1).standard_normal((3, 3))
    G = np.tile(g, (120, 160))
    est, info = frame_gains(lum * G, 3)
    # the gains (their mean fixed at 1) whatever the panel's pattern of period != 3, within 4 of
    # their reported 1-σ (the 1 % scatter and the pattern over sqrt(19200 blocks): 0.7-1.2e-4);
    # 0.4 % gains left in fail it by 10x
    err = np.abs(est - g / g.mean()).ravel()
    assert (err <= 4 * np.array(info["sigma"])).all() and err.max() <= 5e-4, (err, info["sigma"])
    flux, _ = apply_gains(lum * G, np.ones_like(lum), est)
    got = flux / (lum / pattern)
    col = got.mean(axis=0) / got.mean()
    # the 1 % column pattern is still there: its amplitude in the corrected map (least squares)
    c = np.cos(2 * np.pi * np.arange(len(col)) / period)
    amp = float(np.sum((col - 1) * c) / np.sum(c * c))
    assert amp == pytest.approx(0.01, abs=0.001)


def test_a_column_pattern_of_period_s_goes_with_the_gains_unless_a_reference_says_otherwise():
    lum, pattern = _column_panel(3)
    est, _ = frame_gains(lum, 3)
    # the panel's own period-3 pattern is taken for frame gains: cos(2 pi DX / 3) per column phase
    assert est[0] == pytest.approx(pattern[0, :3] / pattern[0, :3].mean(), abs=2e-4)
    # gains from a retake of frame (0, 0) know nothing of the panel's pattern: a light trend of
    # +0.9 % over the set, linear in each frame's time
    view = np.ones((50, 50), bool)
    first = np.full((50, 50), 100.0)
    g, info = reference_gains(first, first * 1.009, view, 3)
    assert info["reference_over_first"] == pytest.approx(1.009)
    want = 1 + 0.009 * np.arange(9) / 9
    assert np.ravel(g) == pytest.approx(want / want.mean(), abs=1e-9)


def test_line_conditions_and_their_truth():
    assert parse_drift("0.8,-0.5", "--drift") == (0.8, -0.5, 0.0)
    with pytest.raises(InvalidInputError, match="--drift '1,x': expected DX,DY"):
        parse_drift("1,x", "--drift")
    with pytest.raises(InvalidInputError, match="gain_sigma"):
        LineConditions(gain_sigma=-0.1)
    rig = preset_rig("paper", scale=SCALE)
    t = LINE.truth(rig, 10)
    assert len(t["frames"]) == 10 and t["frames"][9]["pose"] == pytest.approx([0.89, -0.505, 0.0245])
    assert t["frames"][0]["centre_px"] == pytest.approx([0.8, -0.55], abs=1e-6)  # the pinhole image moves exactly
    assert np.std(LineConditions(gain_sigma=0.004).gains(400)) == pytest.approx(0.004, rel=0.1)


def test_the_calibration_of_another_lens_is_still_refused():
    from helpers import dot_capture

    ms, _, _ = _set(True)
    _, spec, cap = dot_capture("barrel", SCALE, seed=1)
    other = Calibration.from_capture(cap.image, spec)
    # the barrel's map is ~40 px from the paper's at this size: no lattice fits it, registration
    # is not applied, and the lattice check says what is wrong
    with pytest.raises(InvalidInputError, match="not where the calibration puts the panel's pixels"):
        measure_arrays(other, [c.image for c in ms.captures], [d.image for d in ms.darks],
                       [f.image for f in ms.flats], S=3)


def test_a_colour_on_every_other_pixel_is_registered_on_its_own_lattice():
    """PenTile red at S = 3: a frame's red pixels have no red side neighbours (a checkerboard), so
    the anchors' neighbours are the colour's own: the diagonals and two steps along x and y."""
    from panelrectify.layout import load_layout

    rig = preset_rig("paper", scale=SCALE)
    lay = load_layout("pentile-rgbg")
    moved = LineConditions(drift=(0.6, -0.4, 0.01))
    ms = simulate_measurement_set(rig, S=3, n_dark=2, n_flat=2, seed=4, layout=lay, color="R",
                                  conditions=moved)
    calib = Calibration.from_capture(ms.dots.image, ms.spec)
    corrected, _, _ = prepare_frames([c.image for c in ms.captures], [d.image for d in ms.darks],
                                     [f.image for f in ms.flats], S=3)
    sub = lay.geometry("R", rig.panel_shape)
    reg = register_frames(calib, corrected, 3, subpixel=sub)
    for k in (0, 4, 8):
        # measured at scale 0.2: 0.0004-0.002 px from the simulator's drift at the centre
        assert reg.frames[k]["centre_px"] == pytest.approx(ms.info["conditions"]["frames"][k]["centre_px"],
                                                           abs=0.01)
        assert reg.frames[k]["turn_deg"] == pytest.approx(0.01, abs=1e-3)


def test_a_turned_rig_leaves_no_pixel_taken_for_stuck_on():
    """The stuck search reads all frames at each pixel's camera position: where the frames put it
    (the registration's mean field), not where the map does — a turn of 0.25° moves the corners by
    about a lattice step, and there a neighbour's light sat at the map's position in every frame
    (measured: 1185 false stuck pixels and 28 425 neighbours masked; now none)."""
    rig = preset_rig("paper", scale=SCALE)
    ms = simulate_measurement_set(rig, S=3, n_dark=2, n_flat=2, seed=4,
                                  conditions=LineConditions(drift=(0.5, -0.3, 0.25)))
    calib = Calibration.from_capture(ms.dots.image, ms.spec)
    out = measure_arrays(calib, [c.image for c in ms.captures], [d.image for d in ms.darks],
                         [f.image for f in ms.flats], S=3)
    assert out.report["stuck"]["pixels"] == [] and out.report["coverage"]["fraction"] == 1.0
    assert sum(out.report["defects"]["counts"].values()) == len(ms.truth.defect_xy)
