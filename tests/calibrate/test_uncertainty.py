"""The predicted map uncertainty against Monte Carlo on the simulator (rendered captures, new noise each)."""

from __future__ import annotations

import numpy as np
import pytest

from panelrectify import render_pattern
from panelrectify.calibrate.calibration import Calibration
from panelrectify.cli import main
from panelrectify.simulate import preset_rig, simulate_capture

from helpers import dot_capture, dot_spec


def test_predicted_uncertainty_matches_monte_carlo_within_30_percent():
    rig = preset_rig("paper", scale=0.5)
    spec = dot_spec(rig)
    img = render_pattern(spec)
    rng = np.random.default_rng(5)
    x0, y0, x1, y1 = spec.grid_bounds()
    pts = np.stack([rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300)], axis=1)
    maps, preds = [], []
    n = 8
    for s in range(n):
        c = Calibration.from_capture(simulate_capture(img, rig, seed=100 + s).image, spec,
                                     systematics="off")  # the noise part alone: half the time
        maps.append(c.to_camera(pts))
        # the noise part: what repeats with fresh noise measure (the systematic and model parts
        # are the same in every repeat, so Monte Carlo cannot see them; tests below check them)
        preds.append(c.model.map_uncertainty(pts, units="camera", per_axis=True, part="noise"))
    obs = np.asarray(maps).std(axis=0, ddof=1)  # observed 1-sigma per point and axis, camera px
    pred = np.sqrt(np.mean(np.square(preds), axis=0))
    # pooled over 300 points x 2 axes the observed RMS sigma has ~3% sampling error (n = 8),
    # so the 30% band of the issue is a real test of the prediction (measured ratio 0.86-0.98 with
    # n = 16, 1.03 with these 8 seeds; median per point 1.09)
    ratio = float(np.sqrt(np.mean(pred**2) / np.mean(obs**2)))
    assert 0.7 <= ratio <= 1.3, ratio
    assert 0.75 <= float(np.median(pred / obs)) <= 1.3


def test_export_map_writes_uncertainty(tmp_path):
    rig, spec, cap = dot_capture("paper", 0.5, seed=1)
    h, w = rig.panel_shape
    c = Calibration.from_capture(cap.image, spec)
    c.save(tmp_path / "c.npz")
    assert main(["export-map", str(tmp_path / "c.npz"), "-o", str(tmp_path / "m.npz"), "--uncertainty"]) == 0
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        u = z["uncertainty"]
        assert u.shape == (h, w) and u.dtype == np.float32
    rng = np.random.default_rng(0)
    ys, xs = rng.integers(0, h, 300), rng.integers(0, w, 300)
    p = np.stack([xs, ys], axis=1).astype(np.float64)
    panel = c.model.map_uncertainty(p, units="panel")
    camera = c.model.map_uncertainty(p, units="camera")
    noise = c.model.map_uncertainty(p, units="panel", part="noise")
    # the file holds the panel-px prediction at each pixel (measured: within 3.3e-5 relative, the
    # coarse grid's interpolation and float32), not the camera-px one, which is larger by the
    # magnification (1.25 camera px per panel px here; measured median ratio 1.248)
    assert np.abs(u[ys, xs] / panel - 1).max() < 1e-3
    mag = np.sqrt(np.abs(np.linalg.det(rig.jacobian(p))))
    assert np.median(camera / panel / mag) == pytest.approx(1.0, abs=0.01)
    # the size of the noise part: dot noise (sigma_hat 0.0067 camera px) averaged by the fit;
    # measured median 1.87e-4 panel px; within 2x either way
    assert 0.5 * 1.87e-4 <= float(np.nanmedian(noise)) <= 2 * 1.87e-4
    # the total holds the noise part and never less
    assert (panel >= noise * (1 - 1e-9)).all()


def test_uncertainty_parts_equal_map_uncertainty_part_by_part():
    # the calibration's summary evaluates every part once on a grid: the same numbers as
    # map_uncertainty(part=...) at those points (measured: within 4e-16 relative)
    rig, spec, cap = dot_capture("barrel", 0.5, seed=2)
    h, w = rig.panel_shape
    c = Calibration.from_capture(cap.image, spec)
    m = c.model
    assert set(m.error_terms) >= {"noise", "systematic"}
    xs, ys = np.linspace(30.0, w - 40.0, 17), np.linspace(25.0, h - 30.0, 9)
    X, Y = np.meshgrid(xs, ys)
    p = np.stack([X.ravel(), Y.ravel()], axis=1)
    parts = m.uncertainty_parts(xs, ys)
    assert set(parts) == {"total", *m.error_terms}
    for name in parts:
        ref = m.map_uncertainty(p, part=name)
        np.testing.assert_allclose(parts[name], ref, rtol=1e-9, atol=1e-15)
    assert (parts["total"] >= parts["noise"]).all() and (parts["total"] > parts["noise"]).any()
