"""The compact map: a calibration's panel → camera map as bicubic patches plus per-row valid spans.

:class:`CompactMap` is what the rectify kernels evaluate where the pixels are — a few MB of plain
arrays instead of ~100 MB of dense tables: per cell of a rectilinear grid on the panel, the
polynomial ``Σ coef[j, i, c, p, q] · tx^p · ty^q`` (``tx = x - ox[i]``, ``ty = y - oy[j]``) for
camera x (``c = 0``) and y (``c = 1``); and per panel row the column spans where the model has
support (``support``) and where, in addition, the sample's 2×2 neighbourhood lies in the capture
(``spans``). Built from a model by :func:`~panelrectify.rectify.build.compact_map`; layout in
``docs/backends.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import DTypeLike

from ..errors import InvalidInputError
from ..io import as_points
from .backends import get_backend, resolve_backend_name
from .checks import check_apply, check_device_apply, is_device_array

__all__ = ["CompactMap", "Spans", "eval_patches"]


class Spans:
    """Column spans per panel row, CSR style: row ``r`` holds ``[lo, hi)`` for each
    ``lo, hi = spans[ptr[r]:ptr[r + 1]]``.

    Attributes
    ----------
    ptr : (H + 1,) ndarray of int64
    spans : (n, 2) ndarray of int64
        Sorted, disjoint, non-empty, within ``[0, W]``.
    """

    def __init__(self, ptr: np.ndarray, spans: np.ndarray, width: int) -> None:
        self.ptr = np.ascontiguousarray(ptr, dtype=np.int64)
        self.spans = np.ascontiguousarray(np.asarray(spans, dtype=np.int64).reshape(-1, 2))
        self.width = int(width)
        for a in (self.ptr, self.spans):
            a.setflags(write=False)

    @classmethod
    def from_mask(cls, mask: np.ndarray) -> "Spans":
        """The runs of True in each row of a boolean ``(H, W)`` mask."""
        m = np.asarray(mask, dtype=bool)
        h, w = m.shape
        pad = np.zeros((h, w + 2), dtype=np.int8)
        pad[:, 1:-1] = m
        d = np.diff(pad, axis=1)  # +1 where a run starts, -1 one past its end
        rs, lo = np.nonzero(d == 1)
        _, hi = np.nonzero(d == -1)
        ptr = np.zeros(h + 1, dtype=np.int64)
        np.cumsum(np.bincount(rs, minlength=h), out=ptr[1:])
        return cls(ptr, np.stack([lo, hi], axis=1), w)

    def mask(self) -> np.ndarray:
        """The boolean ``(H, W)`` mask (for tests and export; never on the rectify path)."""
        h = len(self.ptr) - 1
        d = np.zeros((h, self.width + 1), dtype=np.int8)
        rows = np.repeat(np.arange(h), np.diff(self.ptr))
        np.add.at(d, (rows, self.spans[:, 0]), 1)
        np.add.at(d, (rows, self.spans[:, 1]), -1)
        return np.cumsum(d, axis=1)[:, :-1] > 0

    def count(self) -> int:
        """Number of pixels covered."""
        return int((self.spans[:, 1] - self.spans[:, 0]).sum())

    @property
    def nbytes(self) -> int:
        return int(self.ptr.nbytes + self.spans.nbytes)


class CompactMap:
    """A panel → camera map as bicubic patches with per-row valid spans, evaluated in the kernel.

    Parameters
    ----------
    coef : (ncy, ncx, 2, 4, 4) array_like of float64
        ``coef[j, i, c, p, q]`` multiplies ``(x - ox[i])**p * (y - oy[j])**q`` in cell ``(j, i)``
        for camera coordinate ``c`` (0: x, 1: y). NaN in cells without support.
    ox, oy : (ncx,), (ncy,) array_like of float64
        Local origins of the cell columns / rows (panel px).
    bx, by : (ncx + 1,), (ncy + 1,) array_like of float64
        Cell borders (panel px, increasing): cell column ``i`` covers ``bx[i] <= x < bx[i + 1]``;
        the outer borders may be ±inf (the outer cells extend outwards).
    support : Spans
        Per panel row, where the model has support (the model's ``valid`` of ``dense_map``).
    panel_shape, camera_shape : (int, int)
        ``(height, width)`` of the output and of the captures.
    source : str
        What the patches represent (for ``repr`` and reports).

    Attributes
    ----------
    spans : Spans
        ``support`` where the sample's whole 2×2 neighbourhood lies in the capture
        (``0 <= x <= W - 1``, ``0 <= y <= H - 1``): the pixels a rectify writes.
    col_start : (ncx + 1,) ndarray of int64
        First panel column of each cell column (``ceil(bx)`` clipped to ``[0, W]``).
    col_cell, row_cell : (W,), (H,) ndarray of int64
        The cell column of each panel column, the cell row of each panel row.

    Examples
    --------
    A single affine patch ``x_cam = 2 x + 1``, ``y_cam = 2 y`` on a 4×3 panel:

    >>> c = np.zeros((1, 1, 2, 4, 4)); c[0, 0, 0, 0, 0] = 1; c[0, 0, 0, 1, 0] = 2; c[0, 0, 1, 0, 1] = 2
    >>> full = Spans.from_mask(np.ones((3, 4), bool))
    >>> m = CompactMap(c, [0.0], [0.0], [-np.inf, np.inf], [-np.inf, np.inf], full, (3, 4), (8, 10))
    >>> m.points([[1.5, 2.0]]).tolist()
    [[4.0, 4.0]]
    >>> img = np.arange(80, dtype=np.uint16).reshape(8, 10)
    >>> m.apply(img)[1].tolist()      # row 1 samples camera row 2: 20 + x_cam
    [21.0, 23.0, 25.0, 27.0]
    """

    def __init__(self, coef: Any, ox: Any, oy: Any, bx: Any, by: Any, support: Spans,
                 panel_shape: tuple[int, int], camera_shape: tuple[int, int], *,
                 source: str = "patches") -> None:
        self.coef = np.ascontiguousarray(coef, dtype=np.float64)
        self.ox = np.ascontiguousarray(ox, dtype=np.float64)
        self.oy = np.ascontiguousarray(oy, dtype=np.float64)
        self.bx = np.ascontiguousarray(bx, dtype=np.float64)
        self.by = np.ascontiguousarray(by, dtype=np.float64)
        ncy, ncx = self.coef.shape[:2]
        if (self.coef.shape[2:] != (2, 4, 4) or self.ox.shape != (ncx,) or self.oy.shape != (ncy,)
                or self.bx.shape != (ncx + 1,) or self.by.shape != (ncy + 1,)):
            raise InvalidInputError(
                f"compact map arrays disagree: coef {self.coef.shape} (expected (ncy, ncx, 2, 4, 4)),"
                f" ox {self.ox.shape}, oy {self.oy.shape}, bx {self.bx.shape}, by {self.by.shape}"
            )
        if not (np.all(np.diff(self.bx) > 0) and np.all(np.diff(self.by) > 0)):
            raise InvalidInputError("compact map cell borders bx, by must be strictly increasing")
        self.panel_shape = (int(panel_shape[0]), int(panel_shape[1]))
        self.camera_shape = (int(camera_shape[0]), int(camera_shape[1]))
        hp, wp = self.panel_shape
        if self.camera_shape[0] * self.camera_shape[1] >= 2**31:
            raise InvalidInputError(
                f"a camera of {self.camera_shape[1]}x{self.camera_shape[0]} px (width x height) has "
                f"2**31 pixels or more; the rectify kernels index the capture with int32: split it"
            )
        if len(support.ptr) != hp + 1 or support.width != wp:
            raise InvalidInputError(
                f"support spans are for {len(support.ptr) - 1} rows of {support.width} px, the "
                f"panel is {wp}x{hp} px (width x height)"
            )
        self.support = support
        self.source = source
        self.col_start = np.clip(np.ceil(self.bx), 0, wp).astype(np.int64)
        row_start = np.clip(np.ceil(self.by), 0, hp).astype(np.int64)
        self.col_cell = np.repeat(np.arange(ncx, dtype=np.int64), np.diff(self.col_start))
        self.row_cell = np.repeat(np.arange(ncy, dtype=np.int64), np.diff(row_start))
        # the kernels' layout: (ncy, 2, 4, 4, ncx), one cell row's coefficients contiguous per
        # term, so a row's polynomials for every cell are one vectorised loop (_row_polys)
        self.row_coef = np.ascontiguousarray(np.moveaxis(self.coef, 1, -1))
        self.col_x = np.arange(wp, dtype=np.float64)  # the kernels read t = x - ox from it
        for a in (self.coef, self.row_coef, self.col_x, self.ox, self.oy, self.bx, self.by,
                  self.col_start, self.col_cell, self.row_cell):
            a.setflags(write=False)
        self.spans = self._inside_spans(self.camera_shape[1] - 1.0, self.camera_shape[0] - 1.0)
        self.n_valid = self.spans.count()

    # ------------------------------------------------------------------ kernels' arguments
    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """``(row_coef, ox, oy, col_x, col_start, col_cell, row_cell)``: the patch arrays every
        CPU kernel takes (``row_coef`` is :attr:`coef` as ``(ncy, 2, 4, 4, ncx)``, ``col_x`` the
        panel columns as float64)."""
        return (self.row_coef, self.ox, self.oy, self.col_x, self.col_start, self.col_cell,
                self.row_cell)

    def _inside_spans(self, xhi: float, yhi: float) -> Spans:
        from ._compact_kernels import inside_runs

        hp, wp = self.panel_shape
        sup = self.support
        counts = np.zeros(hp, dtype=np.int64)
        room = 8
        while True:  # rows rarely hold more than a few runs; retry with more room if one does
            runs = np.empty((hp, room, 2), dtype=np.int64)
            inside_runs(*self.kernel_args(), sup.ptr, sup.spans, xhi, yhi, runs, counts)
            if (counts >= 0).all():
                break
            room = min(8 * room, wp + 1)
        ptr = np.zeros(hp + 1, dtype=np.int64)
        np.cumsum(counts, out=ptr[1:])
        keep = np.arange(room)[None, :] < counts[:, None]
        return Spans(ptr, runs[keep], wp)

    @property
    def nbytes(self) -> int:
        """Bytes held by the compact form's arrays."""
        arrays = (self.coef, self.row_coef, self.col_x, self.ox, self.oy, self.bx, self.by,
                  self.col_start, self.col_cell, self.row_cell)
        return int(sum(a.nbytes for a in arrays) + self.support.nbytes + self.spans.nbytes)

    def __repr__(self) -> str:
        hp, wp = self.panel_shape
        hc, wc = self.camera_shape
        ncy, ncx = self.coef.shape[:2]
        return (f"CompactMap(panel {wp}x{hp} px <- camera {wc}x{hc} px (width x height), "
                f"{ncx}x{ncy} cells of {self.source}, {self.n_valid / (hp * wp):.1%} of panel "
                f"pixels valid, {self.nbytes / 1e6:.1f} MB)")

    # ------------------------------------------------------------------ points
    def _cells(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _cells(self.bx, self.by, p)

    def points(self, points: Any, *, chunk: int = 65536) -> np.ndarray:
        """Camera (x, y) of panel points ``(N, 2)`` (x, y), not numpy axis order; float64.

        Evaluated directly (Horner) in float64 from the cell that holds each point (the outer
        cells extend outwards), with the kernels' expression, so that at pixel centres it is
        bit-identical to what they sample; NaN for NaN input and in cells without support.
        """
        return eval_patches(self.coef, self.ox, self.oy, self.bx, self.by, as_points(points),
                            chunk=chunk)

    def jacobian(self, points: Any) -> np.ndarray:
        """``(N, 2, 2)`` d(camera)/d(panel) at panel points (x, y), from the patches (analytic)."""
        p = as_points(points)
        ok = np.isfinite(p).all(axis=1)
        qq = np.where(ok[:, None], p, 0.0)
        i, j = self._cells(qq)
        tx = qq[:, 0] - self.ox[i]
        ty = qq[:, 1] - self.oy[j]
        c = self.coef[j, i]  # (n, 2, 4, 4)
        k = np.arange(4.0)
        px = tx[:, None] ** k  # (n, 4)
        py = ty[:, None] ** k
        dpx = np.concatenate([np.zeros((len(p), 1)), k[1:] * px[:, :3]], axis=1)
        dpy = np.concatenate([np.zeros((len(p), 1)), k[1:] * py[:, :3]], axis=1)
        J = np.empty((len(p), 2, 2))
        J[:, :, 0] = np.einsum("ncpq,np,nq->nc", c, dpx, py)
        J[:, :, 1] = np.einsum("ncpq,np,nq->nc", c, px, dpy)
        J[~ok] = np.nan
        return J

    def area_map(self) -> np.ndarray:
        """``|det J|`` on the panel grid ``(H, W)`` float64: the camera area (px²) of each panel
        pixel's image, from the patches (analytic, as :meth:`jacobian`); NaN outside the support.

        What a luminance measurement divides a pixel's light in the camera by (``docs/measure.md``).
        """
        from ._compact_kernels import area_rows

        hp, wp = self.panel_shape
        out = np.empty((hp, wp))
        area_rows(self.coef, self.ox, self.oy, self.col_cell, self.row_cell, self.support.ptr,
                  self.support.spans, out)
        return out

    def valid_points(self, points: Any) -> np.ndarray:
        """``(N,)`` bool: the points' nearest panel pixels have model support."""
        p = as_points(points)
        hp, wp = self.panel_shape
        ok = np.isfinite(p).all(axis=1)
        r = np.rint(np.where(ok, p[:, 1], -1)).astype(np.int64)
        x = np.rint(np.where(ok, p[:, 0], -1)).astype(np.int64)
        ok &= (r >= 0) & (r < hp) & (x >= 0) & (x < wp)
        sup = self.support
        rows = np.repeat(np.arange(hp, dtype=np.int64), np.diff(sup.ptr))
        keys = rows * (wp + 1) + sup.spans[:, 0]  # increasing: rows ascend, spans sorted in a row
        k = np.searchsorted(keys, r * (wp + 1) + x, side="right") - 1
        kk = np.clip(k, 0, max(len(keys) - 1, 0))
        if len(keys) == 0:
            return np.zeros(len(p), dtype=bool)
        return ok & (k >= 0) & (rows[kk] == r) & (x < sup.spans[kk, 1])

    # ------------------------------------------------------------------ dense (export only)
    def dense_map(self, *, dtype: DTypeLike = np.float32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(map_x, map_y, valid)`` on the panel grid ``(H, W)``: the patches at every pixel of
        the support (NaN elsewhere), for export (OpenCV maps, ``export-map``); not used to
        rectify. ``dtype`` float32 (default) or float64."""
        from ._compact_kernels import dense_rows

        dt = np.dtype(dtype)
        if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise InvalidInputError(f"dtype must be float32 or float64 for a dense map, got {dtype!r}")
        hp, wp = self.panel_shape
        mx = np.empty((hp, wp), dtype=dt)
        my = np.empty((hp, wp), dtype=dt)
        valid = np.empty((hp, wp), dtype=bool)
        dense_rows(*self.kernel_args(), self.support.ptr, self.support.spans, mx, my, valid)
        return mx, my, valid

    # ------------------------------------------------------------------ rectify
    def apply(self, image: Any, *, out: Any | None = None, fill: float | None = None,
              dtype: DTypeLike = np.float32, backend: str = "auto") -> Any:
        """Rectify one capture: the exact bilinear sample at the map, evaluated in the kernel.

        Parameters
        ----------
        image : (H_camera, W_camera) or (H_camera, W_camera, C) array of uint8, uint16 or float32
            The capture (a numpy array, or a C-contiguous CUDA device array: CuPy, PyTorch, numba,
            anything with ``__cuda_array_interface__``); colour images are resampled per channel.
            Never modified or converted (a non-contiguous numpy view is copied once).
        out : (H_panel, W_panel[, C]) array of ``dtype``, optional
            Where to write the result (returned); a device array when ``image`` is one.
        fill : float or int, optional
            Value outside :attr:`spans`: NaN for float32 output, 0 for uint16 (any integer in
            [0, 65535]).
        dtype : {numpy.float32, numpy.uint16}
            float32: the float64 bilinear value rounded once; uint16: rounded to the nearest
            integer (ties to even), clipped, NaN → 0.
        backend : {"auto", "numba", "cuda", "reference"}
            A backend that evaluates the compact form. ``"auto"``: ``"cuda"`` where a GPU is
            there (:func:`~panelrectify.rectify.device.gpu_available`) or the image is a device
            array, else ``"numba"``. Backends that need dense maps (``"opencv"``) go through
            :meth:`Calibration.remapper <panelrectify.calibration.Calibration.remapper>`.

        Returns
        -------
        (H_panel, W_panel[, C]) array of ``dtype``
            A numpy array; for a device ``image`` a device array (``out``, or a new numba device
            array that CuPy and PyTorch take without a copy).

        Raises
        ------
        InvalidInputError
            Wrong image type, dtype or size; bad ``out``, ``fill``, ``dtype`` or ``backend``; a
            device array with a backend other than ``"cuda"``.
        """
        if is_device_array(image) or is_device_array(out):
            return self._apply_device(image, out, fill, dtype, backend)
        img, out, fill_value = check_apply(image, out, fill, dtype, camera_shape=self.camera_shape,
                                           panel_shape=self.panel_shape)
        name = resolve_backend_name(backend, compact=True)
        impl = get_backend(name)
        if not hasattr(impl, "remap_compact"):
            raise InvalidInputError(
                f"backend={name!r} resamples dense maps only; use Calibration.remapper().apply("
                f"..., backend={name!r}) or a compact backend ('numba', 'cuda', 'reference')"
            )
        impl.remap_compact(self, img, out, float(fill_value))
        return out

    def _apply_device(self, image: Any, out: Any, fill: float | None, dtype: DTypeLike,
                      backend: str) -> Any:
        if backend not in ("auto", "cuda"):
            raise InvalidInputError(
                f"image or out is a CUDA device array, which backend={backend!r} cannot read; use "
                f"backend='cuda' (or 'auto'), or copy it to the host first"
            )
        img, out, fill_value, out_dtype = check_device_apply(
            image, out, fill, dtype, camera_shape=self.camera_shape, panel_shape=self.panel_shape,
            what="CompactMap")
        impl = get_backend("cuda")
        return impl.remap_compact_device(self, img, out, float(fill_value), out_dtype)  # type: ignore[attr-defined]


def _cells(bx: np.ndarray, by: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = np.searchsorted(bx[1:-1], p[:, 0], side="right")
    j = np.searchsorted(by[1:-1], p[:, 1], side="right")
    return i, j


def eval_patches(coef: np.ndarray, ox: np.ndarray, oy: np.ndarray, bx: np.ndarray, by: np.ndarray,
                 p: np.ndarray, *, chunk: int = 65536) -> np.ndarray:
    """The patches (layout of :class:`CompactMap`) at points ``p (N, 2)`` (x, y): ``(N, 2)``."""
    out = np.full((len(p), 2), np.nan)
    for s in range(0, len(p), chunk):
        q = p[s : s + chunk]
        ok = np.isfinite(q).all(axis=1)
        qq = np.where(ok[:, None], q, 0.0)
        i, j = _cells(bx, by, qq)
        tx = qq[:, 0] - ox[i]
        ty = qq[:, 1] - oy[j]
        c = coef[j, i]  # (n, 2, 4, 4)
        b = c[..., 3] * ty[:, None, None]
        for m in (2, 1):
            b = (b + c[..., m]) * ty[:, None, None]
        b = b + c[..., 0]  # (n, 2, 4): the row polynomial in tx
        v = b[..., 3] * tx[:, None]
        for m in (2, 1):
            v = (v + b[..., m]) * tx[:, None]
        v = v + b[..., 0]
        v[~ok] = np.nan
        out[s : s + chunk] = v
    return out
