"""The σ map at a strongly compressed fisheye edge, against the simulator's truth: an equidistant
fisheye wider than the ``fisheye-wide`` preset (f = 1800 px at full size, 1.5 camera px per panel
px at the centre, 0.55 at the panel's corners) under strong vignetting (0.85)."""

from __future__ import annotations

import numpy as np
import pytest

from panelrectify import Calibration
from panelrectify.simulate import Photometry

from helpers import bench_module, dot_capture

B = bench_module("bench_uncertainty")


@pytest.mark.slow  # ~10 s: its own capture and calibration
def test_gradient_response_follows_the_dots_over_the_field():
    """The dots' gradient response shrinks with their image towards a compressed edge (measured
    p10-p90 0.80-2.66 px² at scale 0.25 against a median of 1.3-1.6) and is not round there
    (B_xy ±0.32 px²): each dot takes its neighbours' 2 × 2 response instead of the median of all.
    Scale 0.25, per axis inside the dot grid, every 4th panel px: map error 0.00179 panel px RMS,
    σ / real error 0.64 (a response per axis from one diagonal ramp: 0.00210 and 0.55; with one
    median for all: 0.00273 and 0.42)."""
    rig, spec, cap = dot_capture("fisheye-wide", 0.25, fx=450.0, fy=450.0, magnification=1.5,
                                 photometry=Photometry(vignetting=0.85))
    c = Calibration.from_capture(cap.image, spec)
    g = c.report["systematics"]["gradient"]
    lo, hi = np.asarray(g["beta_p10_p90_px2"])
    assert (hi / lo).min() > 1.8, g  # β varies over the field
    f = B.compare(c, rig, *B.grid_points(spec, 4))  # per axis, every 4th panel px in the grid
    real, ratio = f["real"], f["ratio"]
    assert real < 0.0020, real  # per axis, panel px (a response per axis: 0.00210)
    assert 0.6 < ratio < 1.6, ratio  # (a response per axis: 0.55)
