"""The paper's local parameters: one bilinear map per cell of four neighbouring dots.

For each grid cell the map panel → camera is

    u = c1·x + c2·y + c3·x·y + c4,    v = c5·x + c6·y + c7·x·y + c8

fitted exactly through the cell's four corner dots. On an axis-aligned rectangle of dots this is
bilinear interpolation of the corner positions, so the model is continuous (C⁰) and bends at every
cell border.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..io import as_points
from ..pattern import DotGridSpec
from . import grid as _grid
from .homography import Homography
from .protocol import FailedEstimation, PanelToCamera, check_params, newton_inverse

__all__ = ["CellBilinearMap"]


class CellBilinearMap(PanelToCamera):
    """Per-cell bilinear map panel (x, y) → camera (x, y) through a dot grid.

    Examples
    --------
    >>> from panelrectify.pattern import DotGridSpec
    >>> spec = DotGridSpec.for_panel(width=320, height=240, pitch=40, dot=3)
    >>> cam = 1.27 * spec.dot_centers().reshape(spec.rows, spec.cols, 2) + 5.0
    >>> m = CellBilinearMap.from_estimate(spec, cam)
    >>> np.round(m([[100.0, 50.5]]), 6).tolist()
    [[132.0, 69.135]]
    >>> map_x, map_y, valid = m.dense_map((240, 320))
    >>> map_x.shape, map_x.dtype.name, bool(valid.all())
    ((240, 320), 'float32', True)

    Notes
    -----
    *Coefficients.* Per cell, with local coordinates centred on the cell,
    ``s = (x - x_c) / (pitch_x / 2)``, ``t = (y - y_c) / (pitch_y / 2)`` in [-1, 1], the model
    ``u = a0 + a1 s + a2 t + a3 s t`` (same for v) is solved for all cells in one batched 4×4
    solve; :meth:`coefficients` converts to the paper's c1…c8 in panel coordinates.

    *Missing dots.* A missing dot that is bracketed by measured dots along its row or column (or a
    lone missing border dot whose neighbours are all measured) is filled from a local quadratic fit
    of the measured dots around it (:func:`~panelrectify.mapping.grid.fill_missing`); other
    missing dots (e.g. a whole border row out of view) stay unfilled and every cell that touches
    one is invalid: its pixels are NaN in :meth:`dense_map` and in ``__call__``.

    *Edges.* A point outside the dot grid uses the nearest outer cell's bilinear map extended
    outwards (linear extrapolation), so the strip between the outermost dots and the panel border
    is covered and valid when the outer dots were measured or filled.

    References
    ----------
    The paper's "local parameters" (per-cell bilinear map through four dots).
    """

    def __init__(
        self,
        spec: DotGridSpec,
        grid_xy: np.ndarray,
        measured: np.ndarray,
        *,
        H_init: np.ndarray | None = None,
    ) -> None:
        self.spec = _grid.check_spec(spec)
        g = np.asarray(grid_xy, dtype=np.float64)
        if g.shape != (spec.rows, spec.cols, 2):
            raise InvalidInputError(
                f"grid_xy must have shape {(spec.rows, spec.cols, 2)}, got {g.shape}"
            )
        self.grid_xy = g.copy()
        self.grid_xy.setflags(write=False)
        self.measured = np.asarray(measured, dtype=bool).copy()
        if self.measured.shape != (spec.rows, spec.cols):
            raise InvalidInputError(
                f"measured must have shape {(spec.rows, spec.cols)}, got {self.measured.shape}"
            )
        self.support = np.isfinite(g).all(axis=2)
        self.cell_ok = _grid.cell_ok_from_support(self.support)
        self._coef = self._solve_cells(g)
        # for Newton's iterations only: invalid cells borrow the nearest valid cell's coefficients
        # (extrapolating that cell's bilinear map in its own local frame)
        self._ext_j = self._ext_i = None
        if self.cell_ok.any() and not self.cell_ok.all():
            from scipy.ndimage import distance_transform_edt

            _, (jj, ii) = distance_transform_edt(~self.cell_ok, return_indices=True)
            self._ext_j, self._ext_i = jj, ii
        if H_init is None:
            c = spec.dot_centers()[self.support.ravel()]
            H_init = _grid.fast_homography(c, g.reshape(-1, 2)[self.support.ravel()])
            if H_init is None:
                H_init = np.eye(3)
        self._H = Homography(H_init)

    # ------------------------------------------------------------------ estimation
    @classmethod
    def from_estimate(
        cls, spec: DotGridSpec, camera_xy: object, *, sigma: object = None
    ) -> "CellBilinearMap | FailedEstimation":
        """Build the per-cell map from measured dot positions.

        Parameters
        ----------
        spec : DotGridSpec
            The pattern; dot ``(i, j)`` has panel centre ``spec.dot_centers()[j * cols + i]``.
        camera_xy : (rows, cols, 2) array_like of float
            Measured camera (x, y) of every dot ((x, y), not numpy axis order), NaN where a dot
            was not found. Not modified.
        sigma : None, float or (rows, cols) array_like of float
            Accepted for protocol compatibility and validated; the bilinear map interpolates the
            dots exactly, so it does not use it.

        Returns
        -------
        CellBilinearMap or FailedEstimation
            Failure (falsy, with ``reason``) when no cell has four supported corners.
        """
        xy, measured, _ = _grid.check_dot_grid(spec, camera_xy, sigma)
        if not measured.any():
            return FailedEstimation("all dots are missing (NaN): nothing to build a map from")
        support = _grid.support_mask(measured)
        filled = _grid.fill_missing(xy, measured, support)
        support = np.isfinite(filled).all(axis=2)
        filled[~support] = np.nan
        if not _grid.cell_ok_from_support(support).any():
            return FailedEstimation(
                f"no cell of 4 neighbouring dots is measured ({int(measured.sum())} of "
                f"{spec.n_dots} dots found); a per-cell bilinear map needs at least one complete cell"
            )
        c = spec.dot_centers()[measured.ravel()]
        H = _grid.fast_homography(c, xy.reshape(-1, 2)[measured.ravel()])
        return cls(spec, filled, measured, H_init=H)

    def _solve_cells(self, g: np.ndarray) -> np.ndarray:
        """``(rows-1, cols-1, 4, 2)`` local coefficients a0..a3 for u and v, one batched solve."""
        # corners in local coordinates (s, t) = (-1,-1), (1,-1), (-1,1), (1,1)
        s = np.array([-1.0, 1.0, -1.0, 1.0])
        t = np.array([-1.0, -1.0, 1.0, 1.0])
        A = np.stack([np.ones(4), s, t, s * t], axis=1)
        b = np.stack([g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]], axis=2)  # (r-1, c-1, 4, 2)
        nc = b.shape[0] * b.shape[1]
        coef = np.linalg.solve(np.broadcast_to(A, (nc, 4, 4)), b.reshape(nc, 4, 2))
        return coef.reshape(b.shape)

    def coefficients(self) -> np.ndarray:
        """``(rows-1, cols-1, 8)``: the paper's c1…c8 per cell in panel coordinates.

        ``u = c1 x + c2 y + c3 x y + c4``, ``v = c5 x + c6 y + c7 x y + c8``; cell ``(j, i)`` has
        corners dots ``(i, j)`` … ``(i+1, j+1)``. NaN for invalid cells.
        """
        sp_ = self.spec
        hx, hy = sp_.pitch_x / 2, sp_.pitch_y / 2
        xc = sp_.origin_x + (np.arange(sp_.cols - 1) + 0.5) * sp_.pitch_x
        yc = sp_.origin_y + (np.arange(sp_.rows - 1) + 0.5) * sp_.pitch_y
        X, Y = np.meshgrid(xc, yc)
        a0, a1, a2, a3 = (self._coef[:, :, m, :] for m in range(4))
        # s = (x - X)/hx, t = (y - Y)/hy
        cx = a1 / hx - a3 * Y[..., None] / (hx * hy)
        cy = a2 / hy - a3 * X[..., None] / (hx * hy)
        cxy = a3 / (hx * hy)
        c0 = a0 - a1 * X[..., None] / hx - a2 * Y[..., None] / hy + a3 * (X * Y)[..., None] / (hx * hy)
        out = np.concatenate(
            [np.stack([cx[..., k], cy[..., k], cxy[..., k], c0[..., k]], axis=-1) for k in (0, 1)],
            axis=-1,
        )
        out[~self.cell_ok] = np.nan
        return out

    # ------------------------------------------------------------------ evaluation
    def _locate(
        self, p: np.ndarray, extend: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        sp_ = self.spec
        ci, _ = _grid.cell_index(p[:, 0], sp_.origin_x, sp_.pitch_x, sp_.cols)
        cj, _ = _grid.cell_index(p[:, 1], sp_.origin_y, sp_.pitch_y, sp_.rows)
        if extend and self._ext_j is not None:
            ci, cj = self._ext_i[cj, ci], self._ext_j[cj, ci]
        s = 2.0 * ((p[:, 0] - sp_.origin_x) / sp_.pitch_x - ci) - 1.0
        t = 2.0 * ((p[:, 1] - sp_.origin_y) / sp_.pitch_y - cj) - 1.0
        return ci, cj, s, t

    def __call__(self, panel_xy: object) -> np.ndarray:
        """Camera (x, y) of panel points ``(N, 2)`` (x, y); NaN in invalid cells or at NaN input."""
        return self._eval(as_points(panel_xy), masked=True)

    def _eval(self, p: np.ndarray, masked: bool = False) -> np.ndarray:
        out = np.full((len(p), 2), np.nan)
        ok = np.isfinite(p).all(axis=1)
        ci, cj, s, t = self._locate(np.where(ok[:, None], p, 0.0), extend=not masked)
        c = self._coef[cj, ci]  # (N, 4, 2)
        v = c[:, 0] + c[:, 1] * s[:, None] + c[:, 2] * t[:, None] + c[:, 3] * (s * t)[:, None]
        if masked:
            ok &= self.cell_ok[cj, ci]
        out[ok] = v[ok]
        return out

    def jacobian(self, panel_xy: object) -> np.ndarray:
        """``(N, 2, 2)`` d(camera)/d(panel) at panel points (one-sided at cell borders)."""
        p = as_points(panel_xy)
        ci, cj, s, t = self._locate(np.nan_to_num(p), extend=True)
        c = self._coef[cj, ci]
        hx, hy = self.spec.pitch_x / 2, self.spec.pitch_y / 2
        J = np.empty((len(p), 2, 2))
        J[:, :, 0] = (c[:, 1] + c[:, 3] * t[:, None]) / hx
        J[:, :, 1] = (c[:, 2] + c[:, 3] * s[:, None]) / hy
        J[~np.isfinite(p).all(axis=1)] = np.nan
        return J

    def inverse(self, camera_xy: object, *, tol: float = 1e-9, max_iter: int = 50) -> np.ndarray:
        """Panel (x, y) of camera points ``(N, 2)`` (x, y), by Newton's method.

        Starts from the inverse of the global homography of the dots. NaN where the iteration
        leaves the valid cells or does not converge to ``tol`` camera px.
        """
        q = as_points(camera_xy, "camera_xy")
        p = newton_inverse(self._eval, self.jacobian, self._H, q, tol=tol, max_iter=max_iter)
        # a solution on a cell border may land 1e-12 px on the invalid side: judge it rounded
        p[~_grid.points_valid(self.spec, self.cell_ok, np.round(p, 6))] = np.nan
        return p

    def dense_map(
        self, panel_shape: tuple[int, int], *, dtype: type = np.float32
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The inverse map for resampling: camera (x, y) of every panel pixel centre.

        Parameters
        ----------
        panel_shape : (int, int)
            ``(height, width)`` of the panel; pixel ``(row y, col x)`` has centre (x, y).
        dtype : numpy float dtype
            Output dtype of ``map_x`` and ``map_y`` (float32 for OpenCV ``remap``).

        Returns
        -------
        map_x, map_y : (H, W) ndarray of ``dtype``
            Camera x and y; NaN where ``valid`` is False.
        valid : (H, W) ndarray of bool
            True where the pixel's cell (the outer cells extended to the border) is supported.

        Notes
        -----
        Evaluated separably (linear interpolation of the dot grid along x, then along y), which
        equals the per-cell bilinear maps exactly (up to rounding).
        """
        h, w = _grid.check_panel_shape(panel_shape)
        dtype = _grid.check_float_dtype(dtype)
        (mx, my), valid = _grid.dense_linear(self.spec, self.grid_xy, self.cell_ok, (h, w), dtype)
        return mx, my, valid

    # ------------------------------------------------------------------ serialisation
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for a pickle-free ``.npz``: the (filled) dot grid and the measured mask."""
        return {"grid_xy": np.array(self.grid_xy), "measured": self.measured.copy(),
                "H_init": self._H.matrix.copy()}

    def params(self) -> dict[str, Any]:
        """JSON-able parameters (model kind and version)."""
        return {"model": "CellBilinearMap", "version": 1}

    @classmethod
    def from_arrays(
        cls, arrays: dict[str, np.ndarray], params: dict[str, Any], spec: DotGridSpec
    ) -> "CellBilinearMap":
        """Rebuild from :meth:`to_arrays` / :meth:`params` and the pattern spec."""
        check_params(params, "CellBilinearMap")
        try:
            return cls(spec, arrays["grid_xy"], arrays["measured"], H_init=arrays["H_init"])
        except KeyError as exc:
            raise InvalidInputError(f"CellBilinearMap arrays lack {exc}") from None

    def __repr__(self) -> str:
        s = self.spec
        return (
            f"CellBilinearMap({s.cols}x{s.rows} dots, pitch {s.pitch_x:g}x{s.pitch_y:g}, "
            f"{int(self.measured.sum())} measured, {int((self.support & ~self.measured).sum())} "
            f"filled, {int(self.cell_ok.sum())}/{self.cell_ok.size} cells valid)"
        )
