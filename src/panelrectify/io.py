"""Reading and writing images and files, validated at the boundary.

Every writer goes through :func:`atomic_write_bytes` or :func:`atomic_path`: the data is written to a
temporary file in the target folder and renamed into place, so a failure never leaves a
half-written file.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InvalidInputError, PatternSpecError

__all__ = ["as_points", "atomic_path", "atomic_write_bytes", "read_image", "write_image", "check_image",
           "whole_number", "finite_number"]

_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".npy")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` if the block succeeds."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidInputError(
            f"cannot write {str(target)!r}: folder {str(folder)!r} does not exist; create it first"
        )
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part" + target.suffix, dir=folder)
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, then rename)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def check_image(
    image: object,
    *,
    name: str = "image",
    dtypes: tuple[type, ...] = (np.uint8, np.uint16, np.float32, np.float64),
    shape: tuple[int, int] | None = None,
    allow_color: bool = False,
) -> np.ndarray:
    """Validate an image array and return it as a numpy array (never copied unless needed).

    Raises :class:`InvalidInputError` naming the problem: not an array, wrong dtype, wrong number of
    dimensions, wrong size, NaN or inf pixels.
    """
    if not isinstance(image, np.ndarray):
        raise InvalidInputError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype.type not in dtypes:
        allowed = ", ".join(np.dtype(d).name for d in dtypes)
        raise InvalidInputError(f"{name} has dtype {image.dtype}, expected one of {allowed}")
    if image.ndim == 3 and allow_color and image.shape[2] in (1, 3, 4):
        pass
    elif image.ndim != 2:
        what = "a mono (H, W) image" + (" or a colour (H, W, C) image" if allow_color else "")
        hint = "; convert colour to mono first" if image.ndim == 3 and not allow_color else ""
        raise InvalidInputError(f"{name} has shape {image.shape}, expected {what}{hint}")
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise InvalidInputError(f"{name} has shape {image.shape}; it is too small to be an image")
    if shape is not None and tuple(image.shape[:2]) != tuple(shape):
        raise InvalidInputError(
            f"{name} is {image.shape[1]}x{image.shape[0]} px (width x height), expected "
            f"{shape[1]}x{shape[0]} px; is it from the same camera as the calibration?"
        )
    if image.dtype.kind == "f" and not np.isfinite(image).all():
        n = int((~np.isfinite(image)).sum())
        raise InvalidInputError(f"{name} has {n} NaN or inf pixels; replace them before use")
    return image


def as_points(points: object, name: str = "points") -> np.ndarray:
    """Return ``points`` as an ``(N, 2)`` float64 array ((x, y), not numpy axis order).

    One point ``(x, y)`` becomes ``(1, 2)``; anything else that is not ``(N, 2)`` raises
    :class:`InvalidInputError` naming ``name``. NaN is allowed (a missing point).
    """
    a = np.asarray(points, dtype=np.float64)
    if a.ndim == 1 and a.shape == (2,):
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 2:
        raise InvalidInputError(f"{name} must be an (N, 2) array of (x, y), got shape {a.shape}")
    return a


def read_image(path: str | os.PathLike[str], *, mono: bool = True) -> np.ndarray:
    """Read a TIFF, PNG, JPEG or ``.npy`` image as a numpy array, with a clear error if it cannot.

    16-bit data stays uint16. With ``mono=True`` a colour image whose channels are all equal is
    reduced to one channel; a truly colour image is refused (pass ``mono=False`` to keep it).
    """
    p = Path(path)
    if not p.exists():
        raise InvalidInputError(f"image {str(p)!r} does not exist")
    if p.is_dir():
        raise InvalidInputError(f"image {str(p)!r} is a folder, not an image file")
    if p.stat().st_size == 0:
        raise InvalidInputError(f"image {str(p)!r} is empty (0 bytes)")
    suffix = p.suffix.lower()
    img: np.ndarray | None
    try:
        if suffix in (".tif", ".tiff"):
            import tifffile

            img = tifffile.imread(p)
        elif suffix == ".npy":
            img = np.load(p, allow_pickle=False)
        else:
            import cv2

            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is not None and img.ndim == 3:
                img = img[..., ::-1] if img.shape[2] == 3 else img[..., [2, 1, 0, 3]]
                img = np.ascontiguousarray(img)
    except Exception as exc:  # decoders raise anything; this is the boundary
        raise InvalidInputError(
            f"cannot decode image {str(p)!r} ({type(exc).__name__}: {exc}); is the file complete "
            f"and a TIFF, PNG or JPEG?"
        ) from None
    if img is None:
        raise InvalidInputError(
            f"cannot decode image {str(p)!r}; is the file complete and a TIFF, PNG or JPEG?"
        )
    if not isinstance(img, np.ndarray) or img.ndim not in (2, 3) or min(img.shape[:2]) < 2:
        got = getattr(img, "shape", type(img).__name__)
        raise InvalidInputError(
            f"cannot decode image {str(p)!r}: it holds no image data ({got}); is the file complete?"
        )
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if mono and img.ndim == 3:
        c = img[..., :3]
        if (c == c[..., :1]).all():
            img = np.ascontiguousarray(c[..., 0])
        else:
            raise InvalidInputError(
                f"image {str(p)!r} is a colour image ({img.shape[2]} channels) where a mono capture "
                f"is expected; convert it to grey first"
            )
    return check_image(img, name=f"image {str(p)!r}", allow_color=not mono)


def write_image(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write an image atomically: TIFF (any dtype) or PNG (uint8/uint16)."""
    p = Path(path)
    suffix = p.suffix.lower()
    with atomic_path(p) as tmp:
        if suffix in (".tif", ".tiff"):
            import tifffile

            tifffile.imwrite(tmp, image, photometric="minisblack" if image.ndim == 2 else "rgb")
        elif suffix == ".png":
            import cv2

            if image.dtype not in (np.uint8, np.uint16):
                raise InvalidInputError(f"PNG holds uint8 or uint16 only, got {image.dtype}; use .tiff")
            arr = image if image.ndim == 2 else image[..., ::-1]
            if not cv2.imwrite(str(tmp), np.ascontiguousarray(arr)):
                raise InvalidInputError(f"OpenCV could not write {str(p)!r}")
        else:
            raise InvalidInputError(f"cannot write {str(p)!r}: use a .tiff or .png file name")


# ---------------------------------------------------------------------- numbers in specs and files
def whole_number(name: str, v: Any, *, error: type[Exception] = PatternSpecError) -> int:
    """``v`` as an ``int`` if it is a whole number (an integral float too; never a bool), else ``error``."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise error(f"{name} must be a number, got {v!r}")
    if v != round(v):
        raise error(f"{name} must be a whole number, got {v!r}")
    return int(v)


def finite_number(name: str, v: Any, *, error: type[Exception] = PatternSpecError) -> float:
    """``v`` as a ``float`` if it is a finite number (never a bool), else ``error``."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise error(f"{name} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise error(f"{name} must be finite, got {v!r}")
    return float(v)
