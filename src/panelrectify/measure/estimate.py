"""The flux estimator: each panel pixel's light from sparse frames (:func:`measure_sparse`) or one
full-field frame (:func:`measure_full`), by weighted least squares over the calibrated footprints.

The model of a corrected frame is ``M = Σ_p f_p F_p`` (``F_p`` the footprint of panel pixel ``p``,
:mod:`.footprint`); the fluxes minimise ``Σ_q (c_q − M_q)² / var_q`` with ``var`` the noise model's
variance of the model itself (:class:`~.noise.NoiseModel`). Details: docs/psf.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from . import _kernels as K
from .footprint import Footprints, PanelGeometry, footprints, panel_geometry
from .noise import NoiseModel
from .psf import PixelPSF

__all__ = ["FluxResult", "measure_sparse", "measure_full"]

#: a lit pixel whose window keeps less of its light inside the frame is solved but not reported
MIN_INSIDE = 0.9
#: ... and one keeping less than this is left out of the solve
MIN_SOLVE = 0.05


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
    info : dict
        JSON-able: counts (``panel``, ``valid_map``, ``in_view``, ``measured``, ``outside_valid_map``),
        ``coverage`` (measured / in view), per-frame ``chi2_dof`` and ``converged`` (largest relative
        flux change of the last sweep), ``iterations``, ``timings_s``.
    """

    flux: np.ndarray
    sigma: np.ndarray
    psf: PixelPSF
    info: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------------- checks


def _camera_shape(calib: Any) -> tuple[int, int]:
    if not hasattr(calib, "compact_map") or not hasattr(calib, "camera_shape"):
        raise InvalidInputError(
            f"calib must be a Calibration (Calibration.from_capture / Calibration.load), got "
            f"{type(calib).__name__}"
        )
    h, w = calib.camera_shape
    return int(h), int(w)


def _check_frame(fr: Any, i: int | None, shape: tuple[int, int]) -> np.ndarray:
    what = "frame" if i is None else f"frames[{i}]"
    if not isinstance(fr, np.ndarray) or fr.ndim != 2:
        raise InvalidInputError(
            f"{what} must be a 2-D (H_cam, W_cam) float array, got {type(fr).__name__} of shape "
            f"{getattr(fr, 'shape', '?')}"
        )
    if fr.shape != shape:
        raise InvalidInputError(
            f"{what} is {fr.shape[1]}x{fr.shape[0]} px (width x height) but the calibration's camera "
            f"is {shape[1]}x{shape[0]} px; use captures of the calibrated camera"
        )
    if fr.dtype.kind not in "fiu":
        raise InvalidInputError(f"{what} must hold numbers, got dtype {fr.dtype}")
    a = np.ascontiguousarray(fr, dtype=np.float32)
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).sum())
        raise InvalidInputError(f"{what} holds {bad} NaN or infinite pixels; correct the frame first")
    return a


def _check_S(S: Any) -> int:
    if isinstance(S, bool) or not isinstance(S, (int, np.integer)) or S < 2:
        raise InvalidInputError(f"S must be an int >= 2 (the sparse pattern's step), got {S!r}")
    return int(S)


def _check_frames(frames: Any, S: Any, calib: Any) -> list[np.ndarray]:
    S = _check_S(S)
    shape = _camera_shape(calib)
    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        frames = list(frames)
    if not isinstance(frames, (list, tuple)):
        raise InvalidInputError(
            f"frames must be a list of S² = {S * S} 2-D frames, got {type(frames).__name__}"
        )
    if len(frames) != S * S:
        raise InvalidInputError(
            f"sparse step S = {S} needs S² = {S * S} frames in sparse.json order, got {len(frames)}"
        )
    return [_check_frame(f, i, shape) for i, f in enumerate(frames)]


def _check_noise(noise: Any, shape: tuple[int, int]) -> np.ndarray:
    if not isinstance(noise, NoiseModel):
        raise InvalidInputError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    return noise.flat_or_ones(shape)


