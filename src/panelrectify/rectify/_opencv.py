"""The ``"opencv"`` backend: ``cv2.remap`` with INTER_LINEAR and BORDER_CONSTANT.

This adapter is the only place where OpenCV's width-first conventions and integer flags appear.
It passes float32 maps (NaN/invalid entries replaced by an outside position, and overwritten
with the fill afterwards by the remapper). For float32 output the image is converted to float32
first, so OpenCV interpolates floats; for uint16 output a uint16 image is remapped as is and
OpenCV rounds.

Its measured limits (quantisation, rounding, the 32767 px size limit, edges, threads) are in
``docs/backends.md`` (code: ``bench/bench_rectify.py::opencv_limits``; pinned by
``tests/rectify/test_rectify.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInputError
from .backends import round_to_uint16

__all__ = ["OpenCVBackend", "CV_MAX_SIDE"]

CV_MAX_SIDE = 32766  # cv2.remap asserts every side < SHRT_MAX (32767)
_OUTSIDE = -16.0  # an outside sample position for invalid pixels (gives the border value)


class OpenCVBackend:
    """``cv2.remap`` (INTER_LINEAR, BORDER_CONSTANT, float32 maps); see the module docstring."""

    name = "opencv"

    def __init__(self) -> None:
        import cv2

        self._cv2 = cv2

    def prepare(self, remapper: Any) -> tuple[np.ndarray, np.ndarray]:
        hp, wp = remapper.panel_shape
        hc, wc = remapper.camera_shape
        if max(hp, wp, hc, wc) > CV_MAX_SIDE:
            raise InvalidInputError(
                f"backend='opencv' cannot remap a {wp}x{hp} px map from a {wc}x{hc} px image "
                f"(width x height): cv2.remap needs every side <= {CV_MAX_SIDE} px; use "
                f"backend='numba'"
            )
        x, y = remapper.sample_positions()
        x[~remapper.valid] = _OUTSIDE
        y[~remapper.valid] = _OUTSIDE
        return x.astype(np.float32), y.astype(np.float32)

    def remap(self, remapper: Any, state: Any, image: np.ndarray, out: np.ndarray) -> None:
        cv2 = self._cv2
        map_x, map_y = state
        if image.ndim == 3 and image.shape[2] > 4:
            raise InvalidInputError(
                f"backend='opencv' handles at most 4 channels, got {image.shape[2]}; use "
                f"backend='numba'"
            )
        src = image
        if out.dtype == np.float32 or image.dtype == np.float32:
            src = image.astype(np.float32, copy=False)  # a copy unless already float32
        res = cv2.remap(
            src, map_x, map_y, interpolation=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT, borderValue=0,
        )
        res = res.reshape(out.shape)
        if out.dtype == np.uint16 and res.dtype == np.float32:
            res = round_to_uint16(res)
        np.copyto(out, res, casting="unsafe")

    @property
    def threads(self) -> int:
        """Number of threads OpenCV uses (``cv2.getNumThreads()``)."""
        return int(self._cv2.getNumThreads())
