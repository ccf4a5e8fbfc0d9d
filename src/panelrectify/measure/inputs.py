"""Argument checks shared by the flux and PSF estimators: the calibration, the sparse step, the
frames, the noise model and a given PSF, each refused with a message that names it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..io import check_image, check_sparse_step
from .noise import NoiseModel
from .psf import PixelPSF

__all__ = ["camera_shape", "check_frame", "check_frames", "check_noise", "check_psf"]


def camera_shape(calib: Any) -> tuple[int, int]:
    if not hasattr(calib, "compact_map") or not hasattr(calib, "camera_shape"):
        raise InvalidInputError(
            f"calib must be a Calibration (Calibration.from_capture / Calibration.load), got "
            f"{type(calib).__name__}"
        )
    h, w = calib.camera_shape
    return int(h), int(w)


def check_frame(fr: Any, i: int | None, shape: tuple[int, int]) -> np.ndarray:
    """One flat-divided frame of the calibration's camera size (:func:`panelrectify.io.check_image`:
    any integer or float dtype, finite), as C-contiguous float32."""
    what = "frame" if i is None else f"frames[{i}]"
    return np.ascontiguousarray(check_image(fr, name=what, dtypes=None, shape=tuple(shape)), dtype=np.float32)


def check_frames(frames: Any, S: Any, calib: Any) -> list[np.ndarray]:
    S = check_sparse_step(S)
    shape = camera_shape(calib)
    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        frames = list(frames)
    if not isinstance(frames, (list, tuple)):
        raise InvalidInputError(
            f"frames must be a list of S² = {S * S} 2-D frames, got {type(frames).__name__}"
        )
    if len(frames) != S * S:
        raise InvalidInputError(
            f"sparse step S = {S} needs S² = {S * S} frames in sparse.json order, got {len(frames)}"
        )
    return [check_frame(f, i, shape) for i, f in enumerate(frames)]


def check_noise(noise: Any, shape: tuple[int, int]) -> np.ndarray:
    if not isinstance(noise, NoiseModel):
        raise InvalidInputError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    return noise.flat_or_ones(shape)


def check_psf(psf: Any, shape: tuple[int, int]) -> PixelPSF:
    if not isinstance(psf, PixelPSF):
        raise InvalidInputError(f"psf must be a PixelPSF or None, got {type(psf).__name__}")
    if psf.camera_shape != shape:
        raise InvalidInputError(
            f"psf was estimated for a {psf.camera_shape[1]}x{psf.camera_shape[0]} px camera, the "
            f"frames are {shape[1]}x{shape[0]} px"
        )
    return psf

