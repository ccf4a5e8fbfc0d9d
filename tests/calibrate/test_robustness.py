"""Calibration under production dirt and awkward camera placement, against the simulator's truth.

Dirt (issue text): 5 % missing dots, 40 dust particles on the sensor (dark blobs 3-15 px across),
500 hot pixels, 50 bright particles on the panel, 20 saturated dots, low light (full well 1500 e-)
with 80 % vignetting in the corners. Targets where the dense map says valid, inside the dot grid:
RMS <= 0.015 panel px, coverage >= 97 %, no valid pixel off by more than 0.5 panel px; bad dots are
rejected (and listed with index and reason) or measured correctly.

Placement: offsets of +-10 % of the frame, rotations of +-5 deg, a quarter of the panel outside the
frame on each side, a camera mounted upside down with an offset: every dot found must sit at its
true index (a shift by one dot is a whole pitch, 25 camera px at scale 0.5), the map accurate where
valid; a fiducial outside the frame must be refused with a message saying so.

Most cases run at scale 0.5 (2448x1376 camera, 1920x1080 panel, 96x54 dots at pitch 20: the
full-size layout halved; the dots keep their camera size, 3.75 px, so the blob-level behaviour is
the same). The same defect counts on a quarter of the area are 4x the full-size density, a harder
case. Full size is marked slow.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial import cKDTree

from panelrectify.calibrate.calibration import Calibration
from panelrectify.errors import PatternNotFoundError
from panelrectify.evaluation.paper import grid_region, truth_error_panel_px
from panelrectify.simulate import Defects, Photometry

from helpers import dot_capture, nanrms

SCALE = 0.5
DIRT = Defects(missing_dots=0.05, dust=40, hot_pixels=500, particles=50, saturated_dots=20)
LOW_LIGHT = Photometry(full_well=1500, vignetting=0.8)

# issue targets, panel px, inside the dot grid where the map says valid
RMS_TARGET = 0.015
MAX_TARGET = 0.5
COVERAGE_TARGET = 0.97


def _capture(lens: str, scale: float, dirt: bool, seed: int = 0, **overrides):
    kw = dict(photometry=LOW_LIGHT, defects=DIRT) if dirt else {}
    # the full-size pitch, 40 panel px, scaled with the panel (20 at scale 0.5)
    return dot_capture(lens, scale, seed, pitch=round(40 * scale), **kw, **overrides)


@functools.lru_cache(maxsize=6)
def _dirty_calibration(lens: str, scale: float, seed: int = 0):
    rig, spec, cap = _capture(lens, scale, True, seed)
    return rig, spec, cap, Calibration.from_capture(cap.image, spec)


def _map_error(calib: Calibration, rig, spec, *, region: str = "grid") -> tuple[np.ndarray, np.ndarray]:
    """(error panel px, valid) on the dot grid's region (or the whole panel); error NaN where invalid."""
    tx, ty = rig.truth_map()
    d = calib.dense_map()
    if region == "grid":
        ys, xs = grid_region(spec, spec.panel_shape)
    else:
        ys, xs = slice(None), slice(None)
    e = truth_error_panel_px(d.map_x[ys, xs], d.map_y[ys, xs], tx[ys, xs], ty[ys, xs])
    v = d.valid[ys, xs]
    return np.where(v, e, np.nan), v


def _accepted(calib: Calibration) -> np.ndarray:
    """(rows, cols) bool: measured and not listed as rejected (by the detection or the model)."""
    acc = np.isfinite(calib.camera_xy[..., 0])
    for r in calib.report["rejected"]:
        acc[r["j"], r["i"]] = False
    return acc


def _dot_error(calib: Calibration, cap) -> np.ndarray:
    """(rows, cols) camera px |camera_xy - truth|, NaN where not measured."""
    spec = calib.spec
    truth = cap.dot_truth().reshape(spec.rows, spec.cols, 2)
    return np.hypot(*(calib.camera_xy - truth).transpose(2, 0, 1))


