"""The dots' centres of light (detection/light.py): the estimator ``centroid="auto"`` takes under
an asymmetric PSF, against the simulator's truth."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from panelrectify import Calibration
from panelrectify.detection import WeightedCentroid
from panelrectify.detection.light import LightCentroid, offset_field
from panelrectify.simulate import ComaPSF

from helpers import bench_module, dot_capture

B = bench_module("bench_uncertainty")


def _map_rms(calib, rig, spec, step=4):
    """Euclidean RMS of the map's error inside the dot grid, panel px (through the truth's
    inverse Jacobian)."""
    x0, y0, x1, y1 = spec.grid_bounds()
    X, Y = np.meshgrid(np.arange(math.ceil(x0), math.floor(x1) + 1, step, dtype=np.float64),
                       np.arange(math.ceil(y0), math.floor(y1) + 1, step, dtype=np.float64))
    p = np.stack([X.ravel(), Y.ravel()], axis=1)
    e = np.einsum("nij,nj->ni", np.linalg.inv(rig.jacobian(p)), calib.model(p) - rig(p))
    return math.sqrt(np.mean((e**2).sum(axis=1)))


def test_light_centroid_is_the_first_moment_of_a_lopsided_dot():
    # a core left of the centre of light and a tail to its right (fluxes 7 : 3 of the light in
    # each, offsets -0.3 and +0.7 px): the weighted centroid follows the core, the first moment
    # above the border's background is the centre of light (noise-free: both errors are bias)
    yy, xx = np.mgrid[0:17, 0:17]
    for x0, y0 in ((8.3, 7.8), (7.55, 8.45)):
        core = np.exp(-((xx - x0 + 0.3) ** 2 + (yy - y0) ** 2) / 1.6) / (1.6 * np.pi)
        tail = np.exp(-((xx - x0 - 0.7) ** 2 + (yy - y0) ** 2) / 4.0) / (4.0 * np.pi)
        win = 200.0 + 7000.0 * core + 3000.0 * tail
        w = WeightedCentroid(1.5)
        r = LightCentroid(w).measure(win[None])
        assert abs(r["x"][0] - x0) < 2e-3 and abs(r["y"][0] - y0) < 2e-3
        assert w(win)[0] < x0 - 0.05  # pulled towards the core


def test_offset_field_fits_a_radial_field_and_leaves_the_noise():
    rng = np.random.default_rng(3)
    xy = rng.uniform([0, 0], [1200, 700], (1500, 2))
    c = np.array([599.5, 349.5])
    q = (xy - c) / 692.0
    rho2 = (q**2).sum(axis=1, keepdims=True)
    true = 0.04 * q * (1.0 + 0.5 * rho2)  # rho r-hat and rho^3 r-hat: degree 1 and 3
    noisy = true + rng.normal(0.0, 0.008, xy.shape)
    got, sig = offset_field(xy, noisy, (700, 1200))
    # 10 coefficients per axis over 1500 dots: sqrt(10 / 1500) of the noise, 0.00065 px
    err = np.sqrt(np.mean((got - true) ** 2))
    assert err < 0.0012
    # its own σ says so (RMS over the dots: exactly sqrt(p / n) of the residuals' σ)
    assert np.sqrt(np.mean(sig**2)) == pytest.approx(0.008 * np.sqrt(10 / 1500), rel=0.1)
    assert np.isnan(offset_field(xy[:5], noisy[:5], (700, 1200))[0]).all()  # too few dots


@functools.lru_cache(maxsize=1)
def _coma():
    rig, spec, cap = dot_capture("paper", 0.25, psf=ComaPSF(split=1.5))
    return rig, spec, cap, Calibration.from_capture(cap.image, spec)


def test_auto_under_coma_is_close_to_the_symmetric_twin(paper_quarter):
    """The default (``auto``) on the coma preset (split 1.5 px) against the same rig, seed and
    pattern with the symmetric default blur, scale 0.25. Measured: map RMS 0.00113 against the
    twin's 0.00064 panel px (1.77x); with the dots' ePSF (what ``auto`` took before) 0.00258
    (4.0x), with the weighted centres 0.045."""
    rig, spec, plain = paper_quarter
    c = _coma()[3]
    twin = Calibration.from_capture(plain.image, spec)
    assert c.report["centroid"] == "light" and twin.report["centroid"] == "weighted"
    r, r0 = _map_rms(c, rig, spec), _map_rms(twin, rig, spec)
    assert r <= 2.5 * r0, (r, r0)


def test_sigma_under_coma_carries_the_offset_fields_noise():
    """The polynomial field fitted to the offsets is one smooth error shared by all dots, which
    the map passes on whole: it is in the σ map's systematic part. Per axis inside the dot grid,
    every 4th panel px (the ``bench/bench_uncertainty.py`` statistic): σ / real error 0.88 with
    it (0.83 with a gradient response per axis), 0.59 without; full size 0.88 against 0.60."""
    rig, spec, cap, c = _coma()
    assert c.report["systematics"]["centre_field"]["sigma_rms_px"] > 1e-4
    ratio = B.compare(c, rig, *B.grid_points(spec, 4))["ratio"]  # per axis, every 4th panel px
    assert 0.7 <= ratio <= 1.6, ratio