def _check_psf(psf: Any, shape: tuple[int, int]) -> PixelPSF:
    if not isinstance(psf, PixelPSF):
        raise InvalidInputError(f"psf must be a PixelPSF or None, got {type(psf).__name__}")
    if psf.camera_shape != shape:
        raise InvalidInputError(
            f"psf was estimated for a {psf.camera_shape[1]}x{psf.camera_shape[0]} px camera, the "
            f"frames are {shape[1]}x{shape[0]} px"
        )
    return psf


# --------------------------------------------------------------------------------- geometry


def _geometry(calib: Any) -> PanelGeometry:
    return panel_geometry(calib)


@dataclass
class _Lit:
    ys: np.ndarray
    xs: np.ndarray
    pos: np.ndarray
    row_ptr: np.ndarray
    in_view: np.ndarray


def _lit(geo: PanelGeometry, S: int, DY: int, DX: int, R: int) -> _Lit:
    """The lit panel pixels of frame (DY, DX) whose window can reach the frame, row by row."""
    H, W = geo.camera_shape
    mx = geo.map_x[DY::S, DX::S]
    my = geo.map_y[DY::S, DX::S]
    with np.errstate(invalid="ignore"):
        sel = geo.valid[DY::S, DX::S] & (mx > -R - 0.5) & (mx < W + R - 0.5) & (my > -R - 0.5) & (
            my < H + R - 0.5)
    jj, ii = np.nonzero(sel)
    counts = np.bincount(jj, minlength=sel.shape[0])
    row_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    ys = DY + S * jj
    xs = DX + S * ii
    pos = np.stack([mx[jj, ii], my[jj, ii]], axis=1)
    return _Lit(ys, xs, pos, row_ptr, geo.in_view[ys, xs])


# --------------------------------------------------------------------------------- the solve


@dataclass
class _Solution:
    flux: np.ndarray
    diag: np.ndarray
    model: np.ndarray
    w: np.ndarray
    use: np.ndarray
    chi2_dof: float
    change: float


def _solve(fp: Footprints, frame: np.ndarray, noise: NoiseModel, flat: np.ndarray, *,
           iterations: int) -> _Solution:
    """Weighted least squares of the fluxes of ``fp``'s sources in ``frame``: Jacobi sweeps, weights
    from the variance of the current model (the first sweep's from the data)."""
    H, W = frame.shape
    gain, read2 = float(noise.gain), float(noise.read_dn) ** 2
    w = np.empty((H, W), np.float32)
    K.weights(frame, flat, gain, read2, w)
    model = np.zeros((H, W), np.float32)
    use = fp.inside >= MIN_SOLVE
    flux = np.zeros(fp.n)
    new = np.empty(fp.n)
    diag = np.empty(fp.n)
    K.jacobi(fp.values, fp.origin, flux, frame, model, w, use, new, diag)
    change = math.inf
    for _ in range(iterations):
        flux, new = new, flux
        model.fill(0.0)
        fp.splat(flux, out=model)
        K.weights(model, flat, gain, read2, w)
        K.jacobi(fp.values, fp.origin, flux, frame, model, w, use, new, diag)
        ok = use & np.isfinite(new) & (np.abs(flux) > 0)
        change = float(np.max(np.abs(new[ok] - flux[ok]) / np.abs(flux[ok]))) if ok.any() else 0.0
    model.fill(0.0)
    fp.splat(new, out=model)
    cov = model > 0
    r = frame[cov] - model[cov]
    dof = max(int(cov.sum()) - int(use.sum()), 1)
    chi2 = float(np.dot(r.astype(np.float64) ** 2, w[cov].astype(np.float64)) / dof)
    return _Solution(new, diag, model, w, use, chi2, change)


# --------------------------------------------------------------------------------- the PSF


