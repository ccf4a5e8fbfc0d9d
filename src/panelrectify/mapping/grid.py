"""Shared helpers of the dot-grid map models: input checks, support masks, interpolation operators.

Private module; the public models are :class:`~panelrectify.mapping.CellBilinearMap`,
:class:`~panelrectify.mapping.ParametricMap` and :class:`~panelrectify.mapping.SmoothMap`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import InvalidInputError
from ..pattern import DotGridSpec
from ..pattern import check_spec as check_spec_type
from ._kernels import rows_combine

__all__ = [
    "check_dot_grid",
    "check_panel_shape",
    "support_mask",
    "fill_missing",
    "cell_ok_from_support",
    "cell_index",
    "pixel_valid",
    "linear_operator",
    "GridSpline",
    "interp_operator",
    "coarse_nodes",
    "dense_via_coarse",
]


# ---------------------------------------------------------------------------------- validation
def check_spec(spec: object) -> DotGridSpec:
    """:func:`panelrectify.pattern.check_spec`, then the checks a map needs."""
    return check_spec_type(spec)


def check_dot_grid(
    spec: DotGridSpec, camera_xy: object, sigma: object = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Validate measured dot positions; return ``(xy, measured, sigma)`` as fresh arrays.

    ``xy`` is a float64 copy ``(rows, cols, 2)``, NaN at missing dots (a dot with either coordinate
    NaN is missing as a whole); ``measured`` is ``(rows, cols)`` bool; ``sigma`` ``(rows, cols)``
    float64 or None. Raises :class:`InvalidInputError` for wrong shapes, infinities and
    non-positive sigma.
    """
    spec = check_spec(spec)
    want = (spec.rows, spec.cols, 2)
    try:
        a = np.array(camera_xy, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"camera_xy must be a numeric array of shape {want}: {exc}") from None
    if a.shape != want:
        raise InvalidInputError(
            f"camera_xy must have shape (rows, cols, 2) = {want} for this {spec.cols}x{spec.rows} "
            f"dot grid (camera (x, y) per dot, NaN where not found), got shape {a.shape}"
        )
    if np.isinf(a).any():
        n = int(np.isinf(a).any(axis=2).sum())
        raise InvalidInputError(
            f"camera_xy holds infinite values at {n} dot(s); mark dots that were not found with "
            f"NaN"
        )
    measured = np.isfinite(a).all(axis=2)
    a[~measured] = np.nan
    s = None
    if sigma is not None:
        s = np.array(sigma, dtype=np.float64, copy=True)
        if s.ndim == 0:
            s = np.full((spec.rows, spec.cols), float(s))
        if s.shape != want[:2]:
            raise InvalidInputError(
                f"sigma must be a scalar or an array of shape (rows, cols) = {want[:2]} (camera px "
                f"per dot), got shape {s.shape}"
            )
        bad = measured & ~(np.isfinite(s) & (s > 0))
        if bad.any():
            raise InvalidInputError(
                f"sigma must be finite and > 0 at every measured dot; {int(bad.sum())} dot(s) "
                f"violate this (first at (i, j) = {tuple(int(v) for v in np.argwhere(bad)[0][::-1])})"
            )
        s[~measured] = np.nan
    return a, measured, s


def check_panel_shape(panel_shape: object) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in panel_shape)  # type: ignore[union-attr]
        ok = all(float(v) == int(v) for v in panel_shape)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"panel_shape must be (height, width) of positive integers, got {panel_shape!r}"
        ) from None
    if not ok or h <= 0 or w <= 0:
        raise InvalidInputError(
            f"panel_shape must be (height, width) of positive integers, got {panel_shape!r}"
        )
    return h, w


def fast_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """Hartley-normalised DLT ``dst ≈ H(src)`` via the 9×9 normal matrix; None if degenerate.

    Used only for starting values (the models refine or merely start Newton from it); the 9×9
    eigenproblem avoids a tall LAPACK SVD, whose threaded implementation can stall for seconds
    on a contended machine.
    """
    from .homography import normalize_points

    if len(src) < 4:
        return None
    Ts, sn = normalize_points(src)
    Td, dn = normalize_points(dst)
    x, y, u, v = sn[:, 0], sn[:, 1], dn[:, 0], dn[:, 1]
    n = len(src)
    A = np.zeros((2 * n, 9))
    A[0::2, 0], A[0::2, 1], A[0::2, 2] = -x, -y, -1
    A[0::2, 6], A[0::2, 7], A[0::2, 8] = u * x, u * y, u
    A[1::2, 3], A[1::2, 4], A[1::2, 5] = -x, -y, -1
    A[1::2, 6], A[1::2, 7], A[1::2, 8] = v * x, v * y, v
    ev, V = np.linalg.eigh(A.T @ A)
    if not ev[1] > 1e-14 * ev[-1]:
        return None
    H = np.linalg.inv(Td) @ V[:, 0].reshape(3, 3) @ Ts
    if not np.isfinite(H).all() or abs(H[2, 2]) < 1e-300:
        return None
    return H / H[2, 2]


