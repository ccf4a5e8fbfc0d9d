"""The photometric model of ``measure``: luminance, not image area, on one scale, in cd/m².

The simulator renders dots, sparse frames and flats by radiance (a panel pixel's light in the
camera is its luminance × the area of its image × the camera's transmission; the flat is that
transmission), so these tests check the physics, not an assumption the estimator shares: a
uniform panel measures uniform on lenses whose pixel images differ in area by 16 % (barrel) and
by a factor 2.5 (the wide fisheye, where they shrink below one camera pixel), and the absolute
scale follows the exposures and the flat source's luminance.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import tifffile

from panelrectify.calibrate.calibration import Calibration
from panelrectify.cli import main
from panelrectify.errors import InvalidInputError
from panelrectify.measure.photometry import Exposures, to_luminance
from panelrectify.measure.run import measure_arrays
from panelrectify.evaluation.truth import low_frequency
from panelrectify.simulate import preset_rig
from panelrectify.simulate.frames import simulate_measurement_set, write_measurement_set
from panelrectify.simulate.panel import make_panel_truth

SCALE = 0.2


@functools.lru_cache(maxsize=4)
def _uniform(lens: str):
    """A defect-free panel of one luminance (no mura, no scatter) measured at S = 3, with its
    exposures given."""
    rig = preset_rig(lens, scale=SCALE)
    truth = make_panel_truth(rig.panel_shape, seed=3, blobs=0, blob_amplitude=0.0,
                             band_amplitude=0.0, scatter=0.0, dead=0, dim=0, bright=0)
    ms = simulate_measurement_set(rig, S=3, seed=3, truth=truth)
    calib = Calibration.from_capture(ms.dots.image, ms.spec)
    ex = Exposures(exposure=ms.info["exposure_ms"], flat_exposure=ms.info["flat_exposure_ms"],
                   flat_luminance=ms.info["flat_luminance_cd_m2"])
    out = measure_arrays(calib, [c.image for c in ms.captures], [d.image for d in ms.darks],
                         [f.image for f in ms.flats], S=3, exposures=ex,
                         flat_darks=[d.image for d in ms.flat_darks] or None)
    return ms, calib, out


def _rings(ms, calib, lum):
    """Median of measured / true luminance per ring of camera radius (fraction of the half
    diagonal), and sqrt|det J| there."""
    H, W = calib.camera_shape
    mx, my = ms.rig.truth_map()
    rad = np.hypot(mx - (W - 1) / 2, my - (H - 1) / 2) / np.hypot(W / 2, H / 2)
    r = lum / ms.luminance_cd_m2()
    area = calib.compact_map().area_map()
    out = []
    for lo, hi in ((0, 0.3), (0.3, 0.5), (0.5, 0.6), (0.6, 0.7), (0.7, 0.85)):
        sel = np.isfinite(r) & (rad >= lo) & (rad < hi)
        if sel.sum() > 1000:
            out.append((float(np.median(r[sel])), float(np.sqrt(np.median(area[sel])))))
    return out


@pytest.mark.parametrize("lens", [pytest.param("barrel", marks=pytest.mark.slow), "fisheye-wide"])
def test_a_uniform_panel_measures_uniform(lens):
    ms, calib, out = _uniform(lens)
    lum = out["luminance"]
    truth = ms.luminance_cd_m2()
    rel = lum / truth / np.nanmedian(lum / truth) - 1.0
    lf = low_frequency(rel)
    # the target: LF <= 0.05 % RMS; the lens's area distortion is 24 % (barrel) and 61 %
    # (fisheye-wide) between centre and corners, so an estimator that does not divide it out
    # misses by tens of percent
    assert np.sqrt(np.nanmean(lf**2)) <= 5e-4
    rings = _rings(ms, calib, lum)
    span = max(r for r, _ in rings) - min(r for r, _ in rings)
    # every ring of camera radius on one scale to 0.2 %, down to 0.75 camera px per panel px
    # (the fisheye-wide corners; measured 0.03-0.08 %): the light of a pixel whose image is
    # smaller than a camera pixel is all kept
    assert span <= 2e-3, rings
    if lens == "fisheye-wide":
        assert min(a for _, a in rings) < 0.85  # the test reaches the compressed edge
    # absolute cd/m² from the exposures and the flat source's luminance: within 0.5 % (measured
    # within 0.05 %)
    assert np.nanmedian(lum / truth) == pytest.approx(1.0, abs=5e-3)
    ph = out["report"]["photometry"]
    assert out["report"]["unit"] == "cd/m^2"
    assert ph["exposure"] == pytest.approx(ms.info["exposure_ms"])
    assert ph["flat_exposure"] == pytest.approx(ms.info["flat_exposure_ms"])
    a = ph["area_px2_per_panel_px"]
    assert a["min"] < a["median"] < a["max"]
    if lens == "barrel":  # on the same set (a second one would cost a worker another calibration)
        _check_the_scale_follows_the_exposure(ms, calib, out)


def _check_the_scale_follows_the_exposure(ms, calib, out):
    """The same panel at half the exposure, the flats as before: the same cd/m² when both
    exposures are given, half without them (relative to the flat source at the flats' exposure)."""
    import dataclasses

    from panelrectify.simulate import simulate_capture

    ph = dataclasses.replace(ms.photometry, exposure=ms.photometry.exposure / 2)
    caps = [simulate_capture(ms.truth.sparse_drive(3, dy, dx), ms.rig, seed=40 + 3 * dy + dx,
                             photometry=ph).image for dy in range(3) for dx in range(3)]
    t_half = ms.info["exposure_ms"] / 2
    ex = Exposures(exposure=t_half, flat_exposure=ms.info["flat_exposure_ms"],
                   flat_luminance=ms.info["flat_luminance_cd_m2"])
    o2 = measure_arrays(calib, caps, [d.image for d in ms.darks], [f.image for f in ms.flats], S=3,
                        exposures=ex, flat_darks=[d.image for d in ms.flat_darks])
    k = np.nanmedian(o2["luminance"] / out["luminance"])
    assert k == pytest.approx(1.0, abs=3e-3)  # measured 1.0003
    # without the exposures: relative to the flat source, at the captures' own exposure, i.e.
    # truth / flat luminance × (captures' exposure / flats')
    rel, _, _ = to_luminance(o2["flux"], o2["sigma"], calib.compact_map().area_map(),
                             o2["report"]["photometry"]["flat_level_dn"])
    want = (ms.info["panel_luminance_cd_m2"] / ms.info["flat_luminance_cd_m2"]
            * t_half / ms.info["flat_exposure_ms"])
    assert np.nanmedian(rel) == pytest.approx(want, rel=5e-3)


def test_to_luminance_and_exposures():
    L, s, k = to_luminance(np.array([[2.0, np.nan]]), np.array([[0.1, 0.1]]),
                           np.array([[0.5, 1.0]]), 4.0, Exposures(exposure=2.0, flat_exposure=4.0,
                                                                  flat_luminance=100.0))
    assert k == pytest.approx(50.0)  # 2 × 100 / 4
    assert L[0, 0] == pytest.approx(200.0) and np.isnan(L[0, 1])
    assert s[0, 0] == pytest.approx(10.0)
    with pytest.raises(InvalidInputError, match="--flat-exposure needs --exposure"):
        Exposures(flat_exposure=3.0)
    with pytest.raises(InvalidInputError, match="--exposure must be a positive number"):
        Exposures(exposure=-1.0)
    with pytest.raises(InvalidInputError, match="--flat-luminance must be a positive number"):
        Exposures(flat_luminance=float("nan"))


def test_measure_command_in_cd_per_m2(tmp_path, capsys):
    """The command line: the set's own exposures and flat luminance (measure-set.json) give the
    panel's cd/m²; the report states the unit, the exposures and the |det J| range."""
    rig = preset_rig("barrel", scale=0.2)
    ms = simulate_measurement_set(rig, S=3, n_dark=2, n_flat=2, seed=5)
    paths = write_measurement_set(tmp_path / "set", ms)
    desc = json.loads((tmp_path / "set" / "measure-set.json").read_text())
    assert desc["flat_darks"] and desc["exposure_ms"] != desc["flat_exposure_ms"]
    Calibration.from_capture(ms.dots.image, ms.spec).save(tmp_path / "calib.npz")
    argv = ["measure", str(tmp_path / "calib.npz"), *paths["captures"], "--sparse", "3",
            "--dark", *paths["darks"], "--flat", *paths["flats"], "--flat-dark", *paths["flat_darks"],
            "--exposure", str(desc["exposure_ms"]), "--flat-exposure", str(desc["flat_exposure_ms"]),
            "--flat-luminance", str(desc["flat_luminance_cd_m2"]),
            "-o", str(tmp_path / "lum.tiff"), "--report", str(tmp_path / "m.json"), "-q"]
    assert main(argv) == 0
    assert "cd/m^2" in capsys.readouterr().out
    lum = tifffile.imread(tmp_path / "lum.tiff")
    assert np.nanmedian(lum / ms.luminance_cd_m2()) == pytest.approx(1.0, abs=5e-3)
    rep = json.loads((tmp_path / "m.json").read_text())
    assert rep["unit"] == "cd/m^2"
    assert rep["photometry"]["flat_luminance_cd_m2"] == desc["flat_luminance_cd_m2"]
    assert rep["inputs"]["flat_darks"] == paths["flat_darks"]
    a = rep["photometry"]["area_px2_per_panel_px"]
    assert 0.9 < a["min"] < a["max"] < 1.7  # barrel at scale 0.2: |det J| 1.1-1.56
    # --flat-exposure alone: one line, exit 2, nothing written
    bad = [a_ for a_ in argv if a_ not in ("--exposure", str(desc["exposure_ms"]))]
    (tmp_path / "lum.tiff").unlink()
    assert main(bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--flat-exposure needs --exposure" in err[0]
    assert not (tmp_path / "lum.tiff").exists()


def test_flats_against_darks_of_another_exposure_are_refused_with_the_reason():
    """Flats at 7 ms with only the captures' darks (~50 ms): their dark signal does not fit the
    flats (hot pixels outshine them); the refusal names the cause and the option."""
    ms, calib, _ = _uniform("barrel")
    ex = Exposures(exposure=ms.info["exposure_ms"], flat_exposure=ms.info["flat_exposure_ms"])
    with pytest.raises(InvalidInputError, match=r"flats \(7\) and the darks'.*--flat-dark"):
        measure_arrays(calib, [c.image for c in ms.captures], [d.image for d in ms.darks],
                       [f.image for f in ms.flats], S=3, exposures=ex)
    # where the exposures are not given, a flat below the darks at their hot pixels says why
    from panelrectify.measure.frames import normalised_flat

    flat = np.full((20, 30), 1000.0, np.float32)
    dark = np.full((20, 30), 100.0, np.float32)
    dark[5, 7] = 1500.0
    hot = dark > 1000
    with pytest.raises(InvalidInputError, match=r"1 hot pixel\(s\) of the darks.*--flat-dark"):
        normalised_flat(flat, dark, hot=hot)
    with pytest.raises(InvalidInputError, match="must fill the whole view"):
        normalised_flat(flat, dark)
