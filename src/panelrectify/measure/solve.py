"""The weighted least-squares solve of one sparse frame: which panel pixels it lights
(:func:`lit_pixels`), the preconditioned conjugate gradients (:func:`pcg`) and the joint,
re-weighted solve of their fluxes (:func:`solve_frame`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _kernels as K
from .footprint import Footprints, PanelGeometry, buffer
from .noise import NoiseModel

__all__ = ["LitPixels", "MIN_SOLVE", "SOLVE_MAX_ITER", "SOLVE_TOL", "Solution",
           "bands", "lit_pixels", "normal_operator", "pcg", "solve_frame"]

#: ... and one keeping less than this is left out of the solve
MIN_SOLVE = 0.05


@dataclass
class LitPixels:
    """The panel pixels one sparse frame lights, row by row: panel ``ys``, ``xs``, camera
    positions ``pos`` ``(N, 2)`` (x, y), ``row_ptr`` into them per lit row, ``in_view``, and
    ``interior`` (set by :func:`bands`)."""

    ys: np.ndarray
    xs: np.ndarray
    pos: np.ndarray
    row_ptr: np.ndarray
    in_view: np.ndarray
    interior: np.ndarray | None = None


def bands(lit: LitPixels, band: int, every: int) -> LitPixels:
    """Every ``every``-th band of ``band`` lit rows (the PSF needs samples from the whole field,
    not from every row); ``interior`` marks the sources two or more rows inside their band, whose
    neighbours are all in the solve."""
    nrows = len(lit.row_ptr) - 1
    j = np.arange(nrows)
    keep_row = (j // band) % every == 0
    if every <= 1 or keep_row.sum() < 3 * band:
        return LitPixels(lit.ys, lit.xs, lit.pos, lit.row_ptr, lit.in_view,
                         np.ones(len(lit.ys), bool))
    inner_row = keep_row & (j % band >= 2) & (j % band < band - 2) & (j >= 2) & (j < nrows - 2)
    counts = np.diff(lit.row_ptr)
    row_of = np.repeat(j, counts)
    sel = keep_row[row_of]
    rp = np.concatenate([[0], np.cumsum(counts[keep_row])]).astype(np.int64)
    return LitPixels(lit.ys[sel], lit.xs[sel], lit.pos[sel], rp, lit.in_view[sel],
                     inner_row[row_of][sel])


def lit_pixels(geo: PanelGeometry, S: int, DY: int, DX: int, R: int) -> LitPixels:
    """The lit panel pixels of frame (DY, DX) whose window can reach the frame, row by row, at
    the camera positions of the map (moved by ``geo.frame_warp`` where it is set)."""
    H, W = geo.camera_shape
    hp = geo.map_x.shape[0]
    lim = (-R - 0.5, W + R - 0.5, -R - 0.5, H + R - 0.5)  # the window can reach the frame
    counts = np.zeros(max((hp - DY + S - 1) // S, 0), np.int64)
    K.lit_counts(geo.map_x, geo.map_y, geo.valid, S, DY, DX, *lim, counts)
    row_ptr = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=row_ptr[1:])
    n = int(row_ptr[-1])
    ys, xs = np.empty(n, np.int64), np.empty(n, np.int64)
    pos, view = np.empty((n, 2)), np.empty(n, bool)
    K.lit_fill(geo.map_x, geo.map_y, geo.valid, geo.in_view, S, DY, DX, *lim, row_ptr, ys, xs, pos, view)
    if geo.frame_warp is not None and len(pos):  # the frame's registration moves its pixels
        pos = geo.frame_warp(DY * S + DX, pos)
    return LitPixels(ys, xs, pos, row_ptr, view)


# --------------------------------------------------------------------------------- the solve


def pcg(apply_A: Any, b: np.ndarray, x: np.ndarray, P: np.ndarray, n_iter: int,
         tol: float, *, r: np.ndarray | None = None,
         on_step: Any = None) -> tuple[np.ndarray, int, float]:
    """Preconditioned conjugate gradients for ``A x = b`` (``A`` symmetric positive definite,
    ``apply_A(v) -> A v``, ``P`` the inverse of its diagonal, 0 for unknowns held at ``x``), from
    ``x`` until the residual is ``tol`` of ``|b|``: ``(x, iterations, relative residual)``.
    ``r``: the residual ``b − A x`` when the caller has it (saves a matvec); ``on_step(α)``:
    called after each step ``x += α p`` (``p`` the vector of the last ``apply_A``)."""
    x = np.array(x, np.float64)
    r = (b - apply_A(x)) if r is None else np.array(r, np.float64)
    P = np.ascontiguousarray(P, np.float64)
    r[P == 0] = 0.0
    p = P * r
    b = np.ascontiguousarray(b, np.float64)
    rz = K.dot(r, p)  # numba, not BLAS (K.dot)
    bn = math.sqrt(K.dot(b, b)) or 1.0
    it = 0
    res = math.sqrt(K.dot(r, r)) / bn
    while it < n_iter and res > tol:
        Ap = np.ascontiguousarray(apply_A(p), np.float64)
        pAp = K.dot(p, Ap)
        if not pAp > 0:
            break
        alpha = rz / pAp
        rz_new, rr = K.cg_step(alpha, x, r, p, Ap, P)  # x += α p, r −= α Ap
        if on_step is not None:
            on_step(alpha)
        K.cg_direction(rz_new / rz if rz > 0 else 0.0, p, r, P)  # p = P r + β p
        rz = rz_new
        it += 1
        res = math.sqrt(rr) / bn
    return x, it, res


def normal_operator(fp: Footprints, w: np.ndarray, shape: tuple[int, int], *,
                    work: dict[str, Any] | None = None) -> Any:
    """``v -> Fᵀ W F v``: a splat into one reused image (``A.image``: ``F v`` of the last
    ``v``; ``work``: where that image is kept, :func:`~.footprint.buffer`), then the weighted
    gather."""
    img = buffer(work, "splat", shape, np.float32)

    def A(v: np.ndarray) -> np.ndarray:
        K.zero(img)
        fp.splat(v, out=img)
        out = np.empty(fp.n)
        K.gather(fp.values, fp.origin, img, w, out)
        return out

    A.image = img  # type: ignore[attr-defined]
    return A


@dataclass
class Solution:
    """One frame's solve (:func:`solve_frame`): fluxes (NaN where not solved), the normal
    matrix's diagonal, the model frame, its weights (when asked for), the sources solved, χ² per
    degree of freedom, the last re-weighting's relative change and the CG iterations."""

    flux: np.ndarray
    diag: np.ndarray
    model: np.ndarray
    w: np.ndarray | None
    use: np.ndarray
    chi2_dof: float
    change: float
    cg_iterations: int = 0


