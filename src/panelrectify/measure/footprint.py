"""Footprints of panel pixels in the camera: where the calibration puts each panel pixel (or one
colour's sub-pixel of it, :func:`at_subpixels`) and how much of its light each camera pixel in a
small window receives (from a :class:`~.psf.PixelPSF`).

It also owns the splat (the model frame ``M = Σ f_p F_p``) and the blocks of source rows that let it
run in parallel without write conflicts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from ..errors import InvalidInputError
from . import _kernels as K
from .psf import PixelPSF

__all__ = ["Footprints", "PanelGeometry", "panel_geometry", "at_subpixels", "buffer", "footprints",
           "row_blocks"]


@dataclass(frozen=True, eq=False)
class PanelGeometry:
    """Camera position of every panel pixel centre from the calibration's compact map.

    Attributes
    ----------
    map_x, map_y : (H_panel, W_panel) ndarray of float64
        Camera (x, y) of panel pixel centres, NaN outside the model's support.
    valid : (H_panel, W_panel) ndarray of bool
        The model has support there (``compact_map().support``).
    in_view : (H_panel, W_panel) ndarray of bool
        ``valid`` and the position inside the capture (``-0.5 <= x <= W - 0.5``, same for y).
    camera_shape : (int, int)
    frame_warp : callable, optional
        ``frame_warp(k, xy) -> xy``: where sparse frame ``k``'s pixels really are, given the map's
        camera ``(N, 2)`` (x, y) (:meth:`~.register.Registration.warp`); None: where the map says.
    common_warp : callable, optional
        ``common_warp(map_x, map_y, valid, camera_shape) -> (map_x, map_y, in_view)``: where the
        frames' pixels are on the whole (:meth:`~.register.Registration.mean_warp_maps`), for what
        reads all frames at one position.
    """

    map_x: np.ndarray
    map_y: np.ndarray
    valid: np.ndarray
    in_view: np.ndarray
    camera_shape: tuple[int, int]
    frame_warp: Any = None
    common_warp: Any = None

    @property
    def panel_shape(self) -> tuple[int, int]:
        return self.map_x.shape  # type: ignore[return-value]


def panel_geometry(calib: Any, subpixel: dict[str, np.ndarray] | None = None) -> PanelGeometry:
    """:class:`PanelGeometry` of a :class:`~panelrectify.calibration.Calibration` (or anything with
    ``compact_map()`` and ``camera_shape``): the compact map evaluated at every panel pixel.

    ``subpixel``: one colour's sub-pixels (:meth:`~panelrectify.layout.Layout.geometry`: ``dx``,
    ``dy`` offsets from the pixel centres in pitches, ``has``): the map at ``(x + dx, y + dy)``
    instead (a second-order expansion from the map's central differences: within ~1e-6 camera px of
    the map itself), and not valid where the pixel has no sub-pixel of that colour.
    """
    cm = calib.compact_map()
    mx, my, valid = cm.dense_map(dtype=np.float64)
    if subpixel is not None:
        dx = np.nan_to_num(np.asarray(subpixel["dx"], np.float64))
        dy = np.nan_to_num(np.asarray(subpixel["dy"], np.float64))
        mx, my = _shifted(mx, dx, dy), _shifted(my, dx, dy)
        valid = valid & np.asarray(subpixel["has"], bool) & np.isfinite(mx) & np.isfinite(my)
    H, W = cm.camera_shape
    with np.errstate(invalid="ignore"):
        inside = (mx >= -0.5) & (mx <= W - 0.5) & (my >= -0.5) & (my <= H - 0.5)
    return PanelGeometry(mx, my, valid, valid & inside, (int(H), int(W)))


def _shifted(m: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """``m`` at an offset ``(dx, dy)`` (pixels) from each pixel: its second-order Taylor expansion
    from central differences (second-order one-sided at the edges); ``m`` itself where the offset
    is 0 (no NaN from a neighbour outside the support there)."""
    gy, gx = np.gradient(m, edge_order=2)
    gyy = np.gradient(gy, axis=0, edge_order=2)
    gxx = np.gradient(gx, axis=1, edge_order=2)
    gxy = np.gradient(gx, axis=0, edge_order=2)
    out = m + dx * gx + dy * gy + 0.5 * (dx * dx * gxx + dy * dy * gyy) + dx * dy * gxy
    return np.where((dx == 0) & (dy == 0), m, out)


def at_subpixels(m: np.ndarray, subpixel: dict[str, np.ndarray]) -> np.ndarray:
    """A smooth ``(H_panel, W_panel)`` map of the panel grid (e.g. ``CompactMap.area_map()``, the
    camera area of a pixel's image) evaluated at one colour's sub-pixels, ``(x + dx, y + dy)``
    (:meth:`~panelrectify.layout.Layout.geometry`), by the expansion :func:`panel_geometry` uses;
    float64, NaN where the pixel has no sub-pixel of the colour."""
    dx = np.nan_to_num(np.asarray(subpixel["dx"], np.float64))
    dy = np.nan_to_num(np.asarray(subpixel["dy"], np.float64))
    return np.where(np.asarray(subpixel["has"], bool), _shifted(np.asarray(m, np.float64), dx, dy), np.nan)


@dataclass(frozen=True, eq=False)
class Footprints:
    """Footprints of ``N`` sources, grouped in rows.

    Attributes
    ----------
    position : (N, 2) ndarray of float64
        Camera (x, y) of each source's centre, (x, y), not numpy axis order.
    values : (N, K, K) ndarray of float32
        ``values[i, l, k]``: fraction of source ``i``'s light in camera pixel
        ``(origin[i, 0] + k, origin[i, 1] + l)``; each window sums to 1.
    origin : (N, 2) ndarray of int64
        Camera (x, y) of each window's top-left pixel.
    inside : (N,) ndarray of float64
        Fraction of each window's light inside the frame.
    row_ptr : (R + 1,) ndarray of int64
        Sources of row ``r`` are ``row_ptr[r]:row_ptr[r + 1]`` (panel rows: their camera rows
        increase with ``r``).
    classes : (starts, [even, odd])
        Blocks of whole rows (sources ``starts[b]:starts[b + 1]``) and the two passes of blocks the
        splat runs in parallel (no two blocks of a pass share a camera row).
    camera_shape : (int, int)
    """

    position: np.ndarray
    values: np.ndarray
    origin: np.ndarray
    inside: np.ndarray
    row_ptr: np.ndarray
    classes: tuple[np.ndarray, list[np.ndarray]]
    camera_shape: tuple[int, int]

    @property
    def n(self) -> int:
        return int(self.values.shape[0])

    def splat(self, flux: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The model frame ``Σ flux_i F_i`` (float32 ``camera_shape``; added to ``out`` if given).
        Non-finite fluxes are skipped."""
        if out is None:
            out = np.zeros(self.camera_shape, np.float32)
        f = np.ascontiguousarray(flux, dtype=np.float64)
        if f.shape != (self.n,):
            raise InvalidInputError(f"flux must be ({self.n},), got {f.shape}")
        starts, passes = self.classes
        for blocks in passes:
            if len(blocks):
                K.splat_blocks(self.values, self.origin, f, starts, blocks, out)
        return out


def buffer(work: dict[str, Any] | None, name: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    """An uninitialised array of ``shape``: a view of ``work[name]`` (grown when too small, kept
    for the next call) or, without ``work``, a new one."""
    n = int(np.prod(shape))
    if work is None:
        return np.empty(shape, dtype)
    buf = work.get(name)
    if buf is None or buf.dtype != np.dtype(dtype) or buf.size < n:
        buf = work[name] = np.empty(max(n, 1), dtype)
    return buf[:n].reshape(shape)


def row_blocks(origin: np.ndarray, row_ptr: np.ndarray, K_: int, n_blocks: int
            ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Cut the rows into up to ``n_blocks`` blocks of whole rows, about equal in sources, such that
    blocks two apart never share a camera row; returns ``(source starts per block, [even, odd])``
    (a single block, serial, where the rows do not allow it)."""
    N = int(row_ptr[-1])
    one = (np.array([0, N], np.int64), [np.array([0], np.int64), np.array([], np.int64)])
    if N == 0:
        return one
    y0 = origin[:, 1]
    nb = int(n_blocks)
    while nb >= 2:
        cuts = np.searchsorted(row_ptr, np.linspace(0, N, nb + 1)[1:-1])
        st = np.unique(np.concatenate([[0], row_ptr[cuts], [N]])).astype(np.int64)
        nblk = len(st) - 1
        lo = np.array([y0[st[b]:st[b + 1]].min() for b in range(nblk)])
        hi = np.array([y0[st[b]:st[b + 1]].max() + K_ - 1 for b in range(nblk)])
        if nblk >= 2 and np.all(lo[2:] > hi[:-2]) and np.all(np.diff(lo) >= 0):
            ids = np.arange(nblk, dtype=np.int64)
            return st, [ids[0::2], ids[1::2]]
        nb //= 2
    return one


def footprints(position: np.ndarray, psf: PixelPSF, row_ptr: np.ndarray | None = None, *,
               tile: int = 128, work: dict[str, Any] | None = None) -> Footprints:
    """Footprints of sources at camera ``position`` ``(N, 2)`` (x, y), not numpy axis order.

    ``row_ptr`` groups the sources in rows of ascending camera y (default: all in one row,
    splatted serially). The PSF's tables are blended per ``tile`` px tile and interpolated bilinearly in the
    sub-pixel phase; each window is renormalised to sum 1. ``work``: a dict kept from call to
    call whose buffers the arrays are views of (valid until the next call with it): frame after
    frame, the pages of a few hundred MB are not faulted in again.
    """
    p = np.ascontiguousarray(position, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or not np.isfinite(p).all():
        raise InvalidInputError(f"position must be a finite (N, 2) array, got shape {p.shape}")
    N = len(p)
    R, O = psf.radius, psf.oversample
    Kw = 2 * R + 1
    H, W = psf.camera_shape
    vals = buffer(work, "fp_values", (N, Kw, Kw), np.float32)
    org = buffer(work, "fp_origin", (N, 2), np.int64)
    inside = buffer(work, "fp_inside", (N,), np.float64)
    if N:
        K.eval_footprints(p[:, 0].copy(), p[:, 1].copy(), psf.polyphase_tiles(tile),
                          psf.polyphase_sums(tile), float(tile), R, O, H, W, vals, org, inside)
    if row_ptr is None:
        row_ptr = np.array([0, N], dtype=np.int64)
    row_ptr = np.ascontiguousarray(row_ptr, dtype=np.int64)
    nb = 4 * max(int(numba.get_num_threads()), 1)
    return Footprints(p, vals, org, inside, row_ptr, row_blocks(org, row_ptr, Kw, nb), (H, W))
