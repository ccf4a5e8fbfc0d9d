"""The predicted map uncertainty against Monte Carlo on the simulator (rendered captures, new noise each)."""

from __future__ import annotations

import numpy as np

from panelrectify import DotGridSpec, render_pattern
from panelrectify.calibration import Calibration
from panelrectify.cli import main
from panelrectify.simulate import preset_rig, simulate_capture


def test_predicted_uncertainty_matches_monte_carlo_within_30_percent():
    rig = preset_rig("paper", scale=0.5)
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=20, dot=3)
    img = render_pattern(spec)
    rng = np.random.default_rng(5)
    x0, y0, x1, y1 = spec.grid_bounds()
    pts = np.stack([rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300)], axis=1)
    maps, preds = [], []
    n = 16
    for s in range(n):
        c = Calibration.from_capture(simulate_capture(img, rig, seed=100 + s).image, spec)
        maps.append(c.to_camera(pts))
        preds.append(c.model.map_uncertainty(pts, units="camera", per_axis=True))
    obs = np.asarray(maps).std(axis=0, ddof=1)  # observed 1-sigma per point and axis, camera px
    pred = np.sqrt(np.mean(np.square(preds), axis=0))
    # pooled over 300 points x 2 axes the observed RMS sigma has ~2% sampling error (n = 16),
    # so the 30% band of the issue is a real test of the prediction (measured ratio 0.86-0.98)
    ratio = float(np.sqrt(np.mean(pred**2) / np.mean(obs**2)))
    assert 0.7 <= ratio <= 1.3, ratio
    assert 0.75 <= float(np.median(pred / obs)) <= 1.3


def test_export_map_writes_uncertainty(tmp_path):
    rig = preset_rig("paper", scale=0.5)
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=20, dot=3)
    c = Calibration.from_capture(simulate_capture(render_pattern(spec), rig, seed=1).image, spec)
    c.save(tmp_path / "c.npz")
    assert main(["export-map", str(tmp_path / "c.npz"), "-o", str(tmp_path / "m.npz"), "--uncertainty"]) == 0
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        u = z["uncertainty"]
        assert u.shape == (h, w) and u.dtype == np.float32
        # panel px; the dots' noise (~0.007 camera px) averaged by the fit: well under 0.01 px
        assert 0 < float(np.nanmedian(u)) < 0.01
