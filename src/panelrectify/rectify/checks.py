"""Argument checks shared by the resamplers (:class:`Remapper`, :class:`CompactMap`) and
:func:`rectify_files`: output dtype, fill value, ``out`` array, camera image; and the same for
CUDA device arrays (anything with ``__cuda_array_interface__``, or the CUDA simulator's arrays),
read from their metadata alone, without importing numba.cuda."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import DTypeLike

from ..errors import InvalidInputError
from ..io import CAPTURE_DTYPES, check_image

__all__ = ["as_fill", "as_out_dtype", "check_apply", "check_camera_image",
           "check_device_apply", "check_out", "is_device_array"]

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


def check_camera_image(image: object, camera_shape: tuple[int, int]) -> np.ndarray:
    """A mono ``(H, W)`` or colour ``(H, W, C)`` uint8/uint16/float32 image of ``camera_shape``
    (:func:`panelrectify.io.check_image`, without the pass over the pixels for NaN: a NaN pixel
    gives NaN where it is sampled), C-contiguous (a non-contiguous view is copied once)."""
    return np.ascontiguousarray(check_image(image, name="image", dtypes=CAPTURE_DTYPES,
                                            shape=tuple(camera_shape), allow_color=True, finite=False))


def check_apply(image: object, out: np.ndarray | None, fill: float | None, dtype: DTypeLike, *,
                camera_shape: tuple[int, int],
                panel_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, float | int]:
    """The arguments of a resampler's ``apply``, checked: ``(image, out, fill)`` with ``image``
    C-contiguous, ``out`` allocated if None, ``fill`` defaulted for the output dtype."""
    out_dtype = as_out_dtype(dtype)
    img = check_camera_image(image, camera_shape)
    fill_value = as_fill(fill, out_dtype)
    shape = tuple(panel_shape) + img.shape[2:]
    if out is None:
        out = np.empty(shape, dtype=out_dtype)
    else:
        check_out(out, shape, out_dtype, img)
    return img, out, fill_value


def is_device_array(obj: object) -> bool:
    """Whether ``obj`` is a CUDA device array: it has ``__cuda_array_interface__`` (numba, CuPy,
    PyTorch, …) or is the CUDA simulator's stand-in for one (``__cuda_ndarray__``)."""
    return hasattr(obj, "__cuda_array_interface__") or bool(getattr(obj, "__cuda_ndarray__", False))


def _device_meta(obj: object, name: str) -> tuple[tuple[int, ...], np.dtype, tuple[int, int] | None, bool]:
    """``(shape, dtype, (first byte, end byte) or None, writeable)`` of a C-contiguous device array,
    from its metadata; :class:`InvalidInputError` if it is not C-contiguous."""
    cai = getattr(obj, "__cuda_array_interface__", None)
    if cai is not None:
        shape = tuple(int(n) for n in cai["shape"])
        dt = np.dtype(cai["typestr"])
        c_strides, acc = [], dt.itemsize
        for n in reversed(shape):
            c_strides.insert(0, acc)
            acc *= n
        strides = cai.get("strides")
        contiguous = strides is None or tuple(int(s) for s in strides) == tuple(c_strides)
        ptr = int(cai["data"][0])
        extent: tuple[int, int] | None = (ptr, ptr + acc)
        writeable = not cai["data"][1]
    else:  # the simulator's FakeCUDAArray wraps a numpy array
        shape, dt = tuple(obj.shape), np.dtype(obj.dtype)  # type: ignore[attr-defined]
        contiguous = bool(obj.is_c_contiguous())  # type: ignore[attr-defined]
        extent, writeable = None, True
    if not contiguous:
        raise InvalidInputError(
            f"{name} is a non-contiguous CUDA device array (shape {shape}); pass a C-contiguous one "
            f"(e.g. cupy.ascontiguousarray({name}), or {name}.contiguous() in PyTorch)"
        )
    return shape, dt, extent, writeable


def check_device_apply(image: object, out: object | None, fill: float | None, dtype: DTypeLike, *,
                       camera_shape: tuple[int, int], panel_shape: tuple[int, int],
                       what: str) -> tuple[object, object | None, float | int, np.dtype]:
    """:func:`check_apply` for CUDA device arrays: ``(image, out, fill, out_dtype)``, ``out`` None
    when the backend is to allocate it on the device. Both must be C-contiguous device arrays."""
    out_dtype = as_out_dtype(dtype)
    if not is_device_array(image):
        kind = "a numpy array" if isinstance(image, np.ndarray) else type(image).__name__
        raise InvalidInputError(
            f"out is a CUDA device array but image is {kind}; pass both on the device, or both as "
            f"numpy arrays"
        )
    shape, dt, ext, _ = _device_meta(image, "image")
    if dt.type not in CAPTURE_DTYPES:
        raise InvalidInputError(f"image has dtype {dt}, expected uint8, uint16 or float32")
    if len(shape) not in (2, 3) or (len(shape) == 3 and shape[2] < 1):
        raise InvalidInputError(
            f"image has shape {shape}, expected a mono (H, W) or a colour (H, W, C) image")
    hc, wc = camera_shape
    if shape[:2] != (hc, wc):
        raise InvalidInputError(
            f"image is {shape[1]}x{shape[0]} px (width x height), expected {wc}x{hc} px, the "
            f"camera_shape of this {what}; is it from the same camera as the map?"
        )
    fill_value = as_fill(fill, out_dtype)
    want = tuple(panel_shape) + shape[2:]
    if out is not None:
        if not is_device_array(out):
            raise InvalidInputError(
                f"image is a CUDA device array, so out must be one too (got "
                f"{type(out).__name__}); omit out to get a new device array"
            )
        oshape, odt, oext, writeable = _device_meta(out, "out")
        if oshape != want or odt != out_dtype:
            raise InvalidInputError(
                f"out must have shape {want} and dtype {out_dtype}, got shape {oshape} and dtype "
                f"{odt}"
            )
        if not writeable:
            raise InvalidInputError("out is a read-only device array; pass a writeable one")
        if ext is not None and oext is not None and ext[0] < oext[1] and oext[0] < ext[1]:
            raise InvalidInputError("out shares memory with image; pass a separate output array")
    return image, out, fill_value, out_dtype
