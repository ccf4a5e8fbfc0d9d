"""The illumination-gradient response as a 2 × 2 tensor per dot (calibrate/gradient.py), against a
known answer and against the simulator's noise-free truth at a compressed fisheye edge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelrectify import Calibration
from panelrectify.calibrate.gradient import gradient_response
from panelrectify.detection import WeightedCentroid
from panelrectify.detection.centroid import measure_windows
from panelrectify.detection.light import LightCentroid
from panelrectify.simulate import Photometry

from helpers import dot_capture


def test_response_of_a_first_moment_is_the_second_moment_of_a_dot_that_is_not_round():
    # elongated Gaussian dots (σ 2.0 and 1.0 px, major axis at 45°): a first moment moves by
    # Cov · ∇ln V under a linear ramp, Cov = [[2.5, 1.5], [1.5, 2.5]] px²; a gradient along x
    # moves it along y too (B_xy = 1.5), which a response per axis cannot hold
    yy, xx = np.mgrid[0:170, 0:230].astype(np.float64)
    centres = np.array([(20.3 + 24 * i, 20.7 + 26 * j) for j in range(6) for i in range(8)])
    inv = np.linalg.inv(np.array([[2.5, 1.5], [1.5, 2.5]]))
    img = np.full(xx.shape, 100.0)
    for cx, cy in centres:
        dx, dy = xx - cx, yy - cy
        img += 5e4 * np.exp(-0.5 * (inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy))
    cen = LightCentroid(WeightedCentroid(2.0))

    def measure(im):
        return measure_windows(im, centres, half_window=9, centroid=cen).xy.reshape(6, 8, 2)

    B = gradient_response(img, measure, measure(img))
    assert B.shape == (6, 8, 2, 2)
    # the window (19 px, 4.5 σ along the major axis at its corners) holds all but ~1e-4 of the
    # light; the first moment of point samples of a Gaussian has its variance to ~1e-6
    assert np.abs(B - np.array([[2.5, 1.5], [1.5, 2.5]])).max() < 0.02, B.reshape(-1, 4)[:3]


def _map_error_per_axis(calib, rig, spec, step=4):
    x0, y0, x1, y1 = spec.grid_bounds()
    X, Y = np.meshgrid(np.arange(math.ceil(x0), math.floor(x1) + 1, step, dtype=np.float64),
                       np.arange(math.ceil(y0), math.floor(y1) + 1, step, dtype=np.float64))
    p = np.stack([X.ravel(), Y.ravel()], axis=1)
    e = np.einsum("nij,nj->ni", np.linalg.inv(rig.jacobian(p)), calib.model(p) - rig(p))
    return math.sqrt(0.5 * np.mean((e**2).sum(axis=1)))


def test_fisheye_edge_bias_is_corrected_with_the_tensor():
    """An equidistant fisheye wider than ``fisheye-wide`` (f = 1800 px at full size; 1.5 camera
    px per panel px at the centre, 0.55 at the corners) under vignetting 0.85, noise-free, scale
    0.25: the dots compressed at the edge are not round, so the vignetting's radial gradient moves
    them partly across it. Map error per axis inside the grid, every 4th panel px: measured
    0.00019 panel px with the tensor, 0.00136 with a response per axis (7x more)."""
    rig, spec, cap = dot_capture("fisheye-wide", 0.25, fx=450.0, fy=450.0, magnification=1.5,
                                 photometry=Photometry(vignetting=0.85), noise=False)
    c = Calibration.from_capture(cap.image, spec)
    g = c.report["systematics"]["gradient"]
    lo, hi = g["beta_xy_p10_p90_px2"]
    assert lo < -0.1 and hi > 0.1, g  # measured ±0.32 px²: the dots at the diagonals are not round
    assert _map_error_per_axis(c, rig, spec) < 0.0005
    assert g["correction_rms_px"] == pytest.approx(0.0027, rel=0.2)  # measured 0.00266 px