#: relative residual of the weighted conjugate-gradient solves of a sparse frame, and their limit
SOLVE_TOL = 1e-4
SOLVE_MAX_ITER = 200


def solve_frame(fp: Footprints, frame: np.ndarray, noise: NoiseModel, flat: np.ndarray, *,
           iterations: int, want_weights: bool = False, zero: np.ndarray | None = None,
           work: dict[str, Any] | None = None) -> Solution:
    """Weighted least squares of the fluxes of ``fp``'s sources in ``frame``, solved jointly by
    preconditioned conjugate gradients: started unweighted (weights from the noisy data would
    bias it low, phase by phase) by one Jacobi step, ``Fᵀ c / diag(Fᵀ F)``, whose model only sets
    the first weights (the same fluxes within 0.24 σ, 0.007 σ RMS, as an unweighted solve to 1 %
    on ``fisheye-wide``), then up to ``iterations`` times re-weighted with the variance of the
    current model (until a re-weighting leaves the solution within the tolerance;
    ``iterations=0``: the unweighted solve itself). Where a wide lens compresses the field, lit
    neighbours sit 2 camera px apart and their footprints overlap: a solve that did not converge
    there (per-source sweeps) lost up to 13 % of their light, so each weighted solve runs to a
    relative residual of ``SOLVE_TOL``. The model follows each CG step (no splat of its own);
    χ² and the diagonal (``1/sqrt(diag)``: each flux's σ) are those of the final fluxes with the
    variance of their model. ``zero``: flat indices of camera pixels left out (weight 0:
    light no source of ``fp`` explains, :mod:`.stuck`). ``work``: buffers kept from frame to
    frame (:func:`~.footprint.buffer`; the solution's ``model`` and ``w`` are views of them)."""
    H, W = frame.shape

    def weigh(m: np.ndarray, g: float, r2: float, out: np.ndarray) -> None:
        K.weights(m, flat, g, r2, out)
        if zero is not None:
            out.ravel()[zero] = 0.0

    gain, read2 = float(noise.gain), float(noise.read_dn) ** 2
    model = buffer(work, "model", (H, W), np.float32)  # always F flux: re-splatted, or moved
    K.zero(model)                                       # with each CG step
    use = fp.inside >= MIN_SOLVE
    w = buffer(work, "w", (H, W), np.float32)
    weigh(model, 0.0, 1.0, w)  # flat²: unweighted in the raw frame's units
    flux = np.zeros(fp.n)
    change = math.inf
    its = 0
    b, ax, diag = np.empty(fp.n), np.empty(fp.n), np.empty(fp.n)
    for k in range(int(iterations) + 1):
        if k:  # the previous fluxes' model gives the new weights
            K.zero(model)
            fp.splat(flux, out=model)
            weigh(model, gain, read2, w)
        # b = Fᵀ W c, A x (from the model just splatted: no matvec of its own) and diag(A)
        K.gather_normal(fp.values, fp.origin, frame, model, w, b, ax, diag)
        P = np.where(use & (diag > 0), 1.0 / np.where(diag > 0, diag, 1.0), 0.0)
        b[P == 0] = 0.0
        if not k and iterations:  # the unweighted start: one Jacobi step (it only sets the weights)
            new, it = P * b, 0
        else:
            A = normal_operator(fp, w, (H, W), work=work)
            new, it, _ = pcg(A, b, flux, P, SOLVE_MAX_ITER, SOLVE_TOL, r=b - ax,
                             on_step=lambda a: K.add_scaled(model, a, A.image))
        its += it
        ok = use & np.isfinite(new) & (np.abs(flux) > 0)
        change = (float(np.max(np.abs(new[ok] - flux[ok]) / np.abs(flux[ok])))
                  if (k and ok.any()) else math.inf)
        flux = new
        if k and it == 0:  # the new weights left the solution within the tolerance: converged
            break
    # the final model's weights: χ² and the diagonal (the fluxes' σ) of the final fluxes
    s, cnt = K.weights_chi2(model, frame, flat, gain, read2, w)
    if zero is not None:
        w.ravel()[zero] = 0.0
    K.gather_diag(fp.values, fp.origin, w, diag)
    out_w = w if want_weights else None
    chi2 = float(s) / max(cnt - int(use.sum()), 1)
    flux = np.where(use & (diag > 0), flux, np.nan)
    return Solution(flux, diag, model, out_w, use, chi2, change, its)


# --------------------------------------------------------------------------------- the PSF