def _psf_from_sparse(geo: PanelGeometry, frames: list[np.ndarray], S: int, noise: NoiseModel, *,
                     grid: tuple[int, int], oversample: int, radius: int, iterations: int,
                     n_frames: int, sigma0: float, sweeps: int = 3) -> PixelPSF:
    shape = geo.camera_shape
    flat = _check_noise(noise, shape)
    gy, gx = (int(v) for v in grid)
    if gy < 1 or gx < 1:
        raise InvalidInputError(f"grid must be two ints >= 1 (gy, gx), got {grid!r}")
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
        raise InvalidInputError(f"n_frames must be an int >= 1, got {n_frames!r}")
    psf = PixelPSF.gaussian(sigma0, camera_shape=shape, radius=radius, oversample=oversample)
    idx = np.unique(np.linspace(0, S * S - 1, min(n_frames, S * S)).round().astype(int))
    lits = [_lit(geo, S, int(k) // S, int(k) % S, radius) for k in idx]
    H, W = shape
    n = psf.n
    nx, ny = W / gx, H / gy
    hist: list[dict[str, Any]] = []
    nsamp = 0
    r_free = _free_radius(geo, S, radius)
    for it in range(int(iterations)):
        nch = 4
        num = np.zeros((nch, gy, gx, n, n))
        den = np.zeros((nch, gy, gx, n, n))
        chi = []
        for k, lit in zip(idx, lits):
            fp = footprints(lit.pos, psf, lit.row_ptr)
            sol = _solve(fp, frames[int(k)], noise, flat, iterations=sweeps)
            chi.append(sol.chi2_dof)
            use = sol.use & (fp.inside >= 0.999)
            starts = np.linspace(0, fp.n, nch + 1).round().astype(np.int64)
            K.epsf_accumulate(fp.position[:, 0].copy(), fp.position[:, 1].copy(), fp.values,
                              fp.origin, np.nan_to_num(sol.flux), frames[int(k)], sol.model, sol.w,
                              use, nx, ny, gx, gy, radius, oversample, starts, num, den)
            nsamp = int(use.sum())
        N_ = num.sum(axis=0)
        D_ = den.sum(axis=0)
        glob = np.where(D_.sum((0, 1)) > 0, N_.sum((0, 1)) / np.maximum(D_.sum((0, 1)), 1e-300), 0.0)
        T_emp = np.where(D_ > 0, N_ / np.maximum(D_, 1e-300), glob[None, None])
        T, sig = _core_and_tail(T_emp, oversample, radius, r_free)
        if it > 0:  # damped: the band coupled to the neighbours' windows oscillates otherwise
            T = 0.5 * (T + psf.tables.astype(np.float64).reshape(T.shape) if psf.grid == (gy, gx)
                       else T)
        T /= T.sum(axis=(2, 3), keepdims=True) / oversample**2
        hist.append({"iteration": it, "chi2_dof": [round(c, 4) for c in chi],
                     "tail_sigma_px": [round(float(v), 4) for v in np.ravel(sig)]})
        psf = PixelPSF(T.astype(np.float32), oversample, radius, shape, {})
    mom = psf.moments(psf.node_xy().reshape(-1, 2))
    info = {
        "method": "epsf-sparse",
        "S": S,
        "frames_used": [int(k) for k in idx],
        "sources_per_frame": nsamp,
        "grid": [gy, gx],
        "sigma0": sigma0,
        "free_radius_px": round(r_free, 4),
        "iterations": hist,
        "node_centroid_px": np.round(mom[:, :2], 4).tolist(),
        "node_rms_width_px": np.round(np.sqrt(mom[:, [2, 4]]), 4).tolist(),
    }
    return PixelPSF(psf.tables, oversample, radius, shape, info)


def _free_radius(geo: PanelGeometry, S: int, R: int) -> float:
    """Radius (camera px) inside which the footprint is tabulated freely: 0.55 of the smallest
    camera distance between lit neighbours (beyond, a neighbour's core shares every sample)."""
    mx, my = geo.map_x, geo.map_y
    with np.errstate(invalid="ignore"):
        dx = np.hypot(mx[:, S:] - mx[:, :-S], my[:, S:] - my[:, :-S])
        dy = np.hypot(mx[S:, :] - mx[:-S, :], my[S:, :] - my[:-S, :])
    L = min(float(np.nanpercentile(dx[::7, ::7], 1)), float(np.nanpercentile(dy[::7, ::7], 1)))
    return float(min(R + 0.5, 0.55 * L))


def _core_and_tail(T_emp: np.ndarray, O: int, R: int, r_free: float) -> tuple[np.ndarray, np.ndarray]:
    """The tables: the binned samples inside ``r_free`` (tapered over ±0.5 px), outside it a
    pixel-integrated Gaussian fitted per node to the core (least squares over ``|d| <= r_free``)."""
    from scipy.special import ndtr

    n = T_emp.shape[-1]
    d = np.arange(n) / O - (R + 0.5)
    rr = np.hypot(d[:, None], d[None, :])
    mask = np.clip(r_free + 0.5 - rr, 0.0, 1.0)
    core = rr <= r_free
    sigmas = np.linspace(0.3, 3.0, 271)
    gy, gx = T_emp.shape[:2]
    out = np.empty_like(T_emp)
    sig = np.empty((gy, gx))
    G1 = ndtr((d[None, :] + 0.5) / sigmas[:, None]) - ndtr((d[None, :] - 0.5) / sigmas[:, None])
    Gc = np.einsum("si,sj->sij", G1, G1)[:, core]  # (ns, ncore)
    for j in range(gy):
        for i in range(gx):
            t = T_emp[j, i][core]
            A = (Gc @ t) / np.einsum("sk,sk->s", Gc, Gc)
            err = np.einsum("sk,sk->s", Gc, Gc) * A * A - 2 * A * (Gc @ t)
            k = int(np.argmin(err))
            sig[j, i] = sigmas[k]
            tail = A[k] * np.outer(G1[k], G1[k])
            out[j, i] = mask * T_emp[j, i] + (1.0 - mask) * tail
    return out, sig


# --------------------------------------------------------------------------------- sparse mode


def measure_sparse(calib: Any, frames: Any, S: int, noise: NoiseModel, *,
                   psf: PixelPSF | None = None, iterations: int = 4) -> FluxResult:
    """Flux of every panel pixel from S² sparse frames.

    >>> # see tests/test_measure_estimate.py for a full example on a simulated rig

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
        Footprint model; None: estimated from the frames (:func:`~.psf.estimate_pixel_psf`).
    iterations : int
        Jacobi sweeps after the first (each re-weights with the model's variance).

    Returns
    -------
    FluxResult

    Raises
    ------
    InvalidInputError
        Wrong number of frames, frames of another shape, NaN pixels, wrong types.
    """
    t0 = time.perf_counter()
    frames = _check_frames(frames, S, calib)
    S = int(S)
    shape = _camera_shape(calib)
    flat = _check_noise(noise, shape)
    if psf is not None:
        psf = _check_psf(psf, shape)
    timings: dict[str, float] = {}
    geo = _geometry(calib)
    timings["geometry"] = time.perf_counter() - t0
    if psf is None:
        t = time.perf_counter()
        psf = _psf_from_sparse(geo, frames, S, noise, grid=(4, 6), oversample=8, radius=4,
                               iterations=3, n_frames=2, sigma0=0.9)
        timings["psf"] = time.perf_counter() - t
    hp, wp = geo.panel_shape
    flux = np.full((hp, wp), np.nan, np.float32)
    sigma = np.full((hp, wp), np.nan, np.float32)
    chi2, change = [], []
    t = time.perf_counter()
    for k in range(S * S):
        lit = _lit(geo, S, k // S, k % S, psf.radius)
        fp = footprints(lit.pos, psf, lit.row_ptr)
        sol = _solve(fp, frames[k], noise, flat, iterations=iterations)
        good = sol.use & (fp.inside >= MIN_INSIDE) & lit.in_view & np.isfinite(sol.flux) & (sol.diag > 0)
        flux[lit.ys[good], lit.xs[good]] = sol.flux[good]
        sigma[lit.ys[good], lit.xs[good]] = 1.0 / np.sqrt(sol.diag[good])
        chi2.append(round(sol.chi2_dof, 4))
        change.append(float(f"{sol.change:.3g}"))
    timings["solve"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    info = _counts(geo, flux)
    info.update({"mode": "sparse", "S": S, "iterations": int(iterations), "chi2_dof": chi2,
                 "converged": change, "timings_s": {k: round(v, 3) for k, v in timings.items()}})
    return FluxResult(flux, sigma, psf, info)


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


def measure_full(calib: Any, frame: Any, noise: NoiseModel, *, psf: PixelPSF | None = None) -> FluxResult:
    """Flux of every panel pixel from one full-field frame (see module docs)."""
    raise NotImplementedError
