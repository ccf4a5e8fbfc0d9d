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
#: an estimated PSF is cut to a 7×7 window where no phase loses more light than this
MAX_LIGHT_OUTSIDE = 5e-4
#: the PSF's field grid is shrunk until each node has at least this many sampled sources
SOURCES_PER_NODE = 10000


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
        ``coverage`` (measured / in view), per-frame ``chi2_dof``, ``converged`` (largest relative
        flux change of the last re-weighting) and ``cg_iterations``, ``iterations``, ``timings_s``.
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


@dataclass
class _Lit:
    ys: np.ndarray
    xs: np.ndarray
    pos: np.ndarray
    row_ptr: np.ndarray
    in_view: np.ndarray
    interior: np.ndarray | None = None


def _bands(lit: _Lit, band: int, every: int) -> _Lit:
    """Every ``every``-th band of ``band`` lit rows (the PSF needs samples from the whole field,
    not from every row); ``interior`` marks the sources two or more rows inside their band, whose
    neighbours are all in the solve."""
    nrows = len(lit.row_ptr) - 1
    j = np.arange(nrows)
    keep_row = (j // band) % every == 0
    if every <= 1 or keep_row.sum() < 3 * band:
        return _Lit(lit.ys, lit.xs, lit.pos, lit.row_ptr, lit.in_view, np.ones(len(lit.ys), bool))
    inner_row = keep_row & (j % band >= 2) & (j % band < band - 2) & (j >= 2) & (j < nrows - 2)
    counts = np.diff(lit.row_ptr)
    row_of = np.repeat(j, counts)
    sel = keep_row[row_of]
    rp = np.concatenate([[0], np.cumsum(counts[keep_row])]).astype(np.int64)
    return _Lit(lit.ys[sel], lit.xs[sel], lit.pos[sel], rp, lit.in_view[sel], inner_row[row_of][sel])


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


def _pcg(apply_A: Any, b: np.ndarray, x: np.ndarray, P: np.ndarray, n_iter: int,
         tol: float, *, r: np.ndarray | None = None) -> tuple[np.ndarray, int, float]:
    """Preconditioned conjugate gradients for ``A x = b`` (``A`` symmetric positive definite,
    ``apply_A(v) -> A v``, ``P`` the inverse of its diagonal, 0 for unknowns held at ``x``), from
    ``x`` until the residual is ``tol`` of ``|b|``: ``(x, iterations, relative residual)``.
    ``r``: the residual ``b − A x`` when the caller has it (saves a matvec)."""
    x = x.copy()
    r = (b - apply_A(x)) if r is None else r.copy()
    r[P == 0] = 0.0
    z = P * r
    p = z.copy()
    rz = float(r @ z)
    bn = float(np.sqrt(b @ b)) or 1.0
    it = 0
    res = float(np.sqrt(r @ r)) / bn
    while it < n_iter and res > tol:
        Ap = apply_A(p)
        pAp = float(p @ Ap)
        if not pAp > 0:
            break
        alpha = rz / pAp
        x += alpha * p
        r -= alpha * Ap
        z = P * r
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
        it += 1
        res = float(np.sqrt(r @ r)) / bn
    return x, it, res


def _normal_operator(fp: Footprints, w: np.ndarray, shape: tuple[int, int]) -> Any:
    """``v -> Fᵀ W F v``: a splat into one reused image, then the weighted gather."""
    img = np.zeros(shape, np.float32)

    def A(v: np.ndarray) -> np.ndarray:
        img.fill(0.0)
        fp.splat(v, out=img)
        out = np.empty(fp.n)
        K.gather(fp.values, fp.origin, img, w, out)
        return out

    return A


@dataclass
class _Solution:
    flux: np.ndarray
    diag: np.ndarray
    model: np.ndarray
    w: np.ndarray | None
    use: np.ndarray
    chi2_dof: float
    change: float
    cg_iterations: int = 0


#: relative residual of the conjugate-gradient solves of a sparse frame (the unweighted first one
#: to START_TOL: it only starts the weighted one), and their limit
SOLVE_TOL = 1e-4
START_TOL = 1e-2
SOLVE_MAX_ITER = 200


def _solve(fp: Footprints, frame: np.ndarray, noise: NoiseModel, flat: np.ndarray, *,
           iterations: int, want_weights: bool = False) -> _Solution:
    """Weighted least squares of the fluxes of ``fp``'s sources in ``frame``, solved jointly by
    preconditioned conjugate gradients: first unweighted (weights from the noisy data would bias
    it low, phase by phase), then up to ``iterations`` times re-weighted with the variance of the
    current model (until a re-weighting leaves the solution within the tolerance). Where a wide
    lens compresses the field, lit neighbours sit 2 camera px apart and their footprints overlap:
    a solve that did not converge there (per-source sweeps) lost up to 13 % of their light, so
    each weighted solve runs to a relative residual of ``SOLVE_TOL`` (the unweighted start to
    ``START_TOL``)."""
    H, W = frame.shape
    gain, read2 = float(noise.gain), float(noise.read_dn) ** 2
    model = np.zeros((H, W), np.float32)
    use = fp.inside >= MIN_SOLVE
    w = np.empty((H, W), np.float32)
    K.weights(model, flat, 0.0, 1.0, w)  # flat²: unweighted in the raw frame's units
    flux = np.zeros(fp.n)
    change = math.inf
    its = 0
    b, ax, diag = np.empty(fp.n), np.empty(fp.n), np.empty(fp.n)
    for k in range(int(iterations) + 1):
        if k:  # the previous fluxes' model gives the new weights
            model.fill(0.0)
            fp.splat(flux, out=model)
            K.weights(model, flat, gain, read2, w)
        # b = Fᵀ W c, A x (from the model just splatted: no matvec of its own) and diag(A)
        K.gather_normal(fp.values, fp.origin, frame, model, w, b, ax, diag)
        P = np.where(use & (diag > 0), 1.0 / np.where(diag > 0, diag, 1.0), 0.0)
        b[P == 0] = 0.0
        # the unweighted solve only starts the weighted one: to START_TOL
        tol = SOLVE_TOL if (k or not iterations) else START_TOL
        new, it, _ = _pcg(_normal_operator(fp, w, (H, W)), b, flux, P, SOLVE_MAX_ITER, tol, r=b - ax)
        its += it
        ok = use & np.isfinite(new) & (np.abs(flux) > 0)
        change = (float(np.max(np.abs(new[ok] - flux[ok]) / np.abs(flux[ok])))
                  if (k and ok.any()) else math.inf)
        flux = new
        if k and it == 0:  # the new weights left the solution within the tolerance: converged
            break
    if want_weights or not iterations:  # the model of the final fluxes (else: of the last
        model.fill(0.0)                  # re-weighting's input, within its tolerance; χ² only)
        fp.splat(flux, out=model)
    s, cnt = K.chi2(frame, model, flat, gain, read2)
    chi2 = float(s) / max(cnt - int(use.sum()), 1)
    out_w = None
    if want_weights:
        out_w = np.empty((H, W), np.float32)
        K.weights(model, flat, gain, read2, out_w)
    flux = np.where(use & (diag > 0), flux, np.nan)
    return _Solution(flux, diag, model, out_w, use, chi2, change, its)


# --------------------------------------------------------------------------------- the PSF


def _psf_from_sparse(geo: PanelGeometry, frames: list[np.ndarray], S: int, noise: NoiseModel, *,
                     grid: tuple[int, int], oversample: int, radius: int, iterations: int,
                     n_frames: int, sigma0: float, sweeps: int = 1, band: int = 16,
                     every: int = 2) -> PixelPSF:
    shape = geo.camera_shape
    flat = _check_noise(noise, shape)
    gy, gx = (int(v) for v in grid)
    if gy < 1 or gx < 1:
        raise InvalidInputError(f"grid must be two ints >= 1 (gy, gx), got {grid!r}")
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
        raise InvalidInputError(f"n_frames must be an int >= 1, got {n_frames!r}")
    psf = PixelPSF.gaussian(sigma0, camera_shape=shape, radius=radius, oversample=oversample)
    idx = np.unique(np.linspace(0, S * S - 1, min(n_frames, S * S)).round().astype(int))
    lits = [_bands(_lit(geo, S, int(k) // S, int(k) % S, radius), band, every) for k in idx]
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
    r_free = _free_radius(geo, S, radius)
    dd = np.arange((2 * radius + 1) * oversample + 1) / oversample - (radius + 0.5)
    rr = np.hypot(dd[:, None], dd[None, :])
    damp = 0.5 * np.clip((rr - (r_free / 0.55 - r_free - 0.5)) / 0.5, 0.0, 1.0)
    for it in range(int(iterations)):
        nch = 4
        num = np.zeros((nch, gy, gx, n, n))
        den = np.zeros((nch, gy, gx, n, n))
        for k, lit in zip(idx, lits):
            fp = footprints(lit.pos, psf, lit.row_ptr)
            sol = _solve(fp, frames[int(k)], noise, flat, iterations=sweeps, want_weights=True)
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
        T, sig = _core_and_tail(T_emp, oversample, radius, r_free)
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
                   psf: PixelPSF | None = None, iterations: int = 1) -> FluxResult:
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
        Footprint model; None: estimated from the frames (:func:`~.psf.estimate_pixel_psf` with
        ``n_frames=1``: half as costly as its default 2, as accurate on a Gaussian-like PSF; pass
        one estimated from 2 frames for a strongly field-dependent PSF), and cut to a 7×7 window
        where that loses at most 0.05 % of any pixel's light (``psf.info["light_outside"]``).
    iterations : int
        Solves after the first (unweighted) one, each re-weighted with the model's variance (at
        most; they stop when one leaves the solution within the tolerance). Measured: a second and
        third change no flux by more than the tolerance, on the paper lens and on fisheye-wide.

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
    geo = panel_geometry(calib)
    timings["geometry"] = time.perf_counter() - t0
    if psf is None:
        t = time.perf_counter()
        psf = _psf_from_sparse(geo, frames, S, noise, grid=(6, 9), oversample=8, radius=4,
                               iterations=3, n_frames=1, sigma0=0.9)
        if psf.light_outside(3) < MAX_LIGHT_OUTSIDE:  # a 7×7 window holds it: 40 % less work
            psf = psf.cropped(3)
        timings["psf"] = time.perf_counter() - t
    hp, wp = geo.panel_shape
    flux = np.full((hp, wp), np.nan, np.float32)
    sigma = np.full((hp, wp), np.nan, np.float32)
    chi2, change, cg = [], [], []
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
        cg.append(sol.cg_iterations)
    timings["solve"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    info = _counts(geo, flux)
    info.update({"mode": "sparse", "S": S, "iterations": int(iterations), "chi2_dof": chi2,
                 "converged": change, "cg_iterations": cg,
                 "timings_s": {k: round(v, 3) for k, v in timings.items()}})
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


def _laplacian(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Graph Laplacian of the 4-neighbour panel grid restricted to ``mask``: ``Σ_nb (x − x_nb)``."""
    out = np.zeros_like(x)
    for sl_a, sl_b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                       ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        both = mask[sl_a] & mask[sl_b]
        d = np.where(both, x[sl_a] - x[sl_b], 0.0)
        out[sl_a] += d
        out[sl_b] -= d
    return out


def _degree(mask: np.ndarray) -> np.ndarray:
    deg = np.zeros(mask.shape)
    h = (mask[:, 1:] & mask[:, :-1]).astype(float)
    v = (mask[1:, :] & mask[:-1, :]).astype(float)
    deg[:, 1:] += h
    deg[:, :-1] += h
    deg[1:, :] += v
    deg[:-1, :] += v
    return deg


def _fisher_diag(fp: Footprints, w: np.ndarray) -> np.ndarray:
    """``diag(Fᵀ W F)`` per source: ``Σ F² w`` over its footprint (the flux's Fisher information
    with the neighbours known)."""
    diag, scratch = np.empty(fp.n), np.empty(fp.n)
    K.gather_normal(fp.values, fp.origin, w, w, w, scratch, scratch, diag)
    return diag


def _cg_stripe(fp: Footprints, grid_idx: np.ndarray, mask: np.ndarray, w: np.ndarray,
               rhs_img: np.ndarray, lam: float, n_iter: int, tol: float,
               diag: np.ndarray) -> tuple[np.ndarray, int, float]:
    """Preconditioned CG for ``(Fᵀ W F + λ L) x = Fᵀ W rhs_img`` on one stripe of panel rows;
    ``grid_idx`` (rows, W_panel) holds each source's index (−1 where none), ``mask`` its
    validity, ``diag`` is :func:`_fisher_diag` of ``fp``. Returns ``(x, iterations, relative
    residual)``."""
    n = fp.n
    H, W = w.shape
    flat_idx = grid_idx[mask]

    def to_grid(v: np.ndarray) -> np.ndarray:
        g = np.zeros(mask.shape)
        g[mask] = v[flat_idx]
        return g

    def from_grid(g: np.ndarray) -> np.ndarray:
        v = np.zeros(n)
        v[flat_idx] = g[mask]
        return v

    deg = from_grid(_degree(mask))
    P = 1.0 / np.maximum(diag + lam * deg, 1e-30)
    normal = _normal_operator(fp, w, (H, W))

    def A(v: np.ndarray) -> np.ndarray:
        out = normal(v)
        if lam:
            out += lam * from_grid(_laplacian(to_grid(v), mask))
        return out

    b = np.empty(n)
    K.gather(fp.values, fp.origin, rhs_img, w, b)
    return _pcg(A, b, b * P, P, n_iter, tol)


def measure_full(calib: Any, frame: Any, noise: NoiseModel, *, psf: PixelPSF | None = None,
                 regularization: float = 0.05, iterations: int = 40, tol: float = 3e-4,
                 stripe: int = 96, overlap: int = 8, seed: int = 0) -> FluxResult:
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
        Conjugate-gradient limit and relative-residual target, per stripe.
    stripe, overlap : int
        Panel rows solved together, and the extra rows solved on each side and discarded.
    seed : int
        Seed of the one noise-only solve that calibrates ``sigma`` (see Notes).

    Notes
    -----
    Minimises ``Σ_q w_q (c_q − Σ_p f_p F_p(q))² + λ' Σ_(p,q) (f_p − f_q)²`` by conjugate
    gradients (numba splat and gather), ``w`` from the variance of the 3×3-smoothed frame. The
    deconvolution's error is larger than ``1/sqrt(diag)``: ``sigma`` is that scaled by the RMS
    ratio measured on one stripe solved for pure simulated noise of the same variance
    (``info['sigma_inflation']``).
    """
    from scipy.ndimage import uniform_filter

    t0 = time.perf_counter()
    shape = _camera_shape(calib)
    frame = _check_frame(frame, None, shape)
    flat = _check_noise(noise, shape)
    guessed = psf is None
    psf = PixelPSF.gaussian(0.8, camera_shape=shape) if psf is None else _check_psf(psf, shape)
    for name, v, lo in (("regularization", regularization, 0.0), ("tol", tol, 0.0)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
            raise InvalidInputError(f"{name} must be a number >= {lo:g}, got {v!r}")
    geo = panel_geometry(calib)
    H, W = shape
    hp, wp = geo.panel_shape
    R = psf.radius
    gain, read2 = float(noise.gain), float(noise.read_dn) ** 2
    w = np.empty(shape, np.float32)
    K.weights(uniform_filter(frame, 3).astype(np.float32), flat, gain, read2, w)
    mx, my = geo.map_x, geo.map_y
    with np.errstate(invalid="ignore"):
        reach = geo.valid & (mx > -R - 0.5) & (mx < W + R - 0.5) & (my > -R - 0.5) & (my < H + R - 0.5)
    flux = np.full((hp, wp), np.nan, np.float32)
    sigma = np.full((hp, wp), np.nan, np.float32)
    diag_all = np.full((hp, wp), np.nan)
    its, resids = [], []
    lam_abs = None
    inflation = None
    starts = list(range(0, hp, stripe))
    mid = starts[len(starts) // 2]
    for r0 in starts:
        r1 = min(r0 + stripe, hp)
        a0, a1 = max(r0 - overlap, 0), min(r1 + overlap, hp)
        mask = reach[a0:a1]
        jj, ii = np.nonzero(mask)
        grid_idx = np.full(mask.shape, -1, np.int64)
        grid_idx[jj, ii] = np.arange(len(jj))
        counts = np.bincount(jj, minlength=mask.shape[0])
        row_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        pos = np.stack([mx[a0:a1][jj, ii], my[a0:a1][jj, ii]], axis=1)
        fp = footprints(pos, psf, row_ptr)
        diag = _fisher_diag(fp, w)
        if lam_abs is None:  # λ relative to a pixel's Fisher information (first stripe)
            lam_abs = float(regularization) * float(np.median(diag[diag > 0]))
        x, it, res = _cg_stripe(fp, grid_idx, mask, w, frame, lam_abs, iterations, tol, diag)
        its.append(it)
        resids.append(float(f"{res:.3g}"))
        keep = (jj + a0 >= r0) & (jj + a0 < r1) & (fp.inside >= MIN_INSIDE) & geo.in_view[jj + a0, ii] & (diag > 0)
        flux[jj[keep] + a0, ii[keep]] = x[keep]
        diag_all[jj[keep] + a0, ii[keep]] = diag[keep]
        if r0 == mid:  # calibrate σ: the same solve for pure noise of the model's variance
            rng = np.random.default_rng(seed)
            var = noise.variance(np.maximum(frame, 0)) if noise.flat is not None else gain * np.maximum(frame, 0) + read2
            nz = (rng.standard_normal(shape) * np.sqrt(var)).astype(np.float32)
            xn, _, _ = _cg_stripe(fp, grid_idx, mask, w, nz, lam_abs, iterations, tol, diag)
            k2 = keep & (jj + a0 >= r0 + overlap) & (jj + a0 < r1 - overlap)
            if k2.sum() > 100:
                inflation = float(np.sqrt(np.mean(xn[k2] ** 2 * diag[k2])))
    infl = inflation if inflation is not None else 1.0
    ok = np.isfinite(flux)
    sigma[ok] = (infl / np.sqrt(diag_all[ok])).astype(np.float32)
    info = _counts(geo, flux)
    info.update({
        "mode": "full",
        "regularization": float(regularization),
        "cg_iterations": its,
        "cg_residual": resids,
        "sigma_inflation": round(infl, 4),
        "psf_guessed": guessed,
        "timings_s": {"total": round(time.perf_counter() - t0, 3)},
    })
    return FluxResult(flux, sigma, psf, info)