def _defect_hit(cap, spec) -> dict[str, np.ndarray]:
    """(rows, cols) bool masks of the dots each injected defect can disturb."""
    truth = cap.dot_truth().reshape(spec.rows, spec.cols, 2)
    pts = truth.reshape(-1, 2)
    tree = cKDTree(pts)
    da = cap.defects_applied
    pitch_cam = float(np.median(np.hypot(*(truth[:, 1:] - truth[:, :-1]).reshape(-1, 2).T)))
    out = {}
    m = np.zeros(len(pts), bool)
    for x, y, d, _depth in da["dust"]:
        # transmission 1 - depth exp(-r^2 / 2 s^2), s = d / 4: under 1.1 % x depth beyond 3 s;
        # a dot reaches ~3 camera px from its centre (3.75 px square, blur 0.7 px)
        m[tree.query_ball_point([x, y], 0.75 * d + 3.0)] = True
    out["dust"] = m.reshape(spec.rows, spec.cols)
    m = np.zeros(len(pts), bool)
    for p in da["particles"]:
        # the dots whose centroid windows (~ +-9 px at scale 0.5) can see the particle
        m[tree.query_ball_point(p, 0.75 * pitch_cam)] = True
    out["particles"] = m.reshape(spec.rows, spec.cols)
    m = np.zeros(len(pts), bool)
    for p in da["hot_pixels"]:
        m[tree.query_ball_point(p, 5.0)] = True
    out["hot_pixels"] = m.reshape(spec.rows, spec.cols)
    m = np.zeros((spec.rows, spec.cols), bool)
    sat = da["saturated_dots"]
    m[sat[:, 1], sat[:, 0]] = True
    out["saturated"] = m
    return out


# ------------------------------------------------------------------------------------------ dirt
def _check_dirt(lens: str, scale: float, seed: int = 0) -> None:
    rig, spec, cap, calib = _dirty_calibration(lens, scale, seed)
    e, v = _map_error(calib, rig, spec)
    # the three numbers, inside the dot grid where valid. Measured (seed 0): scale 0.5
    # paper RMS 0.0019 / max 0.0047, barrel 0.0025 / 0.0078, coverage 99.9-100 %; full size paper
    # 0.0019 / 0.0093, barrel 0.0014 / 0.0034
    assert v.mean() >= COVERAGE_TARGET
    assert nanrms(e) <= RMS_TARGET
    assert np.nanmax(e) <= MAX_TARGET
    # regression guard, ~5x what is measured: a bad dot left in the fit bends the spline by
    # ~0.1-0.3 panel px around it
    assert nanrms(e) <= 0.01 and np.nanmax(e) <= 0.05
    # the whole panel, not only the grid's hull: nothing valid is off (no wild extrapolation)
    ef, _ = _map_error(calib, rig, spec, region="panel")
    assert np.nanmax(ef) <= MAX_TARGET

    rej = calib.report["rejected"]
    assert all(set(r) >= {"i", "j", "reason"} and 0 <= r["i"] < spec.cols and 0 <= r["j"] < spec.rows
               and len(r["reason"]) > 5 for r in rej)
    listed = {(r["i"], r["j"]) for r in rej}
    # missing dots: never measured, and every one listed (all lie well inside the frame here)
    miss = cap.defects_applied["missing_dots"]
    assert len(miss) >= 0.04 * spec.n_dots
    assert not np.isfinite(calib.camera_xy[miss[:, 1], miss[:, 0]]).any()
    assert {(int(i), int(j)) for i, j in miss} <= listed

    err = _dot_error(calib, cap)
    acc = _accepted(calib)
    hit = _defect_hit(cap, spec)
    # the test has teeth: dust, hot pixels and particles land on or next to plenty of dots
    assert hit["dust"].sum() >= 5 and hit["hot_pixels"].sum() >= 5 and hit["particles"].sum() >= 20
    for name, m in hit.items():
        # a disturbed dot is rejected or measured correctly: max 0.1 camera px; undetected, dust
        # over part of a dot moves its centre by up to 0.4 px, a clipped dot by ~0.1 px. Dust: 0.12,
        # the one dust hit the flux test misses (barrel, scale 0.5, (45, 5), dimmed 4.3 %, under the
        # test's 5 % floor) measures 0.103 px in the dark top row, where shot noise alone gives up
        # to 0.10 px (see below)
        lim = 0.12 if name == "dust" else 0.1
        bad = m & acc & ~(err <= lim)
        assert not bad.any(), (name, np.argwhere(bad)[:, ::-1].tolist(), err[bad].round(3).tolist())
    # saturated dots (6x, clipped) are all rejected (flux ~4-6x their neighbours')
    assert not (hit["saturated"] & acc).any()
    # every accepted dot: shot noise at 1500 e- in the 80 %-vignetted corners gives up to ~0.03 px
    # RMS per axis; max over ~4600 dots measured 0.103 (scale 0.5), 0.100 (full size)
    assert np.nanmax(np.where(acc, err, np.nan)) <= 0.15
    # and the found dots cover the grid (5 % are missing, ~1-6 % more rejected)
    assert acc.mean() >= 0.85


