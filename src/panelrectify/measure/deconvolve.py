"""The full-field deconvolution's linear algebra (:func:`~.estimate.measure_full`): a stripe of
panel rows as one system ``(Fᵀ W F + λ L) f = Fᵀ W c`` (:func:`stripe`) and its preconditioned
conjugate gradients (:func:`solve_stripe`), from a start that is already right wherever the
panel is smooth: each pixel's weighted data over its footprints' weighted sum,
``f₀ = Fᵀ W c / Fᵀ W F 1`` (exact for a uniform panel; ``L 1 = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from . import _full_kernels as FK
from . import _kernels as K
from .footprint import buffer, row_blocks
from .psf import PixelPSF

__all__ = ["Buffers", "Stripe", "neighbours", "normal_rhs", "precondition", "separable", "stripe", "solve_stripe",
           "NEIGHBOUR_C"]

#: the preconditioner's neighbour coupling ``c``: ``M = D (I − c N) D`` (:func:`~._full_kernels.precondition`;
#: positive definite below 1/4). Measured, paper lens, scale 0.25: 0 (Jacobi) takes 21 iterations
#: per stripe to a relative residual of 1e-6, 0.1 16, 0.2 10, 0.24 10; to 3e-4: 8, 7, 4, 4.
NEIGHBOUR_C = 0.24


@dataclass(frozen=True, eq=False)
class Stripe:
    """The sources of panel rows ``a0:a1`` whose windows reach the frame: stripe-local panel
    ``jj``, ``ii`` (row, column); their footprints on the camera rows ``y_lo:y_hi`` they touch
    (``origin`` relative to ``y_lo``, ``shape`` that band): ``vals`` ``(n, K, K)``, or for a
    separable PSF ``gx``, ``gy`` ``(n, K)`` (``vals[i, l, k] = gy[i, l] gx[i, k]``); ``inside``
    the share of each one's light inside the frame, ``classes`` the splat's row blocks
    (:attr:`~.footprint.Footprints.classes`); each source's four neighbours ``nb`` ``(n, 4)``
    (``n`` where none) and their count ``deg``."""

    a0: int
    a1: int
    jj: np.ndarray
    ii: np.ndarray
    origin: np.ndarray
    inside: np.ndarray
    classes: tuple[np.ndarray, list[np.ndarray]]
    shape: tuple[int, int]
    y_lo: int
    y_hi: int
    nb: np.ndarray
    deg: np.ndarray
    vals: np.ndarray | None = None
    gx: np.ndarray | None = None
    gy: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(len(self.jj))


def separable(psf: PixelPSF) -> tuple[np.ndarray, np.ndarray] | None:
    """``(u, v)`` float64 with the PSF's table ``T = u vᵀ`` (``u`` along y) where every field node
    holds the same rank-1 table (a pixel-integrated Gaussian, the generic PSF), else None."""
    t = np.asarray(psf.tables, np.float64)
    if not np.array_equal(t, np.broadcast_to(t[:1, :1], t.shape)):
        return None
    U, S, Vt = np.linalg.svd(t[0, 0])
    if not S[0] > 0 or S[1] > 1e-7 * S[0]:
        return None
    sg = 1.0 if U[np.argmax(np.abs(U[:, 0])), 0] > 0 else -1.0
    return sg * U[:, 0] * math.sqrt(S[0]), sg * Vt[0] * math.sqrt(S[0])


class Buffers:
    """Footprint arrays reused from stripe to stripe (no fresh pages for every stripe), and the
    PSF's separable factors (:func:`separable`) or its polyphase tables."""

    def __init__(self, psf: PixelPSF, tile: int = 128) -> None:
        self.psf = psf
        self.tile = tile
        self.sep = separable(psf)
        self.poly = None if self.sep is not None else psf.polyphase_tiles(tile)
        self.psum = None if self.sep is not None else psf.polyphase_sums(tile)
        self.arrays: dict[str, np.ndarray] = {}

    def _get(self, name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        return buffer(self.arrays, name, shape, dtype)

    def footprints(self, pos: np.ndarray) -> dict[str, np.ndarray]:
        """The footprints at camera ``pos`` ``(N, 2)`` (x, y) — the values of
        :func:`~.footprint.footprints` — in the reused arrays: ``origin``, ``inside`` and
        ``vals``, or ``gx``, ``gy`` for a separable PSF."""
        n = len(pos)
        psf = self.psf
        R, O = psf.radius, psf.oversample
        K_ = 2 * R + 1
        H, W = psf.camera_shape
        out = {"origin": self._get("origin", (n, 2), np.int64), "inside": self._get("inside", (n,), np.float64)}
        px, py = np.ascontiguousarray(pos[:, 0]), np.ascontiguousarray(pos[:, 1])
        if self.sep is not None:
            out["gx"], out["gy"] = self._get("gx", (n, K_), np.float32), self._get("gy", (n, K_), np.float32)
            if n:
                FK.eval_factors(px, py, self.sep[0], self.sep[1], R, O, H, W, out["gx"], out["gy"],
                                out["origin"], out["inside"])
        else:
            out["vals"] = self._get("vals", (n, K_, K_), np.float32)
            if n:
                K.eval_footprints(px, py, self.poly, self.psum, float(self.tile), R, O, H, W,
                                  out["vals"], out["origin"], out["inside"])
        return out


def _row_blocks(origin: np.ndarray, row_ptr: np.ndarray, K_: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Blocks of whole panel rows, about equal in sources, such that blocks two apart never
    share a camera row (the splat runs the even blocks in parallel, then the odd ones): four per
    thread, fewer where the rows do not allow it, one (serial) at worst (:func:`.footprint.row_blocks`)."""
    return row_blocks(origin, row_ptr, K_, 4 * max(int(numba.get_num_threads()), 1))


def stripe(map_x: np.ndarray, map_y: np.ndarray, reach: np.ndarray, a0: int, a1: int,
           buf: Buffers) -> Stripe:
    """The system of panel rows ``a0:a1``: the pixels in ``reach`` there, at the map's camera
    positions (footprints in ``buf``'s arrays: valid until the next stripe)."""
    H = buf.psf.camera_shape[0]
    mask = reach[a0:a1]
    jj, ii = np.nonzero(mask)
    n = len(jj)
    grid_idx = np.full(mask.shape, -1, np.int64)
    grid_idx[jj, ii] = np.arange(n)
    counts = np.bincount(jj, minlength=mask.shape[0])
    row_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    pos = np.stack([map_x[a0:a1][jj, ii], map_y[a0:a1][jj, ii]], axis=1)
    fp = buf.footprints(pos)
    org = fp["origin"]
    Kw = 2 * buf.psf.radius + 1
    y_lo, y_hi = 0, H
    if n:  # the stripe's camera rows only: the solve splats into that band, not the whole frame
        y_lo = max(int(org[:, 1].min()), 0)
        y_hi = max(min(int(org[:, 1].max()) + Kw, H), y_lo + 1)
        org[:, 1] -= y_lo
    nb, deg = neighbours(grid_idx, jj, ii)
    return Stripe(a0, a1, jj, ii, org, fp["inside"], _row_blocks(org, row_ptr, Kw),
                  (y_hi - y_lo, buf.psf.camera_shape[1]), y_lo, y_hi, nb, deg,
                  vals=fp.get("vals"), gx=fp.get("gx"), gy=fp.get("gy"))


def neighbours(grid: np.ndarray, jj: np.ndarray, ii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(nb, deg)``: each source's left, right, upper and lower neighbour in ``grid`` (``(rows,
    cols)`` int64 source indices, −1 where none; source ``i`` at row ``jj[i]``, column ``ii[i]``),
    ``N`` where it has none, ``(N, 4)`` int64, and their count ``(N,)``."""
    n = len(jj)
    nb, deg = np.empty((n, 4), np.int64), np.empty(n)
    FK.neighbours(np.ascontiguousarray(grid, np.int64), np.ascontiguousarray(jj, np.int64),
                  np.ascontiguousarray(ii, np.int64), nb, deg)
    return nb, deg


def precondition(r: np.ndarray, sp: np.ndarray, nb: np.ndarray, c: float = NEIGHBOUR_C) -> np.ndarray:
    """The preconditioner applied to ``r``: ``D (I − c N) D r``, ``D = diag(sp)``, ``N`` the sum over
    the neighbours ``nb`` (:func:`neighbours`); positive definite for ``0 <= c < 1/4``."""
    z = np.empty(len(r))
    FK.precondition(np.ascontiguousarray(r, np.float64), np.ascontiguousarray(sp, np.float64), nb, float(c), z)
    return z


def _splat(st: Stripe, v: np.ndarray, img: np.ndarray) -> None:
    """``img += Σ v_i F_i``."""
    starts, passes = st.classes
    for blocks in passes:
        if len(blocks) and st.vals is not None:
            K.splat_blocks(st.vals, st.origin, v, starts, blocks, img)
        elif len(blocks):
            FK.splat_sep(st.gx, st.gy, st.origin, v, starts, blocks, img)


def _normal(st: Stripe, w: np.ndarray, lam: float):  # type: ignore[no-untyped-def]
    """``(v, out) -> v · out`` with ``out = (Fᵀ W F + λ L) v``: splat, weigh, gather (numba)."""
    img = np.zeros(st.shape, np.float32)

    def apply(v: np.ndarray, out: np.ndarray) -> float:
        img.fill(0.0)
        _splat(st, v, img)
        FK.weigh(img, w)
        if st.vals is not None:
            return float(FK.gather_smooth(st.vals, st.origin, img, v, st.nb, lam, out))
        return float(FK.gather_smooth_sep(st.gx, st.gy, st.origin, img, v, st.nb, lam, out))

    return apply


def normal_rhs(st: Stripe, w: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(b, a1, diag)`` of the stripe's system for data ``rhs`` (the stripe's camera rows, as
    ``w``): ``b = Fᵀ W rhs``, ``a1 = Fᵀ W F 1`` and the Fisher diagonal ``diag = Σ F² w``."""
    n = st.n
    ones = np.zeros(st.shape, np.float32)
    _splat(st, np.ones(n), ones)  # F 1: the footprints' sum
    b, a1, diag = np.empty(n), np.empty(n), np.empty(n)
    if st.vals is not None:
        FK.gather_start(st.vals, st.origin, rhs, ones, w, b, a1, diag)
    else:
        FK.gather_start_sep(st.gx, st.gy, st.origin, rhs, ones, w, b, a1, diag)
    return b, a1, diag


def solve_stripe(st: Stripe, w: np.ndarray, rhs: np.ndarray, lam: float, n_iter: int, tol: float,
                 *, smooth_start: bool = True,
                 system: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, int, float]:
    """Solve ``(Fᵀ W F + λ L) x = Fᵀ W rhs`` on ``st`` (``w``, ``rhs``: the stripe's camera rows)
    by conjugate gradients, preconditioned by ``D (I − c N) D``
    (:func:`~._full_kernels.precondition`), until the residual is ``tol`` of ``|b|`` or
    ``n_iter`` iterations. ``smooth_start``: from ``Fᵀ W rhs / Fᵀ W F 1`` (else from
    ``b / diag``, the start for data without a smooth part, e.g. pure noise). ``system``: what
    :func:`normal_rhs` gave for these data. Returns ``(x, diag, iterations, relative residual)``,
    ``diag`` the Fisher diagonal ``Σ F² w`` per source."""
    n = st.n
    b, a1, diag = normal_rhs(st, w, rhs) if system is None else system
    b = b.copy()
    P, sp, x, r, Ap, z = (np.empty(n) for _ in range(6))
    FK.cg_start(b, a1, diag, st.deg, float(lam), bool(smooth_start), P, sp, x)
    A = _normal(st, w, lam)
    A(x, Ap)
    rr, bb = FK.residual(b, Ap, P, r)
    rz = float(FK.precondition(r, sp, st.nb, NEIGHBOUR_C, z))
    p = z.copy()
    bn = math.sqrt(bb) or 1.0
    res = math.sqrt(rr) / bn
    it = 0
    while it < n_iter and res > tol:
        pAp = A(p, Ap)
        if not pAp > 0:
            break
        rr = FK.cg_step(x, r, p, Ap, rz / pAp)
        rz_new = float(FK.precondition(r, sp, st.nb, NEIGHBOUR_C, z))
        FK.cg_direction(p, z, rz_new / rz if rz > 0 else 0.0)
        rz = rz_new
        it += 1
        res = math.sqrt(rr) / bn
    return x, diag, it, res
