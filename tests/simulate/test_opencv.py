"""The simulator's geometry against independent implementations: OpenCV's projection and closed forms.

The simulator is the only truth the accuracy figures have, so its panel → camera chain (pose,
pinhole or equidistant projection, Brown–Conrady k1 k2 k3 p1 p2, intrinsics) is checked against
``cv2.projectPoints`` / ``cv2.fisheye.projectPoints`` built from the rig's *documented* parameters
(pose and translation re-derived here from ``Rig``'s docstring, not read from its parameter
vector), the ripple against its formula, and the truth map against both and against ``Rig.__call__``.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panelrectify.simulate import preset_rig

# OpenCV projects in float64; the two implementations agree to rounding: measured max 6e-11 camera
# px at full size (coordinates up to ~5000 px, float64 ulp ~1e-12, ~30 operations). 1e-9 px leaves
# room for other compilers' rounding; any modelling difference (a sign, a missing term, a half-pixel
# offset of the principal point) is orders of magnitude larger.
TOL_PX = 1e-9


def _opencv_pose(rig):
    """R (3x3), tvec, K and the object points' offset for ``rig``, from its documented definition.

    Panel point (u, v) is the 3-D point R·(u − u_c, v − v_c, 0) + t; R = R_z(rotation) · R_tilt
    (tilt about the in-plane axis at tilt_axis_deg from panel x); t_z = f_x / magnification and
    (t_x, t_y) put the pinhole image of the panel centre at the frame centre + (shift_x, shift_y):
    f_x t_x / t_z + c_x = (W − 1)/2 + shift_x with c_x = (W − 1)/2 + cx_offset.
    """
    g, t, a = (math.radians(v) for v in (rig.rotation_deg, rig.tilt_deg, rig.tilt_axis_deg))
    R_tilt, _ = cv2.Rodrigues(np.array([t * math.cos(a), t * math.sin(a), 0.0]))
    R_z, _ = cv2.Rodrigues(np.array([0.0, 0.0, g]))
    # projectPoints takes the 3x3 matrix as well; not cv2.Rodrigues(matrix) -> vector, which
    # returns 0 for rotations under ~1e-5 rad (OpenCV 5.1.0: its `s < 1e-5` branch; measured: a
    # 0.0004 deg tilt was dropped, 7e-4 camera px at the corners of a quarter-size frame)
    R = R_z @ R_tilt
    tz = rig.fx / rig.magnification
    tvec = np.array([(rig.shift_x - rig.cx_offset) * tz / rig.fx,
                     (rig.shift_y - rig.cy_offset) * tz / rig.fy, tz])
    cx = (rig.camera_width - 1) / 2 + rig.cx_offset
    cy = (rig.camera_height - 1) / 2 + rig.cy_offset
    K = np.array([[rig.fx, 0.0, cx], [0.0, rig.fy, cy], [0.0, 0.0, 1.0]])
    centre = np.array([(rig.panel_width - 1) / 2, (rig.panel_height - 1) / 2])
    return R, tvec, K, centre


def _object_points(panel_xy: np.ndarray, centre: np.ndarray) -> np.ndarray:
    p = np.asarray(panel_xy, np.float64) - centre
    return np.concatenate([p, np.zeros((len(p), 1))], axis=1).reshape(-1, 1, 3)


def opencv_pinhole(rig, panel_xy: np.ndarray) -> np.ndarray:
    """``cv2.projectPoints`` with the rig's pose, intrinsics and (k1, k2, p1, p2, k3); no ripple."""
    R, tvec, K, centre = _opencv_pose(rig)
    dist = np.array([rig.k1, rig.k2, rig.p1, rig.p2, rig.k3])
    q, _ = cv2.projectPoints(_object_points(panel_xy, centre), R, tvec, K, dist)
    return q.reshape(-1, 2)


def opencv_fisheye(rig, panel_xy: np.ndarray) -> np.ndarray:
    """``cv2.fisheye.projectPoints`` (equidistant, θ_d = θ with D = 0) with the rig's pose."""
    R, tvec, K, centre = _opencv_pose(rig)
    rvec, _ = cv2.Rodrigues(R)  # cv2.fisheye wants the vector: exact here (0.2 deg + 0.5 deg)
    assert np.linalg.norm(rvec) > 1e-4, "rotation too small for cv2.Rodrigues' matrix -> vector"
    q, _ = cv2.fisheye.projectPoints(_object_points(panel_xy, centre), rvec, tvec, K, np.zeros(4))
    return q.reshape(-1, 2)


def equidistant_closed_form(rig, panel_xy: np.ndarray) -> np.ndarray:
    """r_d = f·atan(r) written out with numpy (rotation matrix from the rig, the rest from the docs)."""
    _, tvec, K, centre = _opencv_pose(rig)
    R = rig.rotation_matrix()
    p = np.asarray(panel_xy, np.float64) - centre
    X = p @ R[:, :2].T + tvec
    x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    r = np.hypot(x, y)
    s = np.where(r > 0, np.arctan(r) / np.where(r > 0, r, 1), 1.0)
    return np.stack([K[0, 0] * x * s + K[0, 2], K[1, 1] * y * s + K[1, 2]], axis=1)