# seeds 6 (paper) and 3 (barrel): a hot pixel on a dot's flank, 1.4 px from its centre (it pulled
# the accepted centre by 0.10 px), and two saturated dots next to the fiducial (accepted before)
@pytest.mark.parametrize("lens, seed", [("paper", 0), ("barrel", 0),
                                        pytest.param("paper", 6, marks=pytest.mark.slow),
                                        pytest.param("barrel", 3, marks=pytest.mark.slow)])
def test_dirt(lens, seed):
    _check_dirt(lens, SCALE, seed)


def test_dirt_rejection_reasons():
    # each kind of dirt is named in the report: clipped dots, hot pixels, dust-dimmed dots
    reasons = " | ".join(r["reason"] for lens, seed in (("paper", 3), ("barrel", 3))
                         for r in _dirty_calibration(lens, SCALE, seed)[3].report["rejected"])
    for text in ("saturated: its peak reaches 4095 DN", "pulls it by", "(dust on the sensor?)",
                 "single-pixel spike in the window", "no dot: peak under 5x the noise"):
        assert text in reasons, text


@pytest.mark.slow
@pytest.mark.parametrize("lens", ["paper", "barrel"])
def test_dirt_full_size(lens):
    _check_dirt(lens, 1.0)


def test_dust_on_a_dot_is_rejected_not_measured():
    # the dots that dust dims by more than ~5 % are rejected at detection with the reason; before
    # the test against the opposite neighbours' flux, dust moved accepted dots by up to 0.37 px
    rig, spec, cap, calib = _dirty_calibration("paper", SCALE)
    dim = [r for r in calib.report["rejected"] if "dust" in r["reason"]]
    hit = _defect_hit(cap, spec)["dust"]
    assert len(dim) >= 5
    assert np.mean([hit[r["j"], r["i"]] for r in dim]) >= 0.8  # mostly real dust hits


def test_model_rejected_dots_are_nan_in_camera_xy():
    rig, spec, cap, calib = _dirty_calibration("barrel", SCALE, 1)  # one: (0, 31), 0.17 px
    model_rej = [r for r in calib.report["rejected"] if r["reason"].startswith("residual")]
    if not model_rej:  # not an AssertionError: a plain failure, pick another scenario
        raise RuntimeError("this capture no longer has dots rejected by the smooth model")
    for r in model_rej:
        assert np.isnan(calib.camera_xy[r["j"], r["i"]]).all(), r


# ------------------------------------------------------------------------------------- placement
W_CAM, H_CAM = 4896 * SCALE, 2752 * SCALE
# a quarter of the panel's area outside the frame: the panel's image is 1.25 x 1920 = 2400 px wide
# (1350 high) with 24 (13) px of margin each side
QX, QY = 0.25 * 2400 + 24, 0.25 * 1350 + 13

