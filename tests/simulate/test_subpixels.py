"""Sub-pixel rendering: emitters at their layout positions and sizes, per-colour blur, colour truths.

Rigs at ``scale=0.25`` (camera 1224×688, panel 960×540), noise-free unless said.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from panelrectify.errors import InvalidInputError
from panelrectify.layout import BUILTIN_LAYOUTS, Layout
from panelrectify.simulate import Photometry, preset_rig, render_irradiance, simulate_capture
from panelrectify.simulate.frames import measurement_photometry, render_dark, render_flat
from panelrectify.simulate.panel import make_color_truth, make_color_truths, make_panel_truth
from panelrectify.simulate.subpixels import color_blur_sigma, render_subpixel_irradiance

SCALE = 0.25
# panel pixels spread over the frame; moved right to the next pixel with the colour where needed
PIXELS = ((101, 77), (480, 270), (37, 500), (900, 33), (613, 311), (250, 420))


def moments(img: np.ndarray, x: float, y: float, r: int = 8) -> tuple[np.ndarray, float, float]:
    """Intensity centroid (x, y) and second central moments (var x, var y) in a (2r+1)² window."""
    ix, iy = int(round(x)), int(round(y))
    w = img[iy - r:iy + r + 1, ix - r:ix + r + 1]
    yy, xx = np.mgrid[iy - r:iy + r + 1, ix - r:ix + r + 1]
    s = w.sum()
    cx, cy = (w * xx).sum() / s, (w * yy).sum() / s
    return np.array([cx, cy]), float((w * (xx - cx) ** 2).sum() / s), float((w * (yy - cy) ** 2).sum() / s)


def lit_pixels(layout: Layout, color: str, shape: tuple[int, int]) -> list[tuple[int, int]]:
    has = layout.geometry(color, shape)["has"]
    out = []
    for x, y in PIXELS:
        while not has[y, x]:
            x += 1
        out.append((x, y))
    return out


@pytest.mark.parametrize("lens", ["paper", "fisheye-wide"])
@pytest.mark.parametrize("name", ["rgb-stripe", "pentile-rgbg", "diamond"])
def test_an_emitter_is_rendered_at_its_sub_pixel(lens, name):
    rig = preset_rig(lens, scale=SCALE)
    lay = BUILTIN_LAYOUTS[name]
    for c in "RGB":
        geo = lay.geometry(c, rig.panel_shape)
        pix = lit_pixels(lay, c, rig.panel_shape)
        v = np.zeros(rig.panel_shape)
        for x, y in pix:
            v[y, x] = 1.0
        irr, m = render_subpixel_irradiance(v, rig, lay, color=c)
        assert m == 4  # sparse
        for x, y in pix:
            # the exact image of the sub-pixel's centre, (x + dx, y + dy) in panel px
            want = rig([[x + geo["dx"][y, x], y + geo["dy"][y, x]]])[0]
            got, _, _ = moments(irr, *want)
            # noise-free light centre: measured <= 0.0001 px (the curvature of the map across the
            # emitter); 0.02 px is the requirement
            assert np.hypot(*(got - want)) <= 0.02, (name, c, x, y, got, want)
            if abs(geo["dx"][y, x]) + abs(geo["dy"][y, x]) > 0:
                # and not at the pixel centre: 0.16-0.48 camera px away on these rigs
                assert np.hypot(*(got - rig([[x, y]])[0])) > 0.15


def test_rgb_stripe_red_sits_a_third_of_a_pixel_left():
    rig = preset_rig("paper", scale=SCALE)
    v = np.zeros(rig.panel_shape)
    v[270, 480] = 1.0
    irr, _ = render_subpixel_irradiance(v, rig, BUILTIN_LAYOUTS["rgb-stripe"], color="R")
    map_x, map_y = rig.truth_map()
    mx = map_x[270, 479] + (map_x[270, 480] - map_x[270, 479]) * 2 / 3  # (x - 1/3, y), to ~1e-6 px
    got, _, _ = moments(irr, mx, map_y[270, 480])
    exact = rig([[480 - 1 / 3, 270.0]])[0]
    assert abs(mx - exact[0]) < 1e-3
    assert np.hypot(*(got - exact)) <= 0.02
    assert got[0] < map_x[270, 480] - 0.35  # 0.41 camera px left of the pixel centre


def test_blue_blurs_more_than_red():
    rig = preset_rig("paper", scale=SCALE)
    ph = Photometry()
    lay = BUILTIN_LAYOUTS["diamond"]  # R and B: the same 0.5 x 0.5 square
    mag2 = abs(np.linalg.det(rig.jacobian([[480, 270]])[0]))
    var = {}
    for c in "RB":
        (x, y), = lit_pixels(lay, c, rig.panel_shape)[1:2]
        v = np.zeros(rig.panel_shape)
        v[y, x] = 1.0
        irr, m = render_subpixel_irradiance(v, rig, lay, color=c, photometry=ph)
        geo = lay.geometry(c, rig.panel_shape)
        _, vx, vy = moments(irr, *rig([[x + geo["dx"][y, x], y + geo["dy"][y, x]]])[0])
        var[c] = (vx, vy)
        # second moment = blur² + pixel (1/12) + the emitter's box (side² |det J| / 12): to 1 %
        expect = color_blur_sigma(ph, c) ** 2 + 1 / 12 + 0.25 * mag2 / 12
        assert vx == pytest.approx(expect, rel=0.01) and vy == pytest.approx(expect, rel=0.01)
    assert color_blur_sigma(ph, "R") == pytest.approx(0.63) and color_blur_sigma(ph, "B") == pytest.approx(0.875)
    # blue's variance exceeds red's by 0.875² - 0.63² = 0.369 px² (measured 0.369)
    assert var["B"][0] - var["R"][0] == pytest.approx(0.875**2 - 0.63**2, rel=0.01)


def test_a_square_sub_pixel_renders_as_the_square_emitter_does():
    """The rectangle kernel with equal sides is the square one: exact to rounding."""
    lay = Layout.from_dict({"name": "square", "tile": [1, 1], "subpixels": [
        {"color": "R", "at": [0, 0], "x": -0.45, "y": 0.0, "w": 0.08, "h": 0.5},
        {"color": "G", "at": [0, 0], "x": 0.0, "y": 0.0, "w": 0.8, "h": 0.8},
        {"color": "B", "at": [0, 0], "x": 0.45, "y": 0.0, "w": 0.08, "h": 0.5}]})
    rig = preset_rig("barrel", scale=SCALE)
    ph = Photometry(fill_factor=0.64)
    v = np.zeros(rig.panel_shape)
    v[::7, ::5] = np.random.default_rng(3).uniform(0.2, 1.0, v[::7, ::5].shape)
    a, ma = render_irradiance(v, rig, photometry=ph)
    b, mb = render_subpixel_irradiance(v, rig, lay, color="G", photometry=ph)
    assert ma == mb == 4
    assert np.abs(a - b).max() <= 1e-12 * a.max()


def test_light_is_the_drive_times_the_cell_area():
    rig = preset_rig("barrel", scale=SCALE)
    for name, c in (("rgb-stripe", "R"), ("pentile-rgbg", "B"), ("diamond", "G")):
        lay = BUILTIN_LAYOUTS[name]
        geo = lay.geometry(c, rig.panel_shape)
        for x, y in lit_pixels(lay, c, rig.panel_shape)[:3]:
            v = np.zeros(rig.panel_shape)
            v[y, x] = 0.6
            irr, _ = render_subpixel_irradiance(v, rig, lay, color=c)
            at = [[x + geo["dx"][y, x], y + geo["dy"][y, x]]]
            area = abs(np.linalg.det(rig.jacobian(at)[0]))  # camera px² per panel px² at the emitter
            cx, cy = rig(at)[0].round().astype(int)
            # drive × |det J| × the cell (1 pitch²), whatever the emitter's size: to 2e-5 (the
            # Gaussian tails beyond 5 sigma, |det J| across the emitter); the barrel's |det J|
            # changes by 2e-4 between the pixel centre and the stripe's
            assert irr[cy - 12:cy + 13, cx - 12:cx + 13].sum() == pytest.approx(0.6 * area, rel=2e-5)


@pytest.mark.parametrize("lens", [pytest.param("paper", marks=pytest.mark.slow), "fisheye-wide"])
def test_a_uniformly_driven_colour_images_like_the_flat(lens):
    rig = preset_rig(lens, scale=SCALE)
    ph = measurement_photometry(rig)  # vignetting, PRNU, dust, dark signal: the same in both
    dark = render_dark(rig, photometry=ph, noise=False).expected.astype(np.float64)
    flat = render_flat(rig, photometry=ph, noise=False).expected.astype(np.float64) - dark
    h, w = rig.panel_shape
    H, W = rig.camera_shape
    yy, xx = np.mgrid[0:H, 0:W]
    uv = rig.inverse(np.stack([xx.ravel(), yy.ravel()], 1).astype(np.float64)).reshape(H, W, 2)
    with np.errstate(invalid="ignore"):
        inside = (uv[..., 0] > 10) & (uv[..., 0] < w - 11) & (uv[..., 1] > 10) & (uv[..., 1] < h - 11)
    scale = ph.exposure / 0.70  # the flat's level (frames.FLAT_LEVEL) against the panel's exposure
    # (layout, colour, per-camera-pixel bound): the emitters' moiré against the camera pixels, measured
    # 0.31 / 0.14 % (stripe R), 0.003 / 0.001 % (stripe B), 1.5 / 0.8 % (diamond B), 13 / 9 %
    # (pentile R: every other pixel, a period-2 checkerboard) on paper / fisheye-wide
    cases = (("rgb-stripe", "R", 0.004), ("rgb-stripe", "B", 2e-4), ("diamond", "B", 0.02),
             ("pentile-rgbg", "R", 0.15))
    for name, c, per_px in cases:
        lay = BUILTIN_LAYOUTS[name]
        share = lay.geometry(c, rig.panel_shape)["has"].mean()  # 1 or 1/2
        cap = simulate_capture(np.ones(rig.panel_shape), rig, noise=False, photometry=ph, layout=lay, color=c)
        light = cap.expected - dark
        r = light[inside] / flat[inside] / (share * scale) - 1
        # one photometric scale: the mean over the panel's image is the flat's × the share, to 1e-4
        assert abs(r.mean()) <= 1e-4, (name, c, r.mean())
        assert np.abs(r).max() <= per_px, (name, c, np.abs(r).max())
        # 5 x 5 camera px means (the moiré's beat averaged out): measured <= 0.05 % on paper,
        # 0.14 % on fisheye-wide (pentile R)
        rb = uniform_filter(light, 5)[inside] / uniform_filter(flat, 5)[inside] / (share * scale) - 1
        assert np.abs(rb).max() <= 2e-3, (name, c, np.abs(rb).max())


def test_several_colours_in_one_render_are_the_sum_of_each():
    rig = preset_rig("paper", scale=SCALE)
    lay = BUILTIN_LAYOUTS["pentile-rgbg"]
    g = np.random.default_rng(5)
    rgb = np.zeros(rig.panel_shape + (3,))
    rgb[::6, ::4] = g.uniform(0, 1, rgb[::6, ::4].shape)
    both, m = render_subpixel_irradiance(rgb, rig, lay, subsamples=3)
    each = sum(render_subpixel_irradiance(rgb[..., k], rig, lay, color=c, subsamples=3)[0]
               for k, c in enumerate("RGB"))
    # to 1e-9: one render splats every colour over the radius of the widest blur (blue), so the
    # red and green tails reach a little further than alone (measured 6e-11)
    assert m == 3 and np.abs(both - each).max() <= 1e-9 * both.max()
    cap = simulate_capture((rgb * 255).astype(np.uint8), rig, layout=lay, noise=False)
    assert cap.image.shape == rig.camera_shape and int(cap.image.max()) > 1000


def test_colour_truth_is_nan_where_there_is_no_sub_pixel():
    lay = BUILTIN_LAYOUTS["pentile-rgbg"]
    shape = (200, 300)
    truths = make_color_truths(shape, lay, seed=4)
    assert sorted(truths) == ["B", "G", "R"]
    r = truths["R"]
    has = lay.geometry("R", shape)["has"]
    assert np.array_equal(np.isnan(r.luminance), ~has) and has.mean() == 0.5
    assert np.isfinite(truths["G"].luminance).all()  # every pentile pixel has a green
    assert float(np.nanmean(r.luminance)) == pytest.approx(1.0, abs=0.02)
    xy = r.defect_xy
    assert len(xy) >= 6 and has[xy[:, 1], xy[:, 0]].all()  # defects on R sub-pixels only
    assert {d["color"] for d in r.defects()} == {"R"} and r.color == "R"
    # a defect's relative value is to the median of its 15 x 15 neighbours that have an R
    x, y = xy[0]
    med = np.nanmedian(r.luminance[max(y - 7, 0):y + 8, max(x - 7, 0):x + 8])
    assert r.luminance[y, x] / med == pytest.approx(r.defect_relative[0])
    # the drives of a colour's frames are 0 where it has no sub-pixel
    d = r.sparse_drive(3, 0, 0)
    assert np.isfinite(d).all() and (d[~has] == 0).all() and (d[0::3, 0::3][has[0::3, 0::3]] > 0).all()
    assert np.isfinite(r.full_drive()).all()
    # seeded per colour: R and B differ, the same seed gives the same panel
    assert not np.allclose(truths["B"].mura, r.mura)
    assert np.array_equal(make_color_truth(shape, lay, "R", seed=4).luminance, r.luminance, equal_nan=True)
    assert np.isfinite(make_panel_truth(shape, seed=4).luminance).all()  # mono truth unchanged


def test_refused():
    rig = preset_rig("paper", scale=0.1)
    lay = BUILTIN_LAYOUTS["rgb-stripe"]
    img = np.zeros(rig.panel_shape)
    with pytest.raises(InvalidInputError, match="color needs a layout"):
        simulate_capture(img, rig, color="R")
    with pytest.raises(InvalidInputError, match=r"\(H, W, 3\)"):
        simulate_capture(img, rig, layout=lay)
    with pytest.raises(InvalidInputError, match="--color must be R, G or B"):
        simulate_capture(img, rig, layout=lay, color="W")
    with pytest.raises(InvalidInputError, match="layout must be a Layout"):
        simulate_capture(img, rig, layout="rgb-stripe", color="R")
    with pytest.raises(InvalidInputError, match="color_blur"):
        Photometry(color_blur=(1.0, 1.0))
    with pytest.raises(InvalidInputError, match="color_blur"):
        Photometry(color_blur=(1.0, 1.0, 9.0))
    assert Photometry(color_blur=[1, 1, 1.5]).color_blur == (1.0, 1.0, 1.5)  # a list read from JSON
    ph = dataclasses.replace(Photometry(), color_blur=(1.0, 1.0, 1.0))
    assert color_blur_sigma(ph, "b") == pytest.approx(0.7)
