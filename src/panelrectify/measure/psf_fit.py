"""Estimating a :class:`~.psf.PixelPSF` from sparse frames (the effective PSF of Anderson & King):
fluxes and footprint refined in turn, the footprint's core binned from the data and its tail a
fitted pixel-integrated Gaussian.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from . import _kernels as K
from .footprint import PanelGeometry, footprints, panel_geometry
from .inputs import check_frames, check_noise
from .noise import NoiseModel
from .psf import PixelPSF
from .solve import bands, lit_pixels, solve_frame

__all__ = ["SOURCES_PER_NODE", "estimate_pixel_psf", "psf_from_sparse"]

#: the PSF's field grid is shrunk until each node has at least this many sampled sources
SOURCES_PER_NODE = 10000


def estimate_pixel_psf(calib: Any, frames: Any, S: int, noise: NoiseModel, *,
                       grid: tuple[int, int] = (6, 9), oversample: int = 8, radius: int = 4,
                       iterations: int = 3, n_frames: int = 2, sigma0: float = 0.9) -> PixelPSF:
    """Estimate the footprint of one panel pixel from sparse frames (the ePSF of Anderson & King).

    Parameters
    ----------
    calib : Calibration
        The map (``calib.compact_map()``) of the rig that took the frames.
    frames : sequence of S² (H_cam, W_cam) ndarray of float32
        Dark-subtracted, flat-divided sparse frames in ``sparse.json`` order.
    S : int
        Sparse step (>= 2).
    noise : NoiseModel
    grid : (int, int)
        Field nodes ``(gy, gx)`` at most; fewer where the frames hold fewer than 10 000 sampled
        pixels per node (small rigs).
    oversample, radius : int
        Table sampling (per camera px) and window half-width (camera px).
    iterations : int
        Flux ↔ footprint refinements.
    n_frames : int
        How many of the frames (spread over the phases) to sample the footprint from.
    sigma0 : float
        Width of the starting Gaussian, camera px (only a start; the tables replace it).

    Returns
    -------
    PixelPSF

    Notes
    -----
    Each iteration solves the fluxes of every lit pixel jointly (weighted least squares, see
    :func:`~.estimate.measure_sparse`) with the current footprint, then forms for each camera pixel
    of each lit pixel's window the sample ``(c − M)/f + F``: the data minus the model of all the
    *other* lit pixels, over the flux, at the pixel's offset from the mapped centre. Samples are
    averaged with weights ``f²/var`` into bins of ``1/oversample`` px at the field nodes around the
    source (bilinear field weights). Tables are renormalised when evaluated (each window sums to 1).

    References
    ----------
    J. Anderson & I. R. King (2000), PASP 112, 1360: "Toward high-precision astrometry with WFPC2.
    I. Deriving an accurate point-spread function" (the effective PSF); photutils ``EPSFBuilder``.
    """
    frames = check_frames(frames, S, calib)
    geo = panel_geometry(calib)
    return psf_from_sparse(geo, frames, S, noise, grid=grid, oversample=oversample, radius=radius,
                            iterations=iterations, n_frames=n_frames, sigma0=sigma0)


def psf_from_sparse(geo: PanelGeometry, frames: list[np.ndarray], S: int, noise: NoiseModel, *,
                     grid: tuple[int, int], oversample: int, radius: int, iterations: int,
                     n_frames: int, sigma0: float, sweeps: int = 1, band: int = 16,
                     every: int = 2, zero: Any = None) -> PixelPSF:
    """:func:`estimate_pixel_psf` on checked frames and the panel geometry; ``zero(k)``: the flat
    indices of frame ``k``'s camera pixels to leave out (stuck pixels' zones, clipped pixels), or None."""
    shape = geo.camera_shape
    flat = check_noise(noise, shape)
    gy, gx = (int(v) for v in grid)
    if gy < 1 or gx < 1:
        raise InvalidInputError(f"grid must be two ints >= 1 (gy, gx), got {grid!r}")
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
        raise InvalidInputError(f"n_frames must be an int >= 1, got {n_frames!r}")
    psf = PixelPSF.gaussian(sigma0, camera_shape=shape, radius=radius, oversample=oversample)
    idx = np.unique(np.linspace(0, S * S - 1, min(n_frames, S * S)).round().astype(int))
    lits = [bands(lit_pixels(geo, S, int(k) // S, int(k) % S, radius), band, every) for k in idx]
    n_acc = sum(int(lit.interior.sum()) for lit in lits)
    n_max = max(1, n_acc // SOURCES_PER_NODE)
    if gy * gx > n_max:  # fewer nodes where samples are few, keeping the grid's aspect
        gy2 = max(1, min(gy, int(math.sqrt(n_max * gy / gx))))
        gy, gx = gy2, max(1, min(gx, n_max // gy2))
    H, W = shape
    n = psf.n
    nx, ny = W / gx, H / gy
    hist: list[dict[str, Any]] = []
    nsamp = 0
    r_free = free_radius(geo, S, radius)
    dd = np.arange((2 * radius + 1) * oversample + 1) / oversample - (radius + 0.5)
    rr = np.hypot(dd[:, None], dd[None, :])
    damp = 0.5 * np.clip((rr - (r_free / 0.55 - r_free - 0.5)) / 0.5, 0.0, 1.0)
    work: dict[str, Any] = {}  # buffers reused from round to round (footprint.buffer)
    for it in range(int(iterations)):
        nch = 4
        num = np.zeros((nch, gy, gx, n, n))
        den = np.zeros((nch, gy, gx, n, n))
        for k, lit in zip(idx, lits):
            fp = footprints(lit.pos, psf, lit.row_ptr, work=work)
            sol = solve_frame(fp, frames[int(k)], noise, flat, iterations=sweeps, want_weights=True, work=work,
                              zero=None if zero is None else zero(int(k)))
            use = sol.use & (fp.inside >= 0.999) & lit.interior
            starts = np.linspace(0, fp.n, nch + 1).round().astype(np.int64)
            K.epsf_accumulate(fp.position[:, 0].copy(), fp.position[:, 1].copy(), fp.values,
                              fp.origin, np.nan_to_num(sol.flux), frames[int(k)], sol.model, sol.w,
                              use, nx, ny, gx, gy, radius, oversample, starts, num, den)
            nsamp = int(use.sum())
        N_ = num.sum(axis=0)
        D_ = den.sum(axis=0)
        glob = np.where(D_.sum((0, 1)) > 0, N_.sum((0, 1)) / np.maximum(D_.sum((0, 1)), 1e-300), 0.0)
        T_emp = np.where(D_ > 0, N_ / np.maximum(D_, 1e-300), glob[None, None])
        T, sig = core_and_tail(T_emp, oversample, radius, r_free)
        if it > 0 and psf.grid == (gy, gx):
            # damped in the band a neighbour's free core also covers (|d| > L − r_free): it
            # oscillates otherwise; the inner core is coupled to fixed tails only
            T = (1.0 - damp) * T + damp * psf.tables.astype(np.float64)
        T /= T.sum(axis=(2, 3), keepdims=True) / oversample**2
        hist.append({"iteration": it,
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


def free_radius(geo: PanelGeometry, S: int, R: int) -> float:
    """Radius (camera px) inside which the footprint is tabulated freely: 0.55 of the smallest
    camera distance between lit neighbours (beyond, a neighbour's core shares every sample)."""
    mx, my = geo.map_x, geo.map_y
    with np.errstate(invalid="ignore"):  # the distances at every 7th pixel each way only
        dx = np.hypot(mx[::7, S::7] - mx[::7, :-S:7], my[::7, S::7] - my[::7, :-S:7])
        dy = np.hypot(mx[S::7, ::7] - mx[:-S:7, ::7], my[S::7, ::7] - my[:-S:7, ::7])
    L = min(float(np.nanpercentile(dx, 1)), float(np.nanpercentile(dy, 1)))
    return float(min(R + 0.5, 0.55 * L))


def core_and_tail(T_emp: np.ndarray, O: int, R: int, r_free: float) -> tuple[np.ndarray, np.ndarray]:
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

