"""Homography: the protocol of every model (exact, noisy, round trip, degenerate, invalid)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panelrectify.errors import InvalidInputError
from panelrectify.mapping import FailedEstimation, Homography

H_TRUE = np.array([[1.27, 0.012, 310.4], [-0.009, 1.262, 120.7], [2.1e-6, -1.3e-6, 1.0]])


def test_exactly_four_points_give_the_exact_homography():
    # 4 pairs make an 8x9 system: the null vector must come from the full SVD
    src = np.array([[8.0, 5.0], [16.0, 5.0], [8.0, 12.0], [16.0, 12.0]]) * 5
    H = Homography(H_TRUE)
    est = Homography.from_estimate(src, H(src))
    assert est
    pts = np.random.default_rng(0).uniform(0, 3840, (50, 2))
    assert np.abs(est(pts) - H(pts)).max() < 1e-6


def test_noisy_many_points_and_large_coordinates():
    rng = np.random.default_rng(1)
    src = rng.uniform(0, 3840, (400, 2))
    dst = Homography(H_TRUE)(src) + rng.normal(0, 0.05, (400, 2))
    est = Homography.from_estimate(src, dst)
    res = est.residuals(src, dst)
    # residual RMS equals the noise's 2-D RMS (0.05·√2 ≈ 0.071) within a few %
    assert 0.065 < np.sqrt(np.mean(res**2)) < 0.075
    # and the estimate is the true H: over a 3840x2160 panel grid the mapped points differ by RMS
    # 0.0064, max 0.015 px as measured (8 parameters from 400 pairs: ~0.05·√(8/400)·√2); bound 2x
    g = np.stack(np.meshgrid(np.linspace(0, 3840, 40), np.linspace(0, 2160, 25)), -1).reshape(-1, 2)
    e = np.hypot(*(est(g) - Homography(H_TRUE)(g)).T)
    assert np.sqrt(np.mean(e**2)) < 0.013 and e.max() < 0.031


@settings(max_examples=50, deadline=None)
@given(x=st.floats(-500, 4500), y=st.floats(-500, 3000))
def test_round_trip(x, y):
    H = Homography(H_TRUE)
    p = np.array([[x, y]])
    assert np.abs(H.inverse(H(p)) - p).max() < 1e-6


def test_degenerate_and_invalid_input():
    line = np.stack([np.arange(10.0), 2 * np.arange(10.0)], axis=1)
    r = Homography.from_estimate(line, line * 1.3)
    assert isinstance(r, FailedEstimation) and not r and "collinear" in r.reason
    r = Homography.from_estimate(line[:3], line[:3])
    assert not r and "at least 4 point pairs, got 3" in r.reason
    with pytest.raises(InvalidInputError, match=r"\(N, 2\) array"):
        Homography.from_estimate(np.zeros((5, 3)), np.zeros((5, 3)))
    src = np.random.default_rng(2).uniform(0, 100, (6, 2))
    keep = src.copy()
    Homography.from_estimate(src, src + 1)
    assert np.array_equal(src, keep)  # inputs unchanged


def test_dense_map_matches_point_evaluation():
    H = Homography(H_TRUE)
    mx, my, valid = H.dense_map((50, 70), dtype=np.float64)
    assert valid.all()
    ref = H(np.array([[69.0, 49.0], [3.0, 17.0]]))
    assert np.allclose([mx[49, 69], my[49, 69]], ref[0], atol=1e-9)
    assert np.allclose([mx[17, 3], my[17, 3]], ref[1], atol=1e-9)
