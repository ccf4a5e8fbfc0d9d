"""The dot centres' illumination-gradient bias: how far the centre estimator moves a dot per unit
log-gradient of the light across it (its response tensor, :func:`gradient_response`), the
irradiance gradient at each dot from the dots' fluxes (:func:`flux_gradient`), and the bias of
each dot that the calibration subtracts (:func:`gradient_bias`). Used by
:func:`~panelrectify.calibrate.uncertainty.measure_systematics`; measured figures:
``docs/uncertainty.md``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ..pattern import DotGridSpec

__all__ = ["RAMP_AMPLITUDE", "BETA_NEIGHBOURS", "ramp", "gradient_response", "gradient_bias",
           "flux_gradient", "log_flux_gradient_panel", "log_area_gradient_panel",
           "panel_to_camera_gradient", "local_median"]

#: relative amplitude of each synthetic illumination ramp (0.2: the capture is scaled by 0.8 at
#: one edge of the frame and 1.2 at the other); the response is linear in it (measured between
#: 0.2 and 0.4: the median response changes by < 1e-4 relative, each dot's by < 0.1 % at p99)
RAMP_AMPLITUDE = 0.2
#: the gradient response of each dot is the median over its (2 n + 1)² grid neighbours
BETA_NEIGHBOURS = 2


def ramp(shape: tuple[int, int], axis: int, xy: np.ndarray | None = None,
         amplitude: float = RAMP_AMPLITUDE, dtype: Any = np.float64
         ) -> tuple[np.ndarray, np.ndarray | None]:
    """The synthetic illumination ``f = 1 + a u`` along camera ``axis`` (0: x, 1: y; u in -1..1
    across the frame), as ``dtype`` ``(H, W)``, and at camera points ``xy`` (..., 2) its
    log-gradient along that axis, ``∂ ln f`` per camera px (..., float64)."""
    h, w = shape
    c = ((w - 1) / 2.0, (h - 1) / 2.0)[axis]
    lin = ((amplitude / c) * (np.arange((w, h)[axis]) - c)).astype(dtype)
    f = dtype(1.0) + (lin[None, :] if axis == 0 else lin[:, None])
    f = np.broadcast_to(f, (h, w))
    if xy is None:
        return f, None
    return f, (amplitude / c) / (1.0 + amplitude * (xy[..., axis] - c) / c)


def gradient_response(image: np.ndarray, measure: Callable[[np.ndarray], np.ndarray],
                      camera_xy: np.ndarray, *, amplitude: float = RAMP_AMPLITUDE) -> np.ndarray:
    """B: how far the centre estimator moves a dot per unit illumination log-gradient, a 2 × 2
    tensor per dot, px² (``shift = B ∇ln V``).

    The capture above its background (its median) is multiplied by a known ramp along x, then
    along y (:func:`ramp`), and its dots measured again by ``measure`` (the same estimator in the
    same windows: :func:`~panelrectify.detection.remeasure`); each dot's shift over the ramp's
    log-gradient is one column of its B. The noise is the same in all three images, so the shifts
    are measured almost without noise. A first moment's B is the second moment of the dot's image
    about its centre: an image that is not round (a coma tail along the radius, a dot compressed
    at a fisheye's edge) has ``B_xy ≠ 0``, and the bias of a gradient along x is partly along y.

    Parameters
    ----------
    image : (H, W) ndarray
        The capture.
    measure : callable
        ``image -> (rows, cols, 2) camera (x, y)``: the dots measured in another image as they
        were measured in this one, NaN where not found.
    camera_xy : (rows, cols, 2) ndarray of float64
        The dots as measured in ``image`` ((x, y), not numpy axis order), NaN where not found.

    Returns
    -------
    (rows, cols, 2, 2) ndarray of float64
        ``B[..., i, j]``: the shift along axis i per unit log-gradient along axis j (x = 0,
        y = 1); NaN where a dot was not found in all three images.
    """
    img = np.asarray(image)
    bg = np.float32(np.median(img[::4, ::4]))
    B = np.full(camera_xy.shape[:-1] + (2, 2), np.nan)
    for axis in (0, 1):
        f, g = ramp(img.shape[:2], axis, camera_xy, amplitude, np.float32)
        pert = img.astype(np.float32)  # bg + (img - bg) f, in place in float32
        pert -= bg
        pert *= f
        pert += bg
        B[..., :, axis] = (np.asarray(measure(pert), dtype=np.float64) - camera_xy) / g[..., None]
    return B


def flux_gradient(spec: DotGridSpec, flux: np.ndarray, use: np.ndarray,
                  jacobian: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``∇ ln(flux)`` at every dot, per camera px ``(rows, cols, 2)``, from a smooth fit to the
    dots' log-fluxes on the grid (the fiducials, brighter by design, left out).

    The log-flux is smoothed by the grid smoother (order 3, strength by cross-validation), its
    gradient taken in panel coordinates (:func:`log_flux_gradient_panel`) and carried to camera
    coordinates by ``J⁻ᵀ``, ``J`` the map's Jacobian d camera / d panel (``jacobian(panel_xy) ->
    (N, 2, 2)``).
    """
    return panel_to_camera_gradient(spec, log_flux_gradient_panel(spec, flux, use), jacobian)


def log_flux_gradient_panel(spec: DotGridSpec, flux: np.ndarray, use: np.ndarray) -> np.ndarray:
    """``∇ ln(flux)`` at every dot per panel px ``(N, 2)`` (dots row-major): the part of
    :func:`flux_gradient` that needs no map."""
    from ..mapping import grid as _grid
    from ..mapping.smoother import choose_smoothing, grid_smoother

    ok = use & np.isfinite(flux) & (flux > 0) & ~spec.fiducial_mask()
    lf = np.where(ok, np.log(np.where(ok, flux, 1.0)), 0.0)[:, :, None]
    w = ok.astype(np.float64)
    sm = grid_smoother(spec.rows, spec.cols, spec.pitch_x, spec.pitch_y, 3)
    lams = 10.0 ** np.arange(-2.0, 12.01, 0.5)
    fill = np.where(ok[:, :, None], lf, float(lf[ok].mean()))
    for _ in range(2):  # impute the missing dots, then choose again (as the map's smoother does)
        _, lam, _ = choose_smoothing({3: sm}, fill, w, lams)
        Z = sm.solve_weighted(lf, w, lam)
        fill = np.where(ok[:, :, None], lf, Z)
    x0, y0, _, _ = spec.grid_bounds()
    xs = x0 + spec.pitch_x * np.arange(spec.cols)
    ys = y0 + spec.pitch_y * np.arange(spec.rows)
    gs = _grid.GridSpline(xs, ys, Z)
    p = spec.dot_centers()
    e = 0.25 * min(spec.pitch_x, spec.pitch_y)
    return np.stack([(gs.points(p + [e, 0.0]) - gs.points(p - [e, 0.0]))[:, 0],
                     (gs.points(p + [0.0, e]) - gs.points(p - [0.0, e]))[:, 0]], axis=1) / (2 * e)


def log_area_gradient_panel(spec: DotGridSpec, model: Any) -> np.ndarray:
    """``∇ ln|det J|`` at every dot per panel px ``(N, 2)`` (dots row-major), ``J`` the map's
    Jacobian: the part of the dots' log-flux gradient that is the size of their images, not light.

    A dot's flux in the camera is its luminance × the transmission × the area of its image
    (``|det J|`` per panel px²); only the first two make an irradiance gradient across the dot
    that moves its centre. Central differences at ±¼ pitch, the scale of
    :func:`log_flux_gradient_panel`.
    """
    p = spec.dot_centers()
    e = 0.25 * min(spec.pitch_x, spec.pitch_y)

    def la(q: np.ndarray) -> np.ndarray:
        return np.log(np.abs(np.linalg.det(model.jacobian(q))))

    return np.stack([la(p + [e, 0.0]) - la(p - [e, 0.0]),
                     la(p + [0.0, e]) - la(p - [0.0, e])], axis=1) / (2 * e)


def panel_to_camera_gradient(spec: DotGridSpec, gp: np.ndarray,
                             jacobian: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """A gradient per panel px at the dots ``(N, 2)`` as one per camera px ``(rows, cols, 2)``:
    ``J⁻ᵀ g``."""
    Jinv = np.linalg.inv(jacobian(spec.dot_centers()))
    gc = np.einsum("nji,nj->ni", Jinv, gp)  # J^-T g_panel
    return gc.reshape(spec.rows, spec.cols, 2)


def gradient_bias(spec: DotGridSpec, beta: np.ndarray, field: np.ndarray, model: Any,
                  found: np.ndarray) -> tuple[np.ndarray, dict[str, Any]] | None:
    """The illumination-gradient bias of each found dot, camera (x, y) px ``(rows, cols, 2)``
    (0 elsewhere), from the estimator's response tensors ``beta`` ``(rows, cols, 2, 2)``
    (:func:`gradient_response`) and the irradiance field ``field`` (per panel px at the dots,
    :func:`log_flux_gradient_panel`), with its summary; None where fewer than 20 dots were found
    in the perturbed captures."""
    rows, cols = spec.rows, spec.cols
    flat = beta.reshape(rows, cols, 4)
    fid = spec.fiducial_mask()
    bok = np.isfinite(flat).all(axis=2) & ~fid
    if bok.sum() < 20:
        return None
    b_med = np.median(flat[bok], axis=0)
    # the irradiance gradient: the flux gradient less that of the images' area
    g = panel_to_camera_gradient(spec, field, model.jacobian)
    fok = fid & np.isfinite(flat).all(axis=2)
    # the enlarged fiducial dots are measured with a wider estimator: their own B
    b_fid = np.median(flat[fok], axis=0) if fok.any() else b_med
    # B follows the dot's image: on a strongly compressed edge the dots are smaller and their B
    # several times less than at the centre, and not round, so each dot takes the median of its
    # neighbours' (measured almost without noise), the median of all where none has one
    b_loc = local_median(np.where(bok[:, :, None], flat, np.nan), BETA_NEIGHBOURS)
    b_dot = np.where(fid[:, :, None], b_fid[None, None, :],
                     np.where(np.isfinite(b_loc), b_loc, b_med[None, None, :]))
    corr = np.einsum("rcij,rcj->rci", b_dot.reshape(rows, cols, 2, 2), g)
    correction = np.where(found[:, :, None], corr, 0.0)
    diag = flat[bok][:, [0, 3]]
    p10, p90 = np.percentile(diag, [10, 90], axis=0)
    bxy = np.percentile(flat[bok][:, [1, 2]].mean(axis=1), [10, 90])
    return correction, {
        "beta_px2": b_med[[0, 3]].tolist(), "beta_p10_p90_px2": [p10.tolist(), p90.tolist()],
        "beta_xy_p10_p90_px2": bxy.tolist(),
        "beta_fiducial_px2": b_fid[[0, 3]].tolist(),
        "log_flux_gradient_rms_per_px": float(np.sqrt(np.mean(g[found] ** 2))),
        "correction_rms_px": float(np.sqrt(np.mean(correction[found] ** 2))),
        "correction_max_px": float(np.abs(correction[found]).max()),
    }


def local_median(values: np.ndarray, half: int) -> np.ndarray:
    """The median of each grid point's ``(2 half + 1)²`` neighbourhood, NaN ignored (NaN where
    the neighbourhood has no value, everywhere for ``half < 0``): ``(rows, cols, k)`` → the same."""
    rows, cols = values.shape[:2]
    if half < 0:
        return np.full(values.shape, np.nan)
    pad = np.pad(values, ((half, half), (half, half), (0, 0)), constant_values=np.nan)
    stack = np.stack([pad[dy:dy + rows, dx:dx + cols] for dy in range(2 * half + 1)
                      for dx in range(2 * half + 1)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN neighbourhoods
        return np.nanmedian(stack, axis=0)