def check_float_dtype(dtype: object) -> type:
    try:
        dt = np.dtype(dtype)  # type: ignore[call-overload]
    except TypeError:
        dt = None
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise InvalidInputError(f"dtype must be float32 or float64 for a dense map, got {dtype!r}")
    return dt.type


# ---------------------------------------------------------------------------------- support
def support_mask(measured: np.ndarray) -> np.ndarray:
    """Dots the measured grid supports: measured, or missing but fillable by interpolation.

    A missing dot is *fillable* when it is bracketed by measured dots along its row or its column
    (a measured dot at most 2 steps to each side), or when it sits on the grid border and every
    neighbour it has (8-neighbourhood) is measured (a lone missing corner or edge dot). A whole
    missing border row is not fillable: that would be extrapolation.
    """
    m = np.asarray(measured, dtype=bool)
    rows, cols = m.shape
    pad = np.zeros((rows + 4, cols + 4), dtype=bool)
    pad[2:-2, 2:-2] = m

    def sh(dj: int, di: int) -> np.ndarray:
        return pad[2 + dj : 2 + dj + rows, 2 + di : 2 + di + cols]

    brack_x = (sh(0, -1) | sh(0, -2)) & (sh(0, 1) | sh(0, 2))
    brack_y = (sh(-1, 0) | sh(-2, 0)) & (sh(1, 0) | sh(2, 0))
    # border dots whose existing neighbours are all measured
    exist = np.zeros((rows + 4, cols + 4), dtype=bool)
    exist[2:-2, 2:-2] = True
    all_nb = np.ones((rows, cols), dtype=bool)
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            if dj == 0 and di == 0:
                continue
            e = exist[2 + dj : 2 + dj + rows, 2 + di : 2 + di + cols]
            all_nb &= ~e | sh(dj, di)
    border = np.zeros((rows, cols), dtype=bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    return m | brack_x | brack_y | (border & all_nb)


def fill_missing(xy: np.ndarray, measured: np.ndarray, fillable: np.ndarray) -> np.ndarray:
    """Fill the fillable missing dots of ``xy (rows, cols, 2)`` from a local fit of measured ones.

    The fit is a quadratic polynomial in the grid indices over the measured dots of the 5×5
    (else 7×7) neighbourhood, least squares; with too few neighbours for a quadratic, a plane.
    Returns a new array; dots that stay unfilled are NaN. Measured dots are returned unchanged.
    """
    out = xy.copy()
    rows, cols = measured.shape
    todo = np.argwhere(fillable & ~measured)
    for j, i in todo:
        for rad in (2, 3, 4):
            j0, j1 = max(0, j - rad), min(rows, j + rad + 1)
            i0, i1 = max(0, i - rad), min(cols, i + rad + 1)
            mm = measured[j0:j1, i0:i1]
            jj, ii = np.nonzero(mm)
            if len(jj) < 3:
                continue
            dj = (jj + j0 - j).astype(np.float64)
            di = (ii + i0 - i).astype(np.float64)
            A = np.stack([np.ones_like(di), di, dj, di * di, di * dj, dj * dj], axis=1)
            if len(jj) < 9 or np.linalg.matrix_rank(A) < 6:
                A = A[:, :3]
                if np.linalg.matrix_rank(A) < 3:
                    continue
            vals = xy[j0:j1, i0:i1][mm]
            coef, *_ = np.linalg.lstsq(A, vals, rcond=None)
            out[j, i] = coef[0]
            break
    return out


def cell_ok_from_support(support: np.ndarray) -> np.ndarray:
    """``(rows-1, cols-1)`` bool: all four corner dots of the cell are supported."""
    s = support
    return s[:-1, :-1] & s[:-1, 1:] & s[1:, :-1] & s[1:, 1:]


def cell_index(coord: np.ndarray, origin: float, pitch: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell index (clamped to 0..n-2, so outer cells extrapolate) and local coordinate in [0, 1]."""
    g = (np.asarray(coord, dtype=np.float64) - origin) / pitch
    c = np.clip(np.floor(g), 0, n - 2).astype(np.intp)
    return c, g - c


def pixel_valid(spec: DotGridSpec, cell_ok: np.ndarray, panel_shape: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` bool: the pixel's (clamped) cell has all four corners supported."""
    h, w = panel_shape
    cx, _ = cell_index(np.arange(w), spec.origin_x, spec.pitch_x, spec.cols)
    cy, _ = cell_index(np.arange(h), spec.origin_y, spec.pitch_y, spec.rows)
    return cell_ok[cy[:, None], cx[None, :]]


def points_valid(spec: DotGridSpec, cell_ok: np.ndarray, pts: np.ndarray) -> np.ndarray:
    cx, _ = cell_index(pts[:, 0], spec.origin_x, spec.pitch_x, spec.cols)
    cy, _ = cell_index(pts[:, 1], spec.origin_y, spec.pitch_y, spec.rows)
    ok = np.isfinite(pts).all(axis=1)
    out = np.zeros(len(pts), dtype=bool)
    out[ok] = cell_ok[cy[ok], cx[ok]]
    return out


# ---------------------------------------------------------------------------------- operators
def dense_linear(spec: DotGridSpec, grid: np.ndarray, cell_ok: np.ndarray,
                 panel_shape: tuple[int, int], dtype: type) -> tuple[list[np.ndarray], np.ndarray]:
    """Per-cell bilinear interpolation of ``grid (rows, cols, C)`` at every panel pixel.

    Outer cells are extended (linear extrapolation); NaN where the pixel's cell is not ok.
    """
    h, w = panel_shape
    lx = linear_operator(np.arange(w, dtype=np.float64), spec.origin_x, spec.pitch_x, spec.cols)
    cy, fy = cell_index(np.arange(h, dtype=np.float64), spec.origin_y, spec.pitch_y, spec.rows)
    cx, _ = cell_index(np.arange(w, dtype=np.float64), spec.origin_x, spec.pitch_x, spec.cols)
    wy = np.ascontiguousarray(np.stack([1.0 - fy, fy], axis=1))
    g = np.nan_to_num(grid)
    valid = np.empty((h, w), dtype=bool)
    outs = []
    for c in range(grid.shape[2]):
        t = np.ascontiguousarray((lx @ g[:, :, c].T).T)  # (rows, W)
        out = np.empty((h, w), dtype=dtype)
        rows_combine(t, cy.astype(np.int64), wy, cell_ok, cy.astype(np.int64),
                     cx.astype(np.int64), out, valid)
        outs.append(out)
    return outs, valid


def linear_operator(coord: np.ndarray, origin: float, pitch: float, n: int) -> sp.csr_array:
    """Sparse ``(len(coord), n)`` piecewise-linear interpolation onto ``n`` equispaced nodes.

    Outside the node range the outermost segment is extended (linear extrapolation).
    """
    c, t = cell_index(coord, origin, pitch, n)
    m = len(c)
    rows = np.repeat(np.arange(m), 2)
    cols = np.stack([c, c + 1], axis=1).ravel()
    vals = np.stack([1.0 - t, t], axis=1).ravel()
    return sp.csr_array((vals, (rows, cols)), shape=(m, n))


class GridSpline:
    """Tensor-product interpolating cubic spline of values on a rectilinear node grid.

    ``values`` is ``(ny, nx, C)`` at nodes ``ys`` × ``xs``; not-a-knot end conditions; outside the
    nodes the end polynomials are extended (C² everywhere inside, cubic extrapolation outside).
    """

    def __init__(self, xs: np.ndarray, ys: np.ndarray, values: np.ndarray) -> None:
        self.xs = np.asarray(xs, dtype=np.float64)
        self.ys = np.asarray(ys, dtype=np.float64)
        v = np.asarray(values, dtype=np.float64)
        from scipy.interpolate import make_interp_spline

        k = 3
        spx = make_interp_spline(self.xs, v, k=k, axis=1)  # c: (ncx, ny, C)
        spy = make_interp_spline(self.ys, spx.c, k=k, axis=1)  # c: (ncy, ncx, C)
        self.tx, self.ty = spx.t, spy.t
        self.coef = np.ascontiguousarray(spy.c)  # (ncy, ncx, C)

    def _dx(self, x: np.ndarray) -> sp.csr_array:
        from scipy.interpolate import BSpline

        return BSpline.design_matrix(x, self.tx, 3, extrapolate=True)

    def _dy(self, y: np.ndarray) -> sp.csr_array:
        from scipy.interpolate import BSpline

        return BSpline.design_matrix(y, self.ty, 3, extrapolate=True)

    def grid(self, xq: np.ndarray, yq: np.ndarray, out_dtype: type = np.float64) -> list[np.ndarray]:
        """Values on the grid ``yq × xq``: a list of C arrays ``(len(yq), len(xq))``."""
        bx = self._dx(np.asarray(xq, dtype=np.float64))
        by = self._dy(np.asarray(yq, dtype=np.float64))
        ncy, ncx, nc = self.coef.shape
        # first along x (small), then along y (big, sparse @ dense, C-contiguous result)
        t = bx @ self.coef.transpose(1, 0, 2).reshape(ncx, ncy * nc)  # (nxq, ncy*C)
        t = t.reshape(len(xq), ncy, nc)
        out = []
        for c in range(nc):
            tc = np.ascontiguousarray(t[:, :, c].T)  # (ncy, nxq)
            r = by @ tc
            out.append(r if out_dtype == np.float64 else r.astype(out_dtype))
        return out

    def grid_masked(self, w: int, h: int, cell_ok: np.ndarray, cy: np.ndarray, cx: np.ndarray,
                    dtype: type) -> tuple[list[np.ndarray], np.ndarray]:
        """Values at every pixel centre of an ``h × w`` grid, NaN where ``cell_ok[cy, cx]`` is False.

        The x pass is a sparse product on the coarse rows; the y pass a numba kernel that writes
        ``dtype`` directly. Returns the C arrays ``(h, w)`` and the ``valid`` mask.
        """
        bx = self._dx(np.arange(w, dtype=np.float64))
        by = self._dy(np.arange(h, dtype=np.float64))
        ncy, ncx, nc = self.coef.shape
        t = bx @ self.coef.transpose(1, 0, 2).reshape(ncx, ncy * nc)  # (w, ncy*C)
        t = t.reshape(w, ncy, nc)
        idx = by.indices.reshape(h, 4)[:, 0].astype(np.int64)
        wy = np.ascontiguousarray(by.data.reshape(h, 4))
        outs = []
        valid = np.empty((h, w), dtype=bool)
        for c in range(nc):
            tc = np.ascontiguousarray(t[:, :, c].T)  # (ncy, w)
            out = np.empty((h, w), dtype=dtype)
            rows_combine(tc, idx, wy, cell_ok, cy, cx, out, valid)
            outs.append(out)
        return outs, valid

    def points(self, pts: np.ndarray) -> np.ndarray:
        """Values at scattered points ``(N, 2)`` (x, y): ``(N, C)``."""
        n = len(pts)
        if n == 0:
            return np.zeros((0, self.coef.shape[2]))
        bx = self._dx(pts[:, 0])
        by = self._dy(pts[:, 1])
        ncy, ncx, nc = self.coef.shape
        t = bx @ self.coef.transpose(1, 0, 2).reshape(ncx, ncy * nc)  # (N, ncy*C)
        t = t.reshape(n, ncy, nc)
        byd = by.toarray() if n * ncy < 5e7 else None
        if byd is not None:
            return np.einsum("nb,nbc->nc", byd, t)
        out = np.empty((n, nc))
        for c in range(nc):
            out[:, c] = np.asarray((by.multiply(t[:, :, c])).sum(axis=1)).ravel()
        return out


def interp_operator(nodes: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Dense ``(len(q), len(nodes))``: 1-D not-a-knot cubic interpolation weights at ``q``."""
    from scipy.interpolate import make_interp_spline

    spl = make_interp_spline(nodes, np.eye(len(nodes)), k=3, axis=0)
    return spl(np.asarray(q, dtype=np.float64), extrapolate=True)


def coarse_nodes(n: int, step: int) -> np.ndarray:
    """Nodes ``0, step, 2 step, …`` and ``n - 1`` (at least 4) of a coarse evaluation grid."""
    nodes = np.arange(0, n, step, dtype=np.float64)
    if nodes[-1] != n - 1:
        nodes = np.append(nodes, n - 1.0)
    if len(nodes) < 4:
        nodes = np.linspace(0, n - 1, 4)
    return nodes


def dense_via_coarse(model: Any, support_of: np.ndarray | None, panel_shape: object,
                      dtype: type, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense map of a grid model: exact ``model.eval_grid`` every ``step`` px, cubic spline between.

    ``valid`` where the cell (outer cells extended to the border) is supported by ``support_of``
    (the measured dots; None: everywhere).
    """
    h, w = check_panel_shape(panel_shape)
    dtype = check_float_dtype(dtype)
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 1:
        raise InvalidInputError(f"step must be a positive integer (panel px), got {step!r}")
    xs, ys = coarse_nodes(w, int(step)), coarse_nodes(h, int(step))
    vals = model.eval_grid(xs, ys)
    gs = GridSpline(xs, ys, vals)
    spec = model.spec
    if support_of is None:
        cell_ok = np.ones((spec.rows - 1, spec.cols - 1), dtype=bool)
    else:
        cell_ok = cell_ok_from_support(support_mask(support_of))
    cx, _ = cell_index(np.arange(w), spec.origin_x, spec.pitch_x, spec.cols)
    cy, _ = cell_index(np.arange(h), spec.origin_y, spec.pitch_y, spec.rows)
    (mx, my), valid = gs.grid_masked(w, h, cell_ok, cy.astype(np.int64), cx.astype(np.int64),
                                     dtype)
    return mx, my, valid
