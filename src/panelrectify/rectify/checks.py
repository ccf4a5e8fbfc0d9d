"""Argument checks shared by the resamplers (:class:`Remapper`, :class:`CompactMap`) and
:func:`rectify_files`: output dtype, fill value, ``out`` array, camera image."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import DTypeLike

from ..errors import InvalidInputError

__all__ = ["IMAGE_DTYPES", "as_fill", "as_out_dtype", "check_apply", "check_camera_image", "check_out"]

IMAGE_DTYPES = (np.uint8, np.uint16, np.float32)
_OUT_DTYPES = (np.float32, np.uint16)


def as_out_dtype(dtype: DTypeLike) -> np.dtype:
    """``dtype`` as float32 or uint16, else :class:`InvalidInputError`."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt is None or dt.type not in _OUT_DTYPES:
        raise InvalidInputError(f"dtype must be numpy.float32 or numpy.uint16, got {dtype!r}")
    return dt


def as_fill(fill: float | None, dt: np.dtype) -> float | int:
    """The fill value for output dtype ``dt`` (default NaN / 0); an integer in [0, 65535] for uint16."""
    if dt == np.float32:
        if fill is None:
            return math.nan
        try:
            return float(fill)
        except (TypeError, ValueError):
            raise InvalidInputError(f"fill must be a number, got {fill!r}") from None
    if fill is None:
        return 0
    try:
        f = float(fill)
    except (TypeError, ValueError):
        f = math.nan
    if not (math.isfinite(f) and f == int(f) and 0 <= f <= 65535):
        raise InvalidInputError(
            f"fill={fill!r} cannot be stored in a uint16 image; for dtype=uint16 pass an integer "
            f"in [0, 65535] (default 0)"
        )
    return int(f)


def check_out(out: object, shape: tuple[int, ...], dt: np.dtype, image: np.ndarray) -> None:
    """``out`` must be a writeable array of ``shape`` and ``dt`` that does not overlap ``image``."""
    if not isinstance(out, np.ndarray):
        raise InvalidInputError(f"out must be a numpy array, got {type(out).__name__}")
    if out.shape != shape or out.dtype != dt:
        raise InvalidInputError(
            f"out must have shape {shape} and dtype {dt}, got shape {out.shape} and dtype "
            f"{out.dtype}"
        )
    if not out.flags.writeable:
        raise InvalidInputError("out is read-only; pass a writeable array")
    if np.may_share_memory(out, image):
        raise InvalidInputError("out shares memory with image; pass a separate output array")


def check_camera_image(image: object, camera_shape: tuple[int, int], *, what: str) -> np.ndarray:
    """A mono ``(H, W)`` or colour ``(H, W, C)`` uint8/uint16/float32 image of ``camera_shape``,
    C-contiguous (a non-contiguous view is copied once)."""
    if not isinstance(image, np.ndarray):
        raise InvalidInputError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype.type not in IMAGE_DTYPES:
        hint = "; convert it with image.astype(np.float32)" if image.dtype.kind in "fiu" else ""
        raise InvalidInputError(
            f"image has dtype {image.dtype}, expected uint8, uint16 or float32{hint}"
        )
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] < 1):
        raise InvalidInputError(
            f"image has shape {image.shape}, expected a mono (H, W) or a colour (H, W, C) image"
        )
    hc, wc = camera_shape
    if image.shape[:2] != (hc, wc):
        raise InvalidInputError(
            f"image is {image.shape[1]}x{image.shape[0]} px (width x height), expected "
            f"{wc}x{hc} px, the camera_shape of this {what}; is it from the same camera as "
            f"the map?"
        )
    return np.ascontiguousarray(image)


def check_apply(image: object, out: np.ndarray | None, fill: float | None, dtype: DTypeLike, *,
                camera_shape: tuple[int, int], panel_shape: tuple[int, int],
                what: str) -> tuple[np.ndarray, np.ndarray, float | int]:
    """The arguments of a resampler's ``apply``, checked: ``(image, out, fill)`` with ``image``
    C-contiguous, ``out`` allocated if None, ``fill`` defaulted for the output dtype."""
    out_dtype = as_out_dtype(dtype)
    img = check_camera_image(image, camera_shape, what=what)
    fill_value = as_fill(fill, out_dtype)
    shape = tuple(panel_shape) + img.shape[2:]
    if out is None:
        out = np.empty(shape, dtype=out_dtype)
    else:
        check_out(out, shape, out_dtype, img)
    return img, out, fill_value