PLACEMENTS = {
    "right 10%": dict(shift_x=0.1 * W_CAM),
    "left 10%": dict(shift_x=-0.1 * W_CAM),
    "down 10%": dict(shift_y=0.1 * H_CAM),
    "up 10%": dict(shift_y=-0.1 * H_CAM),
    "diagonal 10%": dict(shift_x=0.1 * W_CAM, shift_y=-0.1 * H_CAM),
    "rot +5": dict(rotation_deg=5.0),
    "rot -5": dict(rotation_deg=-5.0),
    "rot +5 offset": dict(rotation_deg=5.0, shift_x=-0.1 * W_CAM, shift_y=0.1 * H_CAM),
    "rot -5 offset": dict(rotation_deg=-5.0, shift_x=0.1 * W_CAM, shift_y=0.1 * H_CAM),
    "quarter out left": dict(shift_x=-QX),
    "quarter out right": dict(shift_x=QX),
    "quarter out top": dict(shift_y=-QY),
    "quarter out bottom": dict(shift_y=QY),
    "upside down offset": dict(rotation_deg=180.0, shift_x=0.1 * W_CAM, shift_y=-0.1 * H_CAM),
    "upside down quarter out": dict(rotation_deg=180.0, shift_x=QX),
    "upside down rot 5 offset": dict(rotation_deg=175.0, shift_x=-0.1 * W_CAM, shift_y=0.1 * H_CAM),
}


def _outside_fraction(rig) -> float:
    tx, ty = rig.truth_map()
    h, w = rig.camera_shape
    inside = (tx >= -0.5) & (tx <= w - 0.5) & (ty >= -0.5) & (ty <= h - 0.5)
    return 1.0 - float(inside.mean())


def _check_placement(rig, spec, cap, calib) -> dict[str, float]:
    err = _dot_error(calib, cap)
    found = np.isfinite(err)
    # every dot found sits at its true index: a shift by one dot would be a whole pitch (25 px);
    # measured max 0.034 px clean, 0.14 px under dirt (dust on a dot, before the model's rejection)
    assert found.sum() >= 0.6 * spec.n_dots
    assert np.nanmax(err) < 0.2, np.argwhere(err >= 0.2)[:, ::-1].tolist()
    # the dense map: accurate wherever valid, inside the grid and on the whole panel
    e, v = _map_error(calib, rig, spec)
    ef, vf = _map_error(calib, rig, spec, region="panel")
    assert nanrms(e) <= RMS_TARGET and np.nanmax(e) <= MAX_TARGET and np.nanmax(ef) <= MAX_TARGET
    assert nanrms(e) <= 0.005 and np.nanmax(ef) <= 0.05  # regression guard: measured <= 0.0045
    # valid only where the found dots support it: within half a cell diagonal of a found dot
    # (the map is cell-wise; no extrapolation past the last dots towards the frame edge)
    tree = cKDTree(spec.dot_centers()[found.ravel()])
    yy, xx = np.nonzero(vf)
    dist, _ = tree.query(np.stack([xx, yy], axis=1).astype(np.float64))
    assert dist.max() <= spec.pitch_x * np.sqrt(0.5) + 0.5
    # and it covers the part of the grid that is in the frame: all but the partial cells at the
    # frame edge (measured 97.2-99.3 %)
    tx, ty = rig.truth_map()
    ys, xs = grid_region(spec, spec.panel_shape)
    h, w = rig.camera_shape
    tx, ty = tx[ys, xs], ty[ys, xs]
    in_frame = (tx >= -0.5) & (tx <= w - 0.5) & (ty >= -0.5) & (ty <= h - 0.5)
    cov = float(v[in_frame].mean())
    assert cov >= 0.95
    return {"found": int(found.sum()), "rms": nanrms(e), "max": float(np.nanmax(e)), "coverage": cov}


# `make test` keeps one of each kind that the others combine (a turn with an offset, a quarter of
# the grid out of view, upside down with a quarter out); `make test-slow` runs every placement
_QUICK = {"rot +5 offset", "quarter out left", "upside down quarter out"}


