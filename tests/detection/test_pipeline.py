"""Grid finding, identification and growth (panelrectify.detection) against the simulator's truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from panelrectify.errors import InvalidInputError, PatternNotFoundError
from panelrectify.detection import GridDetection, detect_grid, find_blobs, remeasure
from panelrectify.pattern import DotGridSpec
from panelrectify.simulate import Defects, Photometry, preset_rig, render_dot_capture, simulate_capture

from helpers import dot_capture

def capture(name: str, scale: float = 0.5, *, seed: int = 0, noise: bool = True,
            defects: Defects | None = None, photometry: Photometry | None = None, **overrides):
    """(spec, capture, truth (rows, cols, 2)) for a preset rig, dots at pitch 40 (the capture
    cached for the process: tests/helpers.py)."""
    _, spec, cap = dot_capture(name, scale, seed, pitch=40, noise=noise, defects=defects,
                               photometry=photometry, **overrides)
    return spec, cap, cap.dot_truth().reshape(spec.rows, spec.cols, 2)


def errors(det: GridDetection, truth: np.ndarray) -> np.ndarray:
    """(rows, cols) camera-px distance of each found dot from its true centre (NaN: not found)."""
    return np.hypot(*(det.camera_xy - truth).transpose(2, 0, 1))


def in_view(truth: np.ndarray, shape: tuple[int, int], margin: float) -> np.ndarray:
    h, w = shape
    x, y = truth[..., 0], truth[..., 1]
    return (x >= margin) & (y >= margin) & (x <= w - 1 - margin) & (y <= h - 1 - margin)


# -------------------------------------------------------------------------------- identification
def test_full_size_barrel_every_dot():
    # the normal case at full size (4896x2752, 96x54 dots) with ~200 px barrel at the corners
    spec, cap, truth = capture("barrel", 1.0)
    assert np.abs(cap.rig.corner_displacement()).max() > 150
    det = detect_grid(cap.image, spec, centroid="weighted")
    assert det.found.all() and det.stats["n_found"] == 5184 == det.stats["n_expected"]
    e = errors(det, truth)
    # no index shift: every dot within 0.5 px (a shift would be ~50 px); accuracy: max over the
    # 5184 dots 0.06 px (measured 0.034: shot noise, ~1.2x the Cramér-Rao bound per axis)
    assert e.max() < 0.06
    assert np.sqrt((e**2).mean()) < 0.02
    assert abs(det.orientation_deg - 0.15) < 0.5
    assert det.rejected == []


@pytest.mark.parametrize("name", ["paper", "fisheye", "mustache", "ideal"])
def test_presets_every_dot(name):
    spec, cap, truth = capture(name)
    det = detect_grid(cap.image, spec, centroid="weighted")
    e = errors(det, truth)
    assert det.found.all(), det.rejected[:5]
    # no index shift (0.5 px, pitch is 50 px) and shot-noise-limited accuracy: RMS 0.02, max 0.06
    assert e.max() < 0.06 and np.sqrt((e**2).mean()) < 0.02


def test_fisheye_full_compression_is_real():
    # the fisheye preset squeezes the edges: the camera pitch at the corner is well under the centre's
    spec, cap, truth = capture("fisheye")
    centre = np.hypot(*(truth[13, 24] - truth[13, 23]))
    corner = np.hypot(*(truth[0, 1] - truth[0, 0]))
    assert corner < 0.85 * centre
    det = detect_grid(cap.image, spec, centroid="weighted")
    assert det.found.all()


@pytest.mark.parametrize("name", ["paper", "barrel", "fisheye"])
def test_local_baseline(name):
    # the paper's unguided method: global threshold + components + lattice walking; all dots, no
    # index shift, thresholded centroids (RMS 0.15 px bound; measured 0.06)
    spec, cap, truth = capture(name)
    det = detect_grid(cap.image, spec, method="local")
    e = errors(det, truth)
    assert det.stats["n_found"] >= 0.99 * spec.n_dots
    assert np.nanmax(e) < 0.5
    assert np.sqrt(np.nanmean(e**2)) < 0.15
    assert det.stats["method"] == "local"


def test_threshold_centroider_in_guided_growth():
    # the default final centroid is the paper's thresholded one
    spec, cap, truth = capture("barrel")
    det = detect_grid(cap.image, spec, centroid="threshold", k=1.0)
    np.testing.assert_array_equal(det.camera_xy, detect_grid(cap.image, spec).camera_xy)
    e = errors(det, truth)
    assert det.found.all()
    # the paper's estimator: pixel-phase error RMS 0.04-0.15 px (documented in detect.py)
    assert 0.02 < np.sqrt((e**2).mean()) < 0.15 and e.max() < 0.5


@pytest.mark.parametrize("name, rot", [("paper", 180.0), ("barrel", 183.0), ("fisheye", -4.0)])
def test_rotation(name, rot):
    # 180 deg mounting is told from 0 by the L; a few degrees either way is fine
    spec, cap, truth = capture(name, rotation_deg=rot)
    det = detect_grid(cap.image, spec, centroid="weighted")
    want = rot % 360 if rot % 360 < 270 else rot % 360 - 360
    assert abs(det.orientation_deg - want) < 1.0
    e = errors(det, truth)
    view = in_view(truth, cap.image.shape, 12)
    assert det.found[view].all()
    assert np.nanmax(e) < 0.06


@pytest.mark.parametrize("name, shift", [("paper", (500.0, 0.0)), ("fisheye", (-400.0, 200.0))])
def test_camera_offset_partial_view(name, shift):
    # the panel runs off the frame: nothing assumes it is centred; dots out of the frame are simply
    # not found (not rejected); every dot well inside the frame is found and identified
    spec, cap, truth = capture(name, shift_x=shift[0], shift_y=shift[1])
    det = detect_grid(cap.image, spec, centroid="weighted")
    e = errors(det, truth)
    assert det.found[in_view(truth, cap.image.shape, 12)].all()
    assert not det.found[~in_view(truth, cap.image.shape, 0)].any()
    assert np.nanmax(e) < 0.06
    assert det.stats["n_outside"] > 0 and det.rejected == []


def test_missing_dots_tolerated():
    spec, cap, truth = capture("barrel", defects=Defects(missing_dots=0.03))
    miss = cap.defects_applied["missing_dots"]
    assert len(miss) > 20
    det = detect_grid(cap.image, spec, centroid="weighted")
    missing = np.zeros(det.found.shape, bool)
    missing[miss[:, 1], miss[:, 0]] = True
    assert not det.found[missing].any()
    assert det.found[~missing].all()
    assert {(r.i, r.j) for r in det.rejected} == {(int(i), int(j)) for i, j in miss}
    assert np.nanmax(errors(det, truth)) < 0.06


def test_defects_never_misidentify():
    # dust, hot pixels, bright particles and saturated dots: some dots are rejected (with a
    # reason), but none is accepted at a wrong place or with a corrupted centre beyond 0.5 px
    d = Defects(dust=10, hot_pixels=200, particles=30, saturated_dots=5)
    spec, cap, truth = capture("paper", defects=d)
    det = detect_grid(cap.image, spec)
    assert det.stats["n_found"] >= 0.95 * spec.n_dots
    assert np.nanmax(errors(det, truth)) < 0.5
    assert all(isinstance(r.reason, str) and r.reason for r in det.rejected)


def test_dark_polarity():
    spec, cap, truth = capture("paper")
    dark_img = (4095 - cap.image).astype(np.uint16)
    dark_spec = dataclasses.replace(spec, polarity="dark")
    det = detect_grid(dark_img, dark_spec, centroid="weighted")
    assert det.found.all() and np.nanmax(errors(det, truth)) < 0.06
    det2 = detect_grid(dark_img, spec, polarity="dark", centroid="weighted")
    np.testing.assert_array_equal(det.camera_xy, det2.camera_xy)


@pytest.mark.parametrize("centroid,polarity", [("weighted", "bright"), ("threshold", "bright"),
                                               ("weighted", "dark"), ("epsf", "bright")])
def test_remeasure_repeats_the_final_stage(centroid, polarity):
    # the same image measured again in the detection's own windows gives its centres exactly;
    # in a second capture (another noise draw) it gives what a whole detection of it gives
    spec, cap, truth = capture("paper")
    img, sp = cap.image, spec
    if polarity == "dark":
        img, sp = (4095 - cap.image).astype(np.uint16), dataclasses.replace(spec, polarity="dark")
    det = detect_grid(img, sp, centroid=centroid)
    again = remeasure(det, img)
    if centroid == "epsf":
        # fitted with the detection's own ePSF from the weighted starts, where the detection's
        # last round started from its previous round: the same minimum (measured 1.9e-8 px)
        np.testing.assert_allclose(again, det.camera_xy, rtol=0, atol=1e-6)
    else:
        np.testing.assert_array_equal(again, det.camera_xy)
    _, cap2, _ = capture("paper", seed=1)
    img2 = cap2.image if polarity == "bright" else (4095 - cap2.image).astype(np.uint16)
    other = remeasure(det, img2)
    full = detect_grid(img2, sp, centroid=centroid).camera_xy
    assert np.isfinite(other).all() and np.isfinite(full).all()
    # measured: thresholded identical; weighted max 5.2e-4 px (35 of 1296 windows one px apart:
    # the detection of img2 places them from its own growth); ePSF max 0.0056 px: the second
    # capture is fitted with the first one's ePSF, whose noise is not the second one's
    assert np.abs(other - full).max() < (1e-2 if centroid == "epsf" else 2e-3)
    # and the dots' own error (measured max 0.028 px, thresholded centroid 0.12)
    d = np.hypot(*(other - truth).transpose(2, 0, 1))
    assert d.max() < (0.15 if centroid == "threshold" else 0.04)


def test_remeasure_refuses_what_it_cannot_repeat():
    spec, cap, _ = capture("paper")
    det = detect_grid(cap.image, spec, method="local")
    with pytest.raises(InvalidInputError, match="keeps no final windows"):
        remeasure(det, cap.image)
    det = detect_grid(cap.image, spec, centroid="weighted")
    with pytest.raises(InvalidInputError, match="the detection's capture is"):
        remeasure(det, cap.image[:-4])


def test_homography_is_the_global_model():
    # on the distortion-free rig the fiducial neighbourhood's H predicts the whole grid
    spec, cap, truth = capture("ideal")
    det = detect_grid(cap.image, spec, centroid="weighted")
    pred = det.H_cam_panel(spec.dot_centers()).reshape(truth.shape)
    e = np.hypot(*(pred - truth).transpose(2, 0, 1))
    # held-out (the seed is the ~100 dots around the fiducial; the corners are 5x farther out):
    # max 1.5 px (measured 0.64: the seed's centroid noise, extrapolated); in the seed 0.1 px
    assert e.max() < 1.5
    assert e[9:18, 19:29].max() < 0.1
    # on the strong barrel it does not, which is why the growth predicts from neighbours
    spec, cap, truth = capture("barrel")
    det = detect_grid(cap.image, spec, centroid="weighted")
    pred = det.H_cam_panel(spec.dot_centers()).reshape(truth.shape)
    assert np.hypot(*(pred - truth).transpose(2, 0, 1)).max() > 25


def test_result_fields_and_input_unchanged():
    spec, cap, truth = capture("paper", scale=0.25)
    img = cap.image.copy()
    det = detect_grid(cap.image, spec)
    assert np.array_equal(img, cap.image)
    assert det.camera_xy.shape == (spec.rows, spec.cols, 2) and det.camera_xy.dtype == np.float64
    assert det.found.shape == (spec.rows, spec.cols)
    assert len(det.measurement) == spec.n_dots and det.measurement.ok.sum() == det.stats["n_found"]
    assert set(det.stats["timings"]) >= {"blobs", "fiducial", "seed", "grow", "centroid", "total"}
    ij, pan, cam = det.points()
    assert len(ij) == det.stats["n_found"]
    np.testing.assert_array_equal(pan, spec.grid_to_panel(ij.astype(float)))
    assert "GridDetection(312 of 312" in repr(det)


def test_find_blobs_counts_every_dot():
    spec, cap, truth = capture("paper")
    b = find_blobs(cap.image)
    assert len(b.xy) == spec.n_dots
    fid = np.sort(b.flux)[-4:] / np.median(b.flux)
    assert (fid > 6).all()  # the enlarged dots: 9x the light of a dot


# -------------------------------------------------------------------------------- clear failures
def test_blank_image():
    spec, cap, _ = capture("paper", scale=0.25)
    with pytest.raises(PatternNotFoundError, match=r"only 0 bright blobs were found.*exposure"):
        detect_grid(np.zeros_like(cap.image), spec)


def test_noise_only():
    spec, cap, _ = capture("paper", scale=0.25)
    noise = simulate_capture(np.zeros(cap.rig.panel_shape, np.uint8), cap.rig, seed=3).image
    with pytest.raises(PatternNotFoundError, match=r"pattern spec says 24x13 dots, but only \d+"):
        detect_grid(noise, spec)


def test_saturated():
    spec, cap, _ = capture("paper", scale=0.25, photometry=Photometry(exposure=3.0))
    with pytest.raises(PatternNotFoundError, match="saturated.*reduce the exposure"):
        detect_grid(cap.image, spec)


def test_wrong_spec():
    spec, cap, _ = capture("paper")
    h, w = cap.rig.panel_shape
    with pytest.raises(PatternNotFoundError, match="does not match the spec: dots continue beyond"):
        detect_grid(cap.image, DotGridSpec.for_panel(width=w, height=h, pitch=40, dot=3, margin=60))
    with pytest.raises(PatternNotFoundError, match="does the spec match"):
        detect_grid(cap.image, DotGridSpec.for_panel(width=w, height=h, pitch=80, dot=3))
    det = detect_grid(cap.image, DotGridSpec.for_panel(width=w, height=h, pitch=20, dot=3))
    assert "only part of the panel is in view, or the spec" in det.stats["warnings"][0]


def test_fiducial_not_found():
    # the panel shows the grid without its enlarged dots
    spec, cap, _ = capture("paper", scale=0.25)
    shown = dataclasses.replace(spec, fiducials=(), fiducial_size=0.0)
    img = render_dot_capture(shown, cap.rig, seed=0).image
    with pytest.raises(PatternNotFoundError, match="fiducial not found: the spec has 4 enlarged"):
        detect_grid(img, spec)


def test_fiducial_elsewhere_than_spec_says():
    # the spec puts the L elsewhere: the grid found around the real L runs past the spec's edge
    spec, cap, _ = capture("paper")
    moved = dataclasses.replace(spec, fiducials=((2, 2), (3, 2), (4, 2), (2, 3)))
    with pytest.raises(PatternNotFoundError, match="does not match the spec: dots continue"):
        detect_grid(cap.image, moved)


def test_wrong_polarity():
    spec, cap, _ = capture("paper", scale=0.25)
    with pytest.raises(PatternNotFoundError, match="polarity 'dark'"):
        detect_grid(cap.image, spec, polarity="dark")


def test_invalid_input():
    spec, cap, _ = capture("paper", scale=0.25)
    with pytest.raises(InvalidInputError, match="dtype int32"):
        detect_grid(cap.image.astype(np.int32), spec)
    f = cap.image.astype(np.float32)
    f[5, 5] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        detect_grid(f, spec)
    with pytest.raises(InvalidInputError, match="mono"):
        detect_grid(np.dstack([cap.image] * 3), spec)
    with pytest.raises(InvalidInputError, match="no fiducials"):
        detect_grid(cap.image, dataclasses.replace(spec, fiducials=(), fiducial_size=0.0))
    with pytest.raises(InvalidInputError, match="method must be"):
        detect_grid(cap.image, spec, method="global")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="DotGridSpec"):
        detect_grid(cap.image, {"cols": 3})  # type: ignore[arg-type]


def test_other_dtypes():
    spec, cap, truth = capture("paper", scale=0.25)
    for img in (cap.image.astype(np.float64), cap.image.astype(np.float32), (cap.image >> 4).astype(np.uint8)):
        det = detect_grid(img, spec)
        assert det.found.all() and np.nanmax(errors(det, truth)) < 0.2


def test_small_dots_fall_back_to_full_resolution():
    # camera farther away than the frame-filling prior: dots 1.9 px, pitch 25 px; the 2x2-binned
    # blob search loses the dots, the full-resolution retry finds them
    spec, cap, truth = capture("barrel", magnification=0.6)
    det = detect_grid(cap.image, spec, centroid="weighted")
    assert det.stats["fiducial"]["binning"] == 1
    assert det.found.all()
    # smaller, fainter dots: shot-noise error larger; max 0.1 px (measured 0.033)
    assert np.nanmax(errors(det, truth)) < 0.1


def test_custom_centroider_and_window():
    from panelrectify.detection import WeightedCentroid

    spec, cap, truth = capture("paper")
    det = detect_grid(cap.image, spec, centroid=WeightedCentroid(1.8), half_window=7)
    assert det.found.all() and np.nanmax(errors(det, truth)) < 0.06


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper", "barrel", "fisheye"])
def test_full_size_figures(name):
    # the figures of the grid module docstring (full size, seed 0)
    spec, clean, truth = capture(name, 1.0, noise=False)
    fm = spec.fiducial_mask()
    det = detect_grid(clean.image, spec, centroid="weighted")
    assert det.found.all()
    e = errors(det, truth)
    assert e[~fm].max() <= 0.01 and np.abs((det.camera_xy - truth)[~fm].mean(axis=0)).max() <= 0.002
    spec, cap, truth = capture(name, 1.0)
    for method, cen, rms_max in (("guided", "weighted", 0.015), ("guided", None, 0.12),
                                 ("local", None, 0.1)):
        det = detect_grid(cap.image, spec, method=method, centroid=cen)
        e = errors(det, truth)[~fm]
        assert det.found.all() and e.max() < 0.5
        assert np.sqrt((e**2).mean()) < rms_max


def test_hot_pixels_on_dots_rejected():
    # a hot pixel (800-4095 DN) inside a dot's window would pull its centroid by up to 0.5 px;
    # such dots are rejected as "single-pixel spike", the others keep full accuracy
    # (300 hot pixels on a 3.4 Mpx frame: ~3 % of the dot windows hold one)
    spec, cap, truth = capture("paper", defects=Defects(hot_pixels=300))
    det = detect_grid(cap.image, spec, centroid="weighted")
    spikes = [r for r in det.rejected if "spike" in r.reason]
    assert len(spikes) >= 5
    assert det.stats["n_found"] >= 0.95 * spec.n_dots
    assert det.stats["n_found"] + len(det.rejected) == spec.n_dots
    assert np.nanmax(errors(det, truth)) < 0.06  # as on the clean capture
    # the paper's centroid sums every pixel above its threshold: a hot pixel would add 0.5 px
    det = detect_grid(cap.image, spec)
    assert np.nanmax(errors(det, truth)) < 0.3  # its pixel-phase error alone reaches 0.2


def test_too_dark():
    # 1/300 of the default exposure: the dots' peaks are ~7x the noise around the fiducial and
    # most dots would be lost; that is an error, not a sparse result
    spec, cap, _ = capture("paper", scale=0.25, photometry=Photometry(exposure=0.002))
    with pytest.raises(PatternNotFoundError, match="too dark.*increase the exposure"):
        detect_grid(cap.image, spec)
    # 1/130: dim but usable
    spec, cap, truth = capture("paper", scale=0.25, photometry=Photometry(exposure=0.005))
    det = detect_grid(cap.image, spec, centroid="weighted")
    assert det.stats["n_found"] >= 0.8 * spec.n_dots and np.nanmax(errors(det, truth)) < 1.0


def test_dim_fiducial_not_confused():
    # very dim, strongly vignetted: an ordinary dot next to the L once passed for an enlarged one
    # and the grid came out turned by 180 deg; now the match requires alike enlarged dots. (The
    # fisheye's compressed edge images its dots 2.5x smaller than the centre's, and as much
    # dimmer: below exposure 0.008 the spec's extent check refuses the capture, see
    # docs/detection.md)
    spec, cap, truth = capture("fisheye", seed=1,
                               photometry=Photometry(exposure=0.008, vignetting=0.95))
    det = detect_grid(cap.image, spec, centroid="weighted")
    assert abs(det.orientation_deg - 0.2) < 1
    assert det.stats["n_found"] > 200  # the bright middle; the vignetted rest is too faint
    assert np.nanmax(errors(det, truth)) < 1.5  # shot noise at SNR ~5, not an index shift


def test_measurement_codes_agree_with_ok():
    """A dot the grid's checks rejected after its centroid succeeded must not read code 0 ("ok")."""
    from panelrectify import DotGridSpec, render_pattern
    from panelrectify.detection import REASONS, detect_grid
    from panelrectify.simulate import Defects, preset_rig, simulate_capture

    rig = preset_rig("paper", scale=0.5)
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=20, dot=3)
    cap = simulate_capture(render_pattern(spec), rig, seed=2, spec=spec,
                           defects=Defects(missing_dots=0.03, saturated_dots=5))
    det = detect_grid(cap.image, spec, centroid="weighted")
    m = det.measurement
    assert np.array_equal(m.ok, m.code == 0)
    assert (~m.ok).sum() >= 0.03 * spec.n_dots
    assert set(m.reason[~m.ok]) <= set(REASONS[1:])
