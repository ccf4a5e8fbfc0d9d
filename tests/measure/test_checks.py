"""A capture set that checks itself: frames in the wrong place, repeated, of another rig, refused."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from panelrectify.calibrate import Calibration
from panelrectify.errors import InvalidInputError
from panelrectify.measure.checks import MIN_CONTRAST, MIN_FULL_RATIO, check_capture_set
from panelrectify.measure.frames import frame_namer, prepare_frames
from panelrectify.measure.run import measure_arrays
from panelrectify.simulate import preset_rig
from panelrectify.simulate.frames import simulate_measurement_set


@functools.lru_cache(maxsize=4)
def _set(lens: str, S: int | None):
    ms = simulate_measurement_set(preset_rig(lens, scale=0.2), S=S, seed=1)
    calib = Calibration.from_capture(ms.dots.image, ms.spec)

    def im(frames):
        return [f.image for f in frames]

    return ms, calib, im(ms.captures), im(ms.darks), im(ms.flats), im(ms.flat_darks) or None


def _check(lens, S, captures=None, calib=None, darks=None):
    ms, cal, caps, drk, flt, fd = _set(lens, S)
    caps = caps if captures is None else captures
    drk = drk if darks is None else darks
    corrected, _, _ = prepare_frames(caps, drk, flt, S=S, flat_darks=fd)
    names = {"captures": [f"sparse-{k}.tiff" for k in range(len(caps))]}
    return check_capture_set(corrected, S, cal if calib is None else calib, frame_namer(names))


@pytest.mark.parametrize("lens", [pytest.param("barrel", marks=pytest.mark.slow), "fisheye-wide"])
def test_a_good_set_passes_with_its_contrast_on_record(lens):
    got = _check(lens, 3)
    # measured 3.5-3.6 (barrel), 2.6 (fisheye-wide); another lens's calibration gives 1.0-1.4
    assert got["phase_contrast_min"] > MIN_CONTRAST + 0.5, got


def test_swapped_sparse_frames_are_refused_naming_the_file_and_the_phase():
    caps = list(_set("barrel", 3)[2])
    caps[1], caps[3] = caps[3], caps[1]  # (0, 1) and (1, 0) in each other's place
    with pytest.raises(InvalidInputError, match=r"'sparse-1.tiff' holds the light of sparse frame "
                                                r"\(DY, DX\) = \(1, 0\), but its place in the set is frame \(0, 1\)"):
        _check("barrel", 3, captures=caps)


def test_a_frame_given_twice_is_refused():
    caps = list(_set("barrel", 3)[2])
    caps[5] = caps[4]
    with pytest.raises(InvalidInputError, match="capture 4 and capture 5 are the same frame"):
        _check("barrel", 3, captures=caps)
    drk = _set("barrel", 3)[3]
    with pytest.raises(InvalidInputError, match="dark 0 and dark 1 are the same frame"):
        _check("barrel", 3, darks=[drk[0], drk[0]])


@pytest.mark.slow  # test_line.py refuses another lens's calibration through measure_arrays too
def test_the_calibration_of_another_lens_is_refused():
    other = _set("fisheye-wide", 3)[1]
    with pytest.raises(InvalidInputError, match="not where the calibration puts the panel's pixels"):
        _check("barrel", 3, calib=other)


def test_a_sparse_frame_given_as_the_full_field_capture_is_refused():
    assert _check("barrel", None)["full_field_min_phase_ratio"] > MIN_FULL_RATIO  # the real one passes
    sparse = _set("barrel", 3)[2][4]
    with pytest.raises(InvalidInputError, match=r"lit on one panel pixel in 3x3 .* --sparse 3"):
        _check("barrel", None, captures=[sparse])


def test_measure_refuses_before_the_estimator_and_keeps_its_report_of_the_checks():
    ms, calib, caps, drk, flt, fd = _set("barrel", 3)
    swapped = [caps[0], caps[3], caps[2], caps[1], *caps[4:]]
    with pytest.raises(InvalidInputError, match="holds the light of sparse frame"):
        measure_arrays(calib, swapped, drk, flt, S=3, flat_darks=fd)
    assert np.array_equal(swapped[1], caps[3])  # inputs untouched


def test_darks_brighter_than_the_unlit_background_are_refused():
    ms, calib, caps, drk, flt, fd = _set("barrel", 3)
    _, noise, _ = prepare_frames(caps, drk, flt, S=3, flat_darks=fd)
    # a few read-noise sigma: far too little for the mean test (darks brighter than a capture's mean)
    off = int(np.ceil(5 * noise.read_dn))
    brighter = [(d.astype(np.int64) + off).astype(d.dtype) for d in drk]
    with pytest.raises(InvalidInputError, match=r"darks are brighter than the unlit background of capture 0 "):
        prepare_frames(caps, brighter, flt, S=3, flat_darks=fd)
    ok = [(d.astype(np.int64) + int(noise.read_dn)).astype(d.dtype) for d in drk]  # one sigma: accepted
    prepare_frames(caps, ok, flt, S=3, flat_darks=fd)


def test_a_dot_capture_or_the_panel_given_as_a_flat_is_refused():
    ms, calib, caps, drk, flt, fd = _set("barrel", 3)
    full = _set("barrel", None)[2][0]
    with pytest.raises(InvalidInputError, match=r"flat 1 is not flat: .* dot or sparse capture"):
        prepare_frames(caps, drk, [flt[0], ms.dots.image, *flt[2:]], S=3, flat_darks=fd)
    with pytest.raises(InvalidInputError, match=r"flat 0 does not fill the view: .* image of the panel"):
        prepare_frames(caps, drk, [full, *flt[1:]], S=3, flat_darks=fd)


def test_flats_not_alike_are_refused_naming_the_odd_one():
    ms, calib, caps, drk, flt, fd = _set("barrel", 3)
    prepare_frames(caps, drk, flt, S=3, flat_darks=fd)  # the set's own flats: alike (0.5-0.7 %)
    x = np.linspace(-1.0, 1.0, flt[0].shape[1])[None, :]
    for tilt, ok in ((0.05, False), (0.01, True)):  # a source lit unevenly, or another setting
        odd = (flt[2].astype(np.float64) * (1 + tilt * x)).clip(0, 4095).astype(flt[2].dtype)
        flats = [*flt[:2], odd, *flt[3:]]
        if ok:
            prepare_frames(caps, drk, flats, S=3, flat_darks=fd)
        else:
            with pytest.raises(InvalidInputError, match=r"flat 2 differs from the other flats in shape by up to "
                                                        r"[5-6]\.\d %"):
                prepare_frames(caps, drk, flats, S=3, flat_darks=fd)


def test_a_measurement_that_cannot_be_is_refused():
    from panelrectify.measure.checks import MAX_DEFECT_SHARE, check_result

    lum = np.full((40, 50), 0.8, np.float32)
    lum[0, :5] = np.nan  # not measured
    sigma = np.full_like(lum, 0.01)
    check_result(lum, sigma, 0.97, int(MAX_DEFECT_SHARE * np.isfinite(lum).sum()))  # at the limit: kept
    bad = sigma.copy()
    bad[3, 4] = -0.002
    with pytest.raises(InvalidInputError, match=r"cannot be right: 1 pixel\(s\) with a 1-sigma at or below 0"):
        check_result(lum, bad, 0.97, 0)
    with pytest.raises(InvalidInputError, match=r"uniformity \(min / max of the mura map\) of -0.1"):
        check_result(lum, sigma, -0.1, 0)
    with pytest.raises(InvalidInputError, match=r"median luminance of -0.8"):
        check_result(-lum, sigma, 0.97, 0)
    with pytest.raises(InvalidInputError, match=r"800 of 1995 measured pixels flagged as defects \(40.1 %"):
        check_result(lum, sigma, 0.97, 800)
    with pytest.raises(InvalidInputError, match="no panel pixel could be measured"):
        check_result(np.full_like(lum, np.nan), sigma, 0.97, 0)