@pytest.mark.parametrize("name", [n if n in _QUICK else pytest.param(n, marks=pytest.mark.slow)
                                  for n in PLACEMENTS])
def test_placement(name):
    rig, spec, cap = _capture("paper", SCALE, False, 1, **PLACEMENTS[name])
    if "quarter" in name:
        assert 0.23 <= _outside_fraction(rig) <= 0.27
    # the fiducial is in view in every one of these, so refusing would be a failure
    calib = Calibration.from_capture(cap.image, spec)
    # the grid's +i axis in the camera (the presets add 0.15 deg); in [-90, 270)
    assert abs(calib.report["orientation_deg"] - PLACEMENTS[name].get("rotation_deg", 0.0)) < 1.0
    _check_placement(rig, spec, cap, calib)


@pytest.mark.parametrize("name", ["rot +5 offset", "upside down quarter out"])
def test_placement_under_dirt(name):
    rig, spec, cap = _capture("paper", SCALE, True, 1, **PLACEMENTS[name])
    calib = Calibration.from_capture(cap.image, spec)
    acc = _accepted(calib)
    err = _dot_error(calib, cap)
    # no index shift among the accepted dots (the model's rejections included: dust on a dot)
    assert np.nanmax(np.where(acc, err, np.nan)) < 0.2
    e, v = _map_error(calib, rig, spec)
    ef, _ = _map_error(calib, rig, spec, region="panel")
    assert nanrms(e) <= RMS_TARGET and np.nanmax(ef) <= MAX_TARGET


@pytest.mark.parametrize("overrides", [
    dict(shift_x=-1250.0),                       # the whole L left of the frame
    dict(shift_y=750.0),                         # below it
    dict(rotation_deg=180.0, shift_x=1250.0),    # upside down, right of it
    dict(shift_x=-1200.0),                       # half the L cut off by the frame edge
], ids=["left", "below", "upside-down-right", "half-cut"])
def test_fiducial_outside_the_frame_is_refused(overrides):
    rig, spec, cap = _capture("paper", SCALE, False, 1, **overrides)
    F = np.array(spec.fiducials, dtype=np.float64)
    fc = rig(spec.grid_to_panel(F))
    h, w = rig.camera_shape
    assert not ((fc[:, 0] > 0) & (fc[:, 0] < w - 1) & (fc[:, 1] > 0) & (fc[:, 1] < h - 1)).all()
    assert _outside_fraction(rig) < 0.6  # most of the panel is still in view: only the L is missing
    with pytest.raises(PatternNotFoundError, match="fiducial not found.*is the fiducial in view"):
        Calibration.from_capture(cap.image, spec)


def test_fiducial_at_the_frame_edge_is_never_shifted():
    # the L slides off the left edge in 6 px steps, under dirt: identified correctly or refused
    outcomes = []
    for sx in np.arange(-1170.0, -1212.0, -6.0):
        rig, spec, cap = _capture("paper", SCALE, True, 2, shift_x=float(sx))
        try:
            calib = Calibration.from_capture(cap.image, spec, method="guided", centroid="weighted")
        except PatternNotFoundError as exc:
            assert "fiducial not found" in str(exc)
            outcomes.append("refused")
            continue
        err = _dot_error(calib, cap)
        assert np.nanmax(err) < 0.2  # measured <= 0.14 (dust-hit dots, no model rejection here)
        outcomes.append("found")
    assert "found" in outcomes and "refused" in outcomes


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [dict(rotation_deg=180.0, shift_x=-1248.0),
                                       dict(rotation_deg=-5.0, shift_x=490.0, shift_y=-275.0)],
                         ids=["upside-down-quarter-out", "rot-5-offset-10pct"])
def test_placement_full_size(overrides):
    rig, spec, cap = _capture("paper", 1.0, False, 1, **overrides)
    calib = Calibration.from_capture(cap.image, spec)
    _check_placement(rig, spec, cap, calib)