def ripple_offset(rig, cam_xy: np.ndarray) -> np.ndarray:
    """The documented ripple: Δx = A sin(2π(x' cos φ + y' sin φ)/Λ + ψ₁), Δy = A sin(2π(−x' sin φ +
    y' cos φ)/Λ + ψ₂), (x', y') the pre-ripple pixel offset from the principal point."""
    phi = math.radians(rig.ripple_angle_deg)
    xp = cam_xy[:, 0] - ((rig.camera_width - 1) / 2 + rig.cx_offset)
    yp = cam_xy[:, 1] - ((rig.camera_height - 1) / 2 + rig.cy_offset)
    k = 2 * math.pi / rig.ripple_period
    return rig.ripple * np.stack([np.sin(k * (xp * math.cos(phi) + yp * math.sin(phi)) + rig.ripple_phase1),
                                  np.sin(k * (-xp * math.sin(phi) + yp * math.cos(phi)) + rig.ripple_phase2)],
                                 axis=1)


def _panel_sample(rig, n: int = 4000, seed: int = 0) -> np.ndarray:
    """Random panel points, non-integer, plus the four corner pixel centres (largest distortion)."""
    rng = np.random.default_rng(seed)
    w, h = rig.panel_width, rig.panel_height
    p = np.stack([rng.uniform(-0.5, w - 0.5, n), rng.uniform(-0.5, h - 0.5, n)], axis=1)
    return np.concatenate([p, [[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]]])


@pytest.mark.parametrize("name", ["ideal", "paper", "barrel", "mustache"])
def test_pinhole_presets_equal_cv2_project_points(name):
    rig = dataclasses.replace(preset_rig(name), ripple=0.0)
    p = _panel_sample(rig)
    err = np.abs(rig(p) - opencv_pinhole(rig, p)).max()
    assert err < TOL_PX, (name, err)


def test_mustache_ripple_is_the_documented_sinusoid_on_top_of_opencv():
    rig = preset_rig("mustache")
    assert rig.ripple == 0.3
    p = _panel_sample(rig)
    q0 = opencv_pinhole(rig, p)
    d = rig(p) - q0
    assert np.abs(d - ripple_offset(rig, q0)).max() < TOL_PX
    # and it is really there: up to its amplitude on each axis
    assert 0.29 < np.abs(d[:, 0]).max() <= 0.3 + 1e-9 and 0.29 < np.abs(d[:, 1]).max() <= 0.3 + 1e-9


def test_fisheye_preset_equals_cv2_fisheye_and_the_closed_form():
    rig = preset_rig("fisheye")
    assert rig.projection == "equidistant" and rig.k1 == rig.k2 == rig.p1 == rig.p2 == 0
    p = _panel_sample(rig)
    q = rig(p)
    assert np.abs(q - opencv_fisheye(rig, p)).max() < TOL_PX
    assert np.abs(q - equidistant_closed_form(rig, p)).max() < TOL_PX
    # not a pinhole: the equidistant projection pulls the left/right edges in by ~240 px
    assert np.abs(q - opencv_pinhole(dataclasses.replace(rig, projection="pinhole"), p)).max() > 200


@settings(max_examples=40, deadline=None)
@given(k1=st.floats(-0.6, 0.3), k2=st.floats(-0.5, 3.0), k3=st.floats(-1.0, 1.0),
       p1=st.floats(-5e-4, 5e-4), p2=st.floats(-5e-4, 5e-4), rot=st.floats(-180, 180),
       tilt=st.floats(-20, 20), axis=st.floats(0, 180), sx=st.floats(-200, 200), sy=st.floats(-200, 200),
       ox=st.floats(-30, 30), oy=st.floats(-30, 30))
def test_any_pinhole_rig_equals_cv2_project_points(k1, k2, k3, p1, p2, rot, tilt, axis, sx, sy, ox, oy):
    rig = preset_rig("ideal", scale=0.25, k1=k1, k2=k2, k3=k3, p1=p1, p2=p2, rotation_deg=rot,
                     tilt_deg=tilt, tilt_axis_deg=axis, shift_x=sx, shift_y=sy, cx_offset=ox,
                     cy_offset=oy)
    p = _panel_sample(rig, n=200, seed=1)
    q = rig(p)
    ref = opencv_pinhole(rig, p)
    # relative to the image scale: strong k2/k3 can throw corner points far out of the frame
    assert np.abs(q - ref).max() <= TOL_PX * max(1.0, np.abs(ref).max() / 1000)


@pytest.mark.parametrize("name", ["paper", "mustache", "fisheye"])
def test_full_size_truth_map_equals_opencv_and_the_rig(name):
    rig = preset_rig(name)
    mx, my = rig.truth_map()
    assert mx.shape == (2160, 3840) and mx.dtype == np.float64
    rng = np.random.default_rng(4)
    r, c = rng.integers(0, 2160, 3000), rng.integers(0, 3840, 3000)
    p = np.stack([c, r], axis=1).astype(np.float64)  # (x, y) = (column, row): pixel centres
    got = np.stack([mx[r, c], my[r, c]], axis=1)
    assert np.abs(got - rig(p)).max() < 1e-9
    ref = opencv_fisheye(rig, p) if rig.projection == "equidistant" else opencv_pinhole(rig, p)
    if rig.ripple:
        ref = ref + ripple_offset(rig, ref)
    assert np.abs(got - ref).max() < TOL_PX


def test_rotation_sign_is_the_documented_one():
    """rotation_deg > 0 turns panel x towards camera y (clockwise on screen)."""
    a = preset_rig("ideal", rotation_deg=0.0, tilt_deg=0.0)
    b = preset_rig("ideal", rotation_deg=2.0, tilt_deg=0.0)
    right_edge = np.array([[3839.0, 1079.5]])
    assert (b(right_edge) - a(right_edge))[0, 1] > 50  # 1920 panel px x 1.25 x sin 2° ≈ 84 camera px
