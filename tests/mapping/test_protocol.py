"""Every panel → camera model follows the one protocol of panelrectify.mapping.PanelToCamera.

Each model is fitted to the same mildly distorted view of a small grid (exact points, no noise)
and then asked the same questions: call, inverse, residuals, jacobian, dense_map, to_arrays /
from_arrays, repr, and ``from_estimate`` on degenerate input (a falsy FailedEstimation with its
reason, never an exception).
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from panelrectify.mapping import (
    CellBilinearMap,
    FailedEstimation,
    Homography,
    LensPlaneModel,
    LensSplineModel,
    PanelToCamera,
    ParametricMap,
    SmoothMap,
)
from panelrectify.pattern import DotGridSpec

SPEC = DotGridSpec.for_panel(width=480, height=320, pitch=40, dot=3)  # 12 x 8 dots


def _view(p: np.ndarray) -> np.ndarray:
    """A gentle projective view, then a little barrel about (320, 200): panel -> camera (x, y)."""
    w = 1.0 + 2e-5 * p[:, :1] + 1e-5 * p[:, 1:]
    u = (1.27 * p + [12.0, 7.5]) / w
    c = np.array([320.0, 200.0])
    r2 = (((u - c) / 400.0) ** 2).sum(axis=1, keepdims=True)
    return c + (u - c) * (1 - 0.02 * r2)


PANEL = SPEC.dot_centers()
CAMERA = _view(PANEL)
GRID = CAMERA.reshape(SPEC.rows, SPEC.cols, 2)

FITS = {
    "Homography": lambda: Homography.from_estimate(PANEL, CAMERA),
    "LensPlaneModel": lambda: LensPlaneModel.from_estimate(PANEL, CAMERA),
    "LensSplineModel": lambda: LensSplineModel.from_estimate(PANEL, CAMERA),
    "CellBilinearMap": lambda: CellBilinearMap.from_estimate(SPEC, GRID),
    "ParametricMap": lambda: ParametricMap.from_estimate(SPEC, GRID),
    "SmoothMap": lambda: SmoothMap.from_estimate(SPEC, GRID),
}
LINE = np.stack([np.arange(30.0), 2 * np.arange(30.0)], axis=1)  # collinear points
DEGENERATE = {
    "Homography": (lambda: Homography.from_estimate(LINE, LINE), "degenerate"),
    "LensPlaneModel": (lambda: LensPlaneModel.from_estimate(PANEL[:5], CAMERA[:5]), "at least 10"),
    "LensSplineModel": (lambda: LensSplineModel.from_estimate(LINE, LINE), "degenerate"),
    "CellBilinearMap": (lambda: CellBilinearMap.from_estimate(SPEC, np.full_like(GRID, np.nan)),
                        "all dots are missing"),
    "ParametricMap": (lambda: ParametricMap.from_estimate(SPEC, np.full_like(GRID, np.nan)),
                      "all dots are missing"),
    "SmoothMap": (lambda: SmoothMap.from_estimate(SPEC, np.full_like(GRID, np.nan)),
                  "all dots are missing"),
}
# points strictly inside grid cells (the per-cell bilinear map is only C0 across cell borders)
INNER = PANEL[(PANEL[:, 0] < 400) & (PANEL[:, 1] < 260)] + [13.3, 9.7]


@pytest.fixture(scope="module", params=sorted(FITS))
def model(request):
    m = FITS[request.param]()
    assert m, f"{request.param} failed to fit: {m!r}"
    return m


def test_one_protocol_one_signature(model):
    assert isinstance(model, PanelToCamera)
    # residuals is written once, in the protocol; inverse is a method on every model
    assert type(model).residuals is PanelToCamera.residuals
    assert list(inspect.signature(model.inverse).parameters)[0] == "camera_xy"
    assert list(inspect.signature(model.__call__).parameters)[0] == "panel_xy"
    assert type(model).__name__ in repr(model)


def test_call_inverse_residuals(model):
    cam = model(INNER)
    assert cam.shape == INNER.shape and cam.dtype == np.float64
    # residuals: the Euclidean camera-px distance, per point
    np.testing.assert_allclose(model.residuals(PANEL, CAMERA), np.hypot(*(model(PANEL) - CAMERA).T),
                               rtol=1e-12, atol=1e-15)
    if not isinstance(model, Homography):  # the others hold this view exactly (measured 2.5e-13)
        assert model.residuals(PANEL, CAMERA).max() < 1e-9
    # inverse(model(p)) == p: Newton stops at 1e-9 camera px (measured max 7.2e-10 panel px, for
    # the plane-lens models with their central-difference Jacobian; 1.5e-12 for the others)
    np.testing.assert_allclose(model.inverse(cam), INNER, rtol=0, atol=2e-9)


def test_jacobian_is_the_derivative(model):
    J = model.jacobian(INNER)
    assert J.shape == (len(INNER), 2, 2)
    h = 1e-3
    for c in range(2):
        d = np.zeros(2)
        d[c] = h
        num = (model(INNER + d) - model(INNER - d)) / (2 * h)
        # central differences (h = 1e-3) of smooth maps agree with the Jacobian to rounding:
        # measured max 1.1e-9 (the plane-lens models differentiate numerically themselves)
        np.testing.assert_allclose(J[:, :, c], num, rtol=0, atol=3e-9)


def test_dense_map_and_serialisation(model):
    mx, my, valid = model.dense_map((40, 60))
    assert mx.shape == my.shape == valid.shape == (40, 60) and mx.dtype == np.float32
    inside = valid[8:, 8:]  # the grid starts at (20, 20): the dense map covers it
    assert inside.all()
    yy, xx = np.mgrid[20:40, 20:60]
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64)
    ref = model(pts)
    # float32 maps of the exact evaluation: float32 rounding at ~100 px is 3.8e-6 (measured max
    # 3.82e-6; the grid models interpolate a coarse exact grid, see test_models.py)
    assert np.abs(mx[20:, 20:].ravel() - ref[:, 0]).max() < 8e-6
    assert np.abs(my[20:, 20:].ravel() - ref[:, 1]).max() < 8e-6
    again = type(model).from_arrays(model.to_arrays(), model.params(), SPEC)
    np.testing.assert_array_equal(again(INNER), model(INNER))
    assert model.params()["model"] == type(model).__name__


@pytest.mark.parametrize("name", sorted(DEGENERATE))
def test_degenerate_input_is_a_falsy_failure_with_its_reason(name):
    fit, reason = DEGENERATE[name]
    r = fit()
    assert isinstance(r, FailedEstimation) and not r
    assert reason in r.reason
