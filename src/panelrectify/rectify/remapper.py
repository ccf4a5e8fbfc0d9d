"""The :class:`Remapper`: a dense panel → camera map, prepared once, applied to many captures."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from ..errors import InvalidInputError
from .backends import get_backend, resolve_backend_name
from .checks import as_fill, as_out_dtype, check_apply  # the two re-exported (public here before)

__all__ = ["Remapper", "as_fill", "as_out_dtype"]

BackendName = Literal["auto", "numba", "reference", "opencv"]


class Remapper:
    """Resample camera captures onto the panel pixel grid through a dense map, bilinearly.

    Built once from a dense map (see ``docs/conventions.md``); :meth:`apply` then rectifies each
    capture in one pass.

    Parameters
    ----------
    map_x, map_y : (H_panel, W_panel) array_like of float32 or float64
        For each panel pixel, the camera (x, y) to sample — (x, y), not numpy axis order — with
        pixel centres at integer coordinates. NaN where there is no source.
    valid : (H_panel, W_panel) array_like of bool, or None
        Where the map has a source. ``None`` means "wherever the map is finite".
    camera_shape : tuple of int
        ``(height, width)`` of the camera images this map samples.

    Attributes
    ----------
    panel_shape, camera_shape : tuple of int
        ``(height, width)`` of the output and of the input.
    valid : (H_panel, W_panel) ndarray of bool, read-only
        The *effective* mask: the given ``valid``, and the map finite, and the sample's whole 2×2
        neighbourhood inside the camera image.
    n_outside : int
        Pixels marked valid with a finite map whose sample leaves the image (now invalid).
    base_index : (H_panel, W_panel) ndarray of int32
        Flat index ``y0 * W_camera + x0`` of each sample's top-left neighbour (0 where invalid).
    frac_x, frac_y : (H_panel, W_panel) ndarray of float32
        The exact fractional offsets ``x - x0``, ``y - y0`` in [0, 1] (0 where invalid).

    Notes
    -----
    Bilinear interpolation of the four pixels around ``(x, y)``:
    ``v = (1-fy) [(1-fx) I[y0,x0] + fx I[y0,x0+1]] + fy [(1-fx) I[y0+1,x0] + fx I[y0+1,x0+1]]``,
    ``x0 = floor(x)`` (clamped to ``W - 2``, so ``x = W - 1`` is inside with ``fx = 1``).

    **Edges.** A sample is used only when ``0 <= x <= W_camera - 1`` and
    ``0 <= y <= H_camera - 1``, i.e. when its whole 2×2 neighbourhood lies in the image; samples
    closer than one pixel centre to the outside (including the outer half-pixel rim
    ``[-0.5, 0)``) are *treated as invalid* and get the fill value — no clamping, no blending
    with a border colour (OpenCV's BORDER_CONSTANT would blend them with 0).

    For a float64 map the fractional offsets are taken from the float64 values before rounding
    to float32 (error ≤ 3e-8 px), which is more exact than first rounding the map to float32.

    Examples
    --------
    >>> import numpy as np
    >>> yy, xx = np.mgrid[0:3, 0:4].astype(np.float32)
    >>> r = Remapper(xx * 2 + 0.5, yy * 2 + 0.25, None, (8, 10))
    >>> img = np.arange(80, dtype=np.uint16).reshape(8, 10)
    >>> r.apply(img, backend="reference")[0].tolist()
    [3.0, 5.0, 7.0, 9.0]
    >>> r.apply(img, dtype=np.uint16, backend="reference")[2].tolist()
    [43, 45, 47, 49]
    """

    def __init__(
        self,
        map_x: ArrayLike,
        map_y: ArrayLike,
        valid: ArrayLike | None,
        camera_shape: tuple[int, int],
    ) -> None:
        mx = _as_map(map_x, "map_x")
        my = _as_map(map_y, "map_y")
        if mx.shape != my.shape:
            raise InvalidInputError(
                f"map_x has shape {mx.shape} but map_y has shape {my.shape}; both must be "
                f"(H_panel, W_panel)"
            )
        if valid is None:
            v = np.ones(mx.shape, dtype=bool)
        else:
            v = np.asarray(valid)
            if v.dtype != np.bool_ or v.shape != mx.shape:
                raise InvalidInputError(
                    f"valid must be a boolean array of the map's shape {mx.shape}, got "
                    f"{v.dtype} of shape {v.shape}"
                )
        hc, wc = _as_shape(camera_shape)
        if hc * wc >= 2**31 - 1:
            raise InvalidInputError(
                f"camera_shape {camera_shape} has {hc * wc} pixels; at most 2**31 - 2 are supported"
            )
        self.panel_shape: tuple[int, int] = (int(mx.shape[0]), int(mx.shape[1]))
        self.camera_shape: tuple[int, int] = (hc, wc)

        with np.errstate(invalid="ignore"):
            inside = (mx >= 0) & (mx <= wc - 1) & (my >= 0) & (my <= hc - 1)  # False for NaN
        finite = np.isfinite(mx) & np.isfinite(my)
        eff = v & inside
        self.n_outside = int((v & finite & ~inside).sum())
        mx0 = np.where(eff, mx, 0)
        my0 = np.where(eff, my, 0)
        x0 = np.minimum(np.floor(mx0), wc - 2)
        y0 = np.minimum(np.floor(my0), hc - 2)
        # x - x0 is exact in the map's precision; for float64 maps the float32 rounding of the
        # offset is ≤ 3e-8 px.
        self.frac_x = (mx0 - x0).astype(np.float32)
        self.frac_y = (my0 - y0).astype(np.float32)
        self.base_index = (y0.astype(np.int64) * wc + x0.astype(np.int64)).astype(np.int32)
        eff.setflags(write=False)
        self.valid = eff
        self.n_valid = int(eff.sum())
        rows, cols = np.nonzero(~eff)
        self._fill_rows = rows.astype(np.intp)
        self._fill_cols = cols.astype(np.intp)
        for a in (self.frac_x, self.frac_y, self.base_index):
            a.setflags(write=False)
        self._states: dict[str, Any] = {}

    def __repr__(self) -> str:
        hp, wp = self.panel_shape
        hc, wc = self.camera_shape
        frac = self.n_valid / (hp * wp)
        return (
            f"Remapper(panel {wp}x{hp} px <- camera {wc}x{hc} px (width x height), "
            f"{frac:.1%} of panel pixels valid)"
        )

    def sample_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera (x, y) each valid panel pixel samples: float64 ``(H, W)``, NaN elsewhere.

        Rebuilt from :attr:`base_index` and the fractions; for a float32 map this is the map itself.
        """
        wc = self.camera_shape[1]
        x = (self.base_index % wc).astype(np.float64) + self.frac_x
        y = (self.base_index // wc).astype(np.float64) + self.frac_y
        x[~self.valid] = np.nan
        y[~self.valid] = np.nan
        return x, y

    def apply(
        self,
        image: np.ndarray,
        *,
        out: np.ndarray | None = None,
        fill: float | None = None,
        dtype: DTypeLike = np.float32,
        backend: BackendName | str = "auto",
    ) -> np.ndarray:
        """Rectify one capture: sample ``image`` at the map, bilinearly, in one pass.

        Parameters
        ----------
        image : (H_camera, W_camera) or (H_camera, W_camera, C) ndarray of uint8, uint16 or float32
            The capture; colour images are resampled per channel. It is never modified and
            never converted as a whole (a non-contiguous view is copied once).
        out : (H_panel, W_panel[, C]) ndarray of ``dtype``, optional
            Where to write the result (returned).
        fill : float or int, optional
            The value of pixels outside :attr:`valid`. Default: NaN for float32 output, 0 for
            uint16 output; for uint16 output it must be an integer in [0, 65535].
        dtype : {numpy.float32, numpy.uint16}
            Output dtype. float32 is the exact bilinear value (one float64 computation, rounded
            once to float32); uint16 is that value rounded to the nearest integer (ties to even)
            and clipped to [0, 65535] (a NaN input pixel gives 0).
        backend : {"auto", "numba", "reference", "opencv"}
            ``"auto"`` is ``"numba"`` when numba imports, else ``"reference"``.

        Returns
        -------
        (H_panel, W_panel[, C]) ndarray of ``dtype``

        Raises
        ------
        InvalidInputError
            Wrong image type, dtype or size; bad ``out``, ``fill``, ``dtype`` or ``backend``.
        """
        img, out, fill_value = check_apply(image, out, fill, dtype, camera_shape=self.camera_shape,
                                           panel_shape=self.panel_shape)
        name = resolve_backend_name(backend)
        impl = get_backend(name)
        if name not in self._states:
            self._states[name] = impl.prepare(self)
        impl.remap(self, self._states[name], img, out)
        if self._fill_rows.size:
            out[self._fill_rows, self._fill_cols] = fill_value
        return out


def _as_map(a: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype not in (np.float32, np.float64):
        raise InvalidInputError(f"{name} must be float32 or float64, got {arr.dtype}")
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InvalidInputError(
            f"{name} must be a 2-D (H_panel, W_panel) array, got shape {arr.shape}"
        )
    return arr


def _as_shape(shape: object) -> tuple[int, int]:
    try:
        h, w = (int(s) for s in shape)  # type: ignore[attr-defined]
        ok = (h, w) == tuple(shape) and h >= 2 and w >= 2  # type: ignore[arg-type]
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InvalidInputError(
            f"camera_shape must be (height, width) of at least 2x2 px, got {shape!r}"
        )
    return h, w
