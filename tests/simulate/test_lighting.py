"""Issue 15's simulator: glare bands, backlight steps, shadows (simulate/lighting.py) and the
field-dependent coma-like PSF (simulate/optics.py), against their exact definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelrectify.errors import InvalidInputError
from panelrectify.pattern import DotGridSpec
from panelrectify.simulate import (
    BacklightStep,
    ComaPSF,
    GlareBand,
    Lighting,
    Shadow,
    preset_rig,
    render_dot_capture,
)
from panelrectify.simulate.optics import coma_components
from panelrectify.simulate.render import render_irradiance


def _points_render(rig, pts, psf):
    h, w = rig.panel_shape
    vals = np.zeros((h, w))
    for u, v in pts:
        vals[v, u] = 1.0
    irr, _ = render_irradiance(vals, rig, subsamples=1, psf=psf)  # one exact splat per pixel
    return irr


def _moments(irr, cam, half=12):
    out = []
    for x, y in cam:
        ix, iy = int(round(x)), int(round(y))
        win = irr[iy - half : iy + half + 1, ix - half : ix + half + 1]
        yy, xx = np.mgrid[iy - half : iy + half + 1, ix - half : ix + half + 1]
        S = win.sum()
        pk = np.unravel_index(np.argmax(win), win.shape)
        out.append(((win * xx).sum() / S - x, (win * yy).sum() / S - y, S, xx[pk] - x, yy[pk] - y))
    return np.array(out)


def test_coma_centre_of_light_is_the_chief_ray_while_the_peak_is_not():
    # single panel pixels rendered with one sub-aperture each: each is one splat at the rig's exact
    # image, so the centre of light must be that image to the pixel-integrated Gaussian's aliasing
    # (~1e-5 px); the issue asks <= 1e-3 px. The split is 1.5 px at the frame corners.
    rig = preset_rig("barrel", scale=0.25)
    h, w = rig.panel_shape
    pts = [(6, 5), (w - 7, h - 6), (w // 2, h // 2), (17, h - 9), (w - 30, 12), (200, 100)]
    cam = rig(np.array(pts, float))
    m_coma = _moments(_points_render(rig, pts, ComaPSF(split=1.5)), cam)
    m_sym = _moments(_points_render(rig, pts, None), cam)
    assert np.abs(m_coma[:, :2]).max() <= 1e-3  # measured 3e-6 px
    assert np.allclose(m_coma[:, 2], m_sym[:, 2], rtol=1e-6)  # the PSF keeps the flux
    # near the corners the core sits on the chief ray's inner side: the peak is off by > 0.2 px
    # along the radius, towards the principal point (the symmetric PSF's peak only by rounding)
    pp = np.array(rig.principal_point)
    rad = (cam - pp) / np.hypot(*(cam - pp).T)[:, None]
    shift = ((m_coma[:, 3:5] - m_sym[:, 3:5]) * rad).sum(axis=1)
    corner = np.hypot(*(cam - pp).T) > 0.8 * math.hypot(*rig.camera_shape) / 2
    assert corner.sum() >= 2 and (shift[corner] <= 0).all()


def test_coma_components_have_zero_mean_and_the_split_grows_with_the_field():
    psf = ComaPSF(split=1.5, tail_fraction=0.3)
    for rho in (0.0, 0.3, 1.0):
        w, off, sig = coma_components(psf, 0.7, rho)
        assert abs(w @ off) < 1e-12 and w.sum() == pytest.approx(1.0)
        assert off[1] - off[0] == pytest.approx(1.5 * rho)
        assert sig[1] == pytest.approx(1.12)
    with pytest.raises(InvalidInputError, match="tail_fraction"):
        ComaPSF(tail_fraction=1.0)
    with pytest.raises(InvalidInputError, match="split"):
        ComaPSF(split=-1)


def test_lighting_fields_follow_their_definitions():
    shape = (200, 300)
    g = GlareBand(level=0.3, width=0.05, angle_deg=0.0, offset=0.0).irradiance(shape)
    # horizontal band through the centre: constant along x, Gaussian across with sigma 0.1 diag
    s = 0.05 * 2 * math.hypot(150, 100)
    y = np.arange(200) - 99.5
    assert np.allclose(g[:, 7], 0.3 * np.exp(-0.5 * (y / s) ** 2))
    assert np.allclose(g, g[:, :1])
    f = BacklightStep(depth=0.4, edge=0.02, angle_deg=90.0, offset=0.0).factor(shape)
    # vertical edge through the centre: 1 on one side, 0.6 far on the other, 0.8 on the line
    row = f[50]
    assert row.max() == pytest.approx(1.0, abs=1e-6) and row.min() == pytest.approx(0.6, abs=1e-6)
    assert np.interp(0.0, np.arange(300) - 149.5, row) == pytest.approx(0.8, abs=1e-9)
    assert np.allclose(f, f[:1])
    assert Shadow().depth > BacklightStep().depth and Shadow().edge < BacklightStep().edge
    with pytest.raises(InvalidInputError, match="depth"):
        BacklightStep(depth=1.5)
    with pytest.raises(InvalidInputError, match="needs angle_deg"):
        GlareBand().irradiance(shape)


def test_lighting_is_seeded_and_optional():
    rig = preset_rig("paper", scale=0.1)
    spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0], pitch=16, dot=3)
    lit = Lighting(glare=GlareBand(), backlight=BacklightStep())
    a = render_dot_capture(spec, rig, seed=4, lighting=lit)
    b = render_dot_capture(spec, rig, seed=4, lighting=lit)
    c = render_dot_capture(spec, rig, seed=5, lighting=lit)
    plain = render_dot_capture(spec, rig, seed=4)
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)
    assert a.lighting.glare.angle_deg == b.lighting.glare.angle_deg != c.lighting.glare.angle_deg
    # the default capture is what it was: the lighting stream is a separate child seed
    assert plain.lighting is None and plain.psf is None
    assert np.array_equal(plain.image, render_dot_capture(spec, rig, seed=4, lighting=None).image)
    # the glare adds light between the dots; the backlight scales the dots (expected, no noise)
    # (glare level 0.25 of a flat full-drive region: ~650 DN at the centre before vignetting)
    assert float((a.expected - plain.expected).max()) > 300
    with pytest.raises(InvalidInputError, match="lighting must be a Lighting"):
        render_dot_capture(spec, rig, lighting="glare")
    with pytest.raises(InvalidInputError, match="psf must be a ComaPSF"):
        render_dot_capture(spec, rig, psf=1.5)


def test_backlight_step_scales_each_panel_pixel_exactly():
    rig = preset_rig("ideal", scale=0.1)
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=16, dot=3)
    step = BacklightStep(depth=0.5, edge=0.01, angle_deg=90.0, offset=0.0)
    a = render_dot_capture(spec, rig, seed=0, noise=False, lighting=Lighting(backlight=step))
    b = render_dot_capture(spec, rig, seed=0, noise=False)
    f = step.factor(rig.panel_shape)
    # a dot far on the dim side: its signal above the black level is halved
    far = spec.dot_centers()[np.argmin(spec.dot_centers()[:, 0])]  # (the normal points to -x)
    assert f[int(far[1]), int(far[0])] == pytest.approx(0.5, abs=1e-6)
    x, y = rig(far[None])[0]
    sl = np.s_[int(y) - 3 : int(y) + 4, int(x) - 3 : int(x) + 4]
    ph = a.photometry
    ratio = (a.expected[sl] - ph.black_level).sum() / (b.expected[sl] - ph.black_level).sum()
    assert ratio == pytest.approx(0.5, rel=1e-5)


@pytest.mark.slow
def test_full_size_lit_and_coma_captures_keep_their_truth():
    """Full size (4896x2752): the glare and the backlight step leave the geometry alone, and the
    coma PSF keeps every dot's centre of light on its truth, measured on the noise-free signal."""
    from panelrectify.detection import measure_dots

    rig = preset_rig("paper")
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=40, dot=3)
    cap = render_dot_capture(spec, rig, seed=0, noise=False, psf=ComaPSF(split=1.5))
    truth = cap.dot_truth()[~spec.fiducial_mask().ravel()]
    sig = cap.expected.astype(np.float64) - cap.photometry.black_level
    # unweighted first moment in a 25 px window (no background to remove in the noise-free signal)
    m = _moments(sig, truth, half=12)
    # a 3x3 dot's own curvature and the sub-apertures' spread: measured max 2e-4 px
    assert np.abs(m[:, :2]).max() < 1e-3
    lit = render_dot_capture(spec, rig, seed=0, lighting=Lighting(glare=GlareBand(), backlight=BacklightStep()))
    assert lit.image.shape == (2752, 4896) and lit.lighting.backlight.offset is not None
    d = measure_dots(lit.image, truth[:50], half_window=8)
    assert d.ok.all()
