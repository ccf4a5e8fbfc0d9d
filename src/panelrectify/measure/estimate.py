"""The flux estimator: each panel pixel's light from sparse frames (:func:`measure_sparse`) or one
full-field frame (:func:`measure_full`), by weighted least squares over the calibrated footprints.

The model of a corrected frame is ``M = Σ_p f_p F_p`` (``F_p`` the footprint of panel pixel ``p``,
:mod:`.footprint`); the fluxes minimise ``Σ_q (c_q − M_q)² / var_q`` with ``var`` the noise model's
variance of the model itself (:class:`~.noise.NoiseModel`). Details: docs/psf.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from . import _kernels as K
from . import deconvolve as DC
from .footprint import PanelGeometry, footprints, panel_geometry
from .inputs import camera_shape, check_frame, check_frames, check_noise, check_psf
from .noise import NoiseModel
from .psf import PixelPSF
from .psf_fit import psf_from_sparse
from .solve import lit_pixels, solve_frame
from .refit import refit_candidates
from .stuck import MIN_CLIPPED_LIGHT, spoiled_light, spoilers

__all__ = ["FluxResult", "measure_sparse", "measure_full"]

#: a lit pixel whose window keeps less of its light inside the frame is solved but not reported
MIN_INSIDE = 0.9
#: an estimated PSF is cut to a 7×7 window where no phase loses more light than this
MAX_LIGHT_OUTSIDE = 5e-4


@dataclass
class FluxResult:
    """Per-panel-pixel flux and its 1-σ.

    Attributes
    ----------
    flux : (H_panel, W_panel) ndarray of float32
        Proportional to each panel pixel's emitted flux: its light summed over the camera, in DN of
        the corrected frames; NaN where not measurable (outside the map's support, out of view,
        window mostly outside the frame).
    sigma : (H_panel, W_panel) ndarray of float32
        1-σ of ``flux``, same units, NaN where ``flux`` is NaN.
    psf : PixelPSF
        The footprint model used.
    saturated : (H_panel, W_panel) ndarray of bool, optional
        Measured pixels whose footprint puts more than 1 % of its light on clipped camera pixels:
        their flux is a lower bound (None where no capture clips).
    stuck : Spoilers, optional
        The stuck pixels found in sparse frames and the neighbours masked for them
        (:class:`~.stuck.Spoilers`; ``masked`` ``(M, 2)`` panel (x, y)).
    refit : callable, optional
        Full field: ``refit(xy)`` gives ``(flux, sigma)`` of panel pixels ``(K, 2)`` (x, y) solved
        again without the smoothness that ties them to their neighbours (:mod:`.refit`).
    info : dict
        JSON-able: counts (``panel``, ``valid_map``, ``in_view``, ``measured``, ``outside_valid_map``),
        ``coverage`` (measured / in view), per-frame ``chi2_dof``, ``converged`` (largest relative
        flux change of the last re-weighting) and ``cg_iterations``, ``iterations``, ``timings_s``.
    """

    flux: np.ndarray
    sigma: np.ndarray
    psf: PixelPSF
    info: dict[str, Any] = field(default_factory=dict)
    saturated: np.ndarray | None = None
    stuck: Any = None
    refit: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None


# --------------------------------------------------------------------------------- checks


# --------------------------------------------------------------------------------- sparse mode


def measure_sparse(calib: Any, frames: Any, S: int, noise: NoiseModel, *,
                   psf: PixelPSF | None = None, iterations: int = 1,
                   subpixel: dict[str, np.ndarray] | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   registration: Any = None, clipped: Any = None, stuck: bool = True) -> FluxResult:
    """Flux of every panel pixel from S² sparse frames.

    A whole run on a simulated rig is in tests/test_measure_estimate.py (``_set``); the
    command-line front end is ``panelrectify measure`` (docs/measure.md).

    Parameters
    ----------
    calib : Calibration
        Calibration of the camera and panel (its compact map gives each pixel's position).
    frames : sequence of S² (H_cam, W_cam) ndarray of float
        Dark-subtracted, flat-divided frames in ``sparse.json`` order: ``frames[DY*S + DX]`` lights
        the panel pixels with ``x % S == DX`` and ``y % S == DY``. Never modified.
    S : int
        Sparse step (>= 2; the footprints barely overlap from 3 on).
    noise : NoiseModel
        Gain, read noise and the flat the frames were divided by.
    psf : PixelPSF, optional
        Footprint model; None: estimated from the frames (:func:`~.psf_fit.estimate_pixel_psf` with
        ``n_frames=1``: half as costly as its default 2, as accurate on a Gaussian-like PSF; pass
        one estimated from 2 frames for a strongly field-dependent PSF), and cut to a 7×7 window
        where that loses at most 0.05 % of any pixel's light (``psf.info["light_outside"]``).
    iterations : int
        Solves after the first (unweighted) one, each re-weighted with the model's variance (at
        most; they stop when one leaves the solution within the tolerance). Measured: a second and
        third change no flux by more than the tolerance, on the paper lens and on fisheye-wide.
    subpixel : dict, optional
        One colour's sub-pixels (:meth:`~panelrectify.layout.Layout.geometry`): each footprint
        at its sub-pixel's position, NaN where the pixel has none of that colour.
    progress : callable, optional
        Called as ``progress(done, total)`` after each step: the PSF's estimate (when estimated),
        then each of the S² frames.
    registration : Registration, optional
        Where each frame's pixels are relative to the map (:func:`~.register.register_frames`):
        the PSF's estimate and every frame's footprints use the registered positions.
    clipped : sequence of S² int arrays, optional
        Each frame's clipped camera pixels (flat indices): kept in the fit (a pixel on them gets a
        flux that is a lower bound, flagged in ``saturated``), left out of the PSF's estimate.
    stuck : bool
        Find pixels stuck on (lit in every frame, :func:`~.stuck.find_stuck`): their light is left
        out of the other frames' fits, the neighbours it spoils are NaN (``FluxResult.stuck``).

    Returns
    -------
    FluxResult

    Raises
    ------
    InvalidInputError
        Wrong number of frames, frames of another shape, NaN pixels, wrong types.
    """
    t0 = time.perf_counter()
    frames = check_frames(frames, S, calib)
    S = int(S)
    shape = camera_shape(calib)
    flat = check_noise(noise, shape)
    if psf is not None:
        psf = check_psf(psf, shape)
    timings: dict[str, float] = {}
    geo = panel_geometry(calib, subpixel)
    if registration is not None:
        geo = dataclasses.replace(geo, frame_warp=registration.warp,
                                  common_warp=registration.mean_warp_maps)
    timings["geometry"] = time.perf_counter() - t0
    t = time.perf_counter()
    spoil = spoilers(frames, S, geo, clipped, detect=stuck)
    timings["stuck"] = time.perf_counter() - t
    if psf is None:
        t = time.perf_counter()
        psf = psf_from_sparse(geo, frames, S, noise, grid=(6, 9), oversample=8, radius=4,
                               iterations=3, n_frames=1, sigma0=0.9, zero=spoil.psf_zero if spoil else None)
        if psf.light_outside(3) < MAX_LIGHT_OUTSIDE:  # a 7×7 window holds it: 40 % less work
            psf = psf.cropped(3)
        timings["psf"] = time.perf_counter() - t
    steps = S * S + ("psf" in timings)
    tick = progress or (lambda done, total: None)
    tick(steps - S * S, steps)
    hp, wp = geo.panel_shape
    flux = np.full((hp, wp), np.nan, np.float32)
    sigma = np.full((hp, wp), np.nan, np.float32)
    chi2, change, cg = [], [], []
    saturated = np.zeros((hp, wp), bool) if spoil else None
    zone_img = spoil.image(spoil.zones) if spoil else None
    t = time.perf_counter()
    work: dict[str, Any] = {}  # the frames' buffers, reused (footprint.buffer)
    for k in range(S * S):
        lit = lit_pixels(geo, S, k // S, k % S, psf.radius)
        fp = footprints(lit.pos, psf, lit.row_ptr, work=work)
        sol = solve_frame(fp, frames[k], noise, flat, iterations=iterations,
                          zero=spoil.zero_weights(k) if spoil else None, work=work)
        good = sol.use & (fp.inside >= MIN_INSIDE) & lit.in_view & np.isfinite(sol.flux) & (sol.diag > 0)
        if spoil:
            good &= ~spoil.mask_frame(k, lit.xs, lit.ys, spoiled_light(fp, zone_img))
            cl = spoil.clipped_light(fp, k)
            if cl is not None:
                s_ = good & (cl > MIN_CLIPPED_LIGHT)
                saturated[lit.ys[s_], lit.xs[s_]] = True
        flux[lit.ys[good], lit.xs[good]] = sol.flux[good]
        sigma[lit.ys[good], lit.xs[good]] = 1.0 / np.sqrt(sol.diag[good])
        chi2.append(round(sol.chi2_dof, 4))
        change.append(float(f"{sol.change:.3g}"))
        cg.append(sol.cg_iterations)
        tick(steps - S * S + k + 1, steps)
    timings["solve"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    info = _counts(geo, flux)
    info.update({"mode": "sparse", "S": S, "iterations": int(iterations), "chi2_dof": chi2,
                 "converged": change, "cg_iterations": cg,
                 "timings_s": {k: round(v, 3) for k, v in timings.items()}})
    return FluxResult(flux, sigma, psf, info, saturated=saturated if spoil else None, stuck=spoil)


def _counts(geo: PanelGeometry, flux: np.ndarray) -> dict[str, Any]:
    n_view = int(geo.in_view.sum())
    n_meas = int(np.isfinite(flux).sum())
    return {
        "panel": int(flux.size),
        "valid_map": int(geo.valid.sum()),
        "outside_valid_map": int(flux.size - geo.valid.sum()),
        "in_view": n_view,
        "measured": n_meas,
        "coverage": round(n_meas / n_view, 6) if n_view else 0.0,
    }


def measure_full(calib: Any, frame: Any, noise: NoiseModel, *, psf: PixelPSF | None = None,
                 regularization: float = 0.05, iterations: int = 40, tol: float = 5e-4,
                 stripe: int = 256, overlap: int = 8, seed: int = 0,
                 subpixel: dict[str, np.ndarray] | None = None,
                 progress: Callable[[int, int], None] | None = None) -> FluxResult:
    """Flux of every panel pixel from one full-field frame: a regularised deconvolution.

    Parameters
    ----------
    calib : Calibration
    frame : (H_cam, W_cam) ndarray of float
        One dark-subtracted, flat-divided full-field capture. Never modified.
    noise : NoiseModel
    psf : PixelPSF, optional
        The footprint model, best the one :func:`measure_sparse` estimated on the same rig (a
        full field holds no isolated pixel to estimate it from). None: a pixel-integrated Gaussian
        of 0.8 camera px, a generic guess (stated in ``info``).
    regularization : float
        ``λ`` of the smoothness term ``λ Σ (f_p − f_q)²`` over 4-neighbour panel pixels, relative
        to the median Fisher information of one pixel's flux. It damps the frequencies the
        footprints do not pass (near the panel's Nyquist frequency) and leaves the mean alone.
    iterations, tol : int, float
        Conjugate-gradient limit and relative-residual target, per stripe: from the smooth start
        with the neighbour preconditioner (Notes) 5e-4 takes 3 iterations on the paper lens and
        4–5 on ``fisheye-wide``, within 0.09–0.2 % RMS per pixel and 0.005–0.011 % at low
        frequency of the converged solution (tests/measure/test_deconvolve.py, and
        ``fisheye-wide`` at full size).
    stripe, overlap : int
        Panel rows solved together, and the extra rows solved on each side and discarded.
    seed : int
        Seed of the one noise-only solve that calibrates ``sigma`` (see Notes).
    progress : callable, optional
        Called as ``progress(done, total)`` after each stripe.

    Notes
    -----
    Minimises ``Σ_q w_q (c_q − Σ_p f_p F_p(q))² + λ' Σ_(p,q) (f_p − f_q)²`` by conjugate
    gradients (:mod:`.deconvolve`: numba splat and gather), ``w`` from the variance of the
    3×3-smoothed frame, from ``f₀ = Fᵀ W c / Fᵀ W F 1`` (right wherever the panel is smooth),
    preconditioned by ``D (I − c N) D`` (``D²`` the inverse diagonal, ``N`` the four panel
    neighbours' sum). A PSF whose light beyond the 7×7 window is under ``MAX_LIGHT_OUTSIDE`` (the
    generic one: 1.8e-4) is cut to it, as in :func:`measure_sparse`. The deconvolution's error is
    larger than ``1/sqrt(diag)``: ``sigma`` is that scaled by the RMS ratio measured on
    ``SIGMA_ROWS`` panel rows solved for pure simulated noise of the same variance
    (``info['sigma_inflation']``).
    """
    import cv2

    t0 = time.perf_counter()
    shape = camera_shape(calib)
    frame = check_frame(frame, None, shape)
    flat = check_noise(noise, shape)
    guessed = psf is None
    psf = PixelPSF.gaussian(0.8, camera_shape=shape) if psf is None else check_psf(psf, shape)
    for name, v, lo in (("regularization", regularization, 0.0), ("tol", tol, 0.0)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
            raise InvalidInputError(f"{name} must be a number >= {lo:g}, got {v!r}")
    if psf.radius > 3 and psf.light_outside(3) < MAX_LIGHT_OUTSIDE:  # a 7×7 window holds it
        psf = psf.cropped(3)
    timings: dict[str, float] = {}
    geo = panel_geometry(calib, subpixel)
    H, W = shape
    hp, wp = geo.panel_shape
    R = psf.radius
    gain, read2 = float(noise.gain), float(noise.read_dn) ** 2
    w = np.empty(shape, np.float32)
    smooth = cv2.blur(np.ascontiguousarray(frame, np.float32), (3, 3), borderType=cv2.BORDER_REFLECT)
    K.weights(smooth, flat, gain, read2, w)
    mx, my = geo.map_x, geo.map_y
    with np.errstate(invalid="ignore"):
        reach = geo.valid & (mx > -R - 0.5) & (mx < W + R - 0.5) & (my > -R - 0.5) & (my < H + R - 0.5)
    tick = progress or (lambda done, total: None)
    timings["setup"] = time.perf_counter() - t0
    buf = DC.Buffers(psf)
    flux, diag_all, lam_abs, its, resids, t_fp, t_cg = _solve_stripes(
        geo, reach, buf, w, frame, float(regularization), iterations, tol, stripe, overlap, tick)
    timings["footprints"], timings["solve"] = t_fp, t_cg
    t = time.perf_counter()
    inflation, sigma_its = _sigma_inflation(geo, mx, my, reach, buf, frame, w, noise, flat,
                                            lam_abs or 0.0, iterations, tol, overlap, seed)
    timings["sigma"] = time.perf_counter() - t
    infl = inflation if inflation is not None else 1.0
    ok = np.isfinite(flux)
    sigma = np.full((hp, wp), np.nan, np.float32)
    sigma[ok] = (infl / np.sqrt(diag_all[ok])).astype(np.float32)
    info = _counts(geo, flux)

    flux64: list[np.ndarray] = []

    def refit(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # measure/refit.py
        if not flux64:
            flux64.append(flux.astype(np.float64))
        return refit_candidates(frame, w, mx, my, reach, psf, flux64[0], xy, float(lam_abs or 0.0))

    timings["total"] = time.perf_counter() - t0
    info.update({
        "mode": "full",
        "regularization": float(regularization),
        "cg_iterations": its,
        "cg_residual": resids,
        "sigma_inflation": round(infl, 4),
        "sigma_cg_iterations": sigma_its,
        "psf_guessed": guessed,
        "psf_radius": int(R),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    })
    return FluxResult(flux, sigma, psf, info, refit=refit)


def _solve_stripes(geo: PanelGeometry, reach: np.ndarray, buf: DC.Buffers, w: np.ndarray,
                   frame: np.ndarray, regularization: float, iterations: int, tol: float, stripe: int,
                   overlap: int, tick: Callable[[int, int], None]) -> tuple[Any, ...]:
    """The full field's solve, stripe by stripe: ``(flux, diag, λ, iterations, residuals,
    footprint seconds, solve seconds)``, ``flux`` and ``diag`` per panel pixel (NaN where not
    measured), ``λ`` the absolute smoothness weight (``regularization`` × the median Fisher
    information of the first stripe with pixels in view; None where none has)."""
    hp, wp = geo.panel_shape
    mx, my = geo.map_x, geo.map_y
    flux = np.full((hp, wp), np.nan, np.float32)
    diag_all = np.full((hp, wp), np.nan)
    its, resids = [], []
    lam_abs = None
    starts = list(range(0, hp, stripe))
    t_fp = t_cg = 0.0
    for n_done, r0 in enumerate(starts, 1):
        r1 = min(r0 + stripe, hp)
        t = time.perf_counter()
        st = DC.stripe(mx, my, reach, max(r0 - overlap, 0), min(r1 + overlap, hp), buf)
        t_fp += time.perf_counter() - t
        t = time.perf_counter()
        w_s, c_s = w[st.y_lo:st.y_hi], frame[st.y_lo:st.y_hi]
        system = DC.normal_rhs(st, w_s, c_s)
        d0 = system[2]
        if lam_abs is None and (d0 > 0).any():  # λ relative to a pixel's Fisher information
            lam_abs = regularization * float(np.median(d0[d0 > 0]))  # (the first stripe in view)
        x, diag, it, res = DC.solve_stripe(st, w_s, c_s, lam_abs or 0.0, iterations, tol, system=system)
        t_cg += time.perf_counter() - t
        its.append(it)
        resids.append(float(f"{res:.3g}"))
        ys = st.jj + st.a0
        keep = (ys >= r0) & (ys < r1) & (st.inside >= MIN_INSIDE) & geo.in_view[ys, st.ii] & (diag > 0)
        flux[ys[keep], st.ii[keep]] = x[keep]
        diag_all[ys[keep], st.ii[keep]] = diag[keep]
        tick(n_done, len(starts))
    return flux, diag_all, lam_abs, its, resids, t_fp, t_cg


#: panel rows of the noise-only solve that calibrates the full field's σ (plus the overlap)
SIGMA_ROWS = 24


def _sigma_inflation(geo: PanelGeometry, mx: np.ndarray, my: np.ndarray, reach: np.ndarray,
                     buf: DC.Buffers, frame: np.ndarray, w: np.ndarray, noise: NoiseModel,
                     flat: np.ndarray, lam: float, iterations: int, tol: float, overlap: int,
                     seed: int) -> tuple[float | None, int]:
    """The deconvolution's error over ``1/sqrt(diag)``: the RMS of ``x sqrt(diag)`` of the same
    solve of pure simulated noise of the model's variance, on ``SIGMA_ROWS`` panel rows in the
    middle of the panel (None where fewer than 100 pixels are there), and the iterations."""
    hp = geo.panel_shape[0]
    m0 = max(hp // 2 - SIGMA_ROWS // 2, 0)
    m1 = min(m0 + SIGMA_ROWS, hp)
    st = DC.stripe(mx, my, reach, max(m0 - overlap, 0), min(m1 + overlap, hp), buf)
    if st.n == 0:
        return None, 0
    f_s = np.maximum(frame[st.y_lo:st.y_hi], 0)
    fl = flat[st.y_lo:st.y_hi]
    gain, read2 = float(noise.gain), float(noise.read_dn) ** 2
    var = (gain * f_s * fl + read2) / fl ** 2 if noise.flat is not None else gain * f_s + read2
    nz = (np.random.default_rng(seed).standard_normal(f_s.shape) * np.sqrt(var)).astype(np.float32)
    xn, diag, its, _ = DC.solve_stripe(st, w[st.y_lo:st.y_hi], nz, lam, iterations, tol, smooth_start=False)
    ys = st.jj + st.a0
    k2 = (ys >= m0 + overlap) & (ys < m1 - overlap) & (st.inside >= MIN_INSIDE) & geo.in_view[ys, st.ii] & (diag > 0)
    return (float(np.sqrt(np.mean(xn[k2] ** 2 * diag[k2]))) if k2.sum() > 100 else None), its
