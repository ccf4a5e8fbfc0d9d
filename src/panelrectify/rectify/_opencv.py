"""The ``"opencv"`` backend: ``cv2.remap`` with INTER_LINEAR and BORDER_CONSTANT.

This adapter is the only place where OpenCV's width-first conventions and integer flags appear.
It passes float32 maps (NaN/invalid entries replaced by an outside position, and overwritten
with the fill afterwards by the remapper). For float32 output the image is converted to float32
first, so OpenCV interpolates floats; for uint16 output a uint16 image is remapped as is and
OpenCV rounds.

Measured limits of OpenCV 5.1.0 (opencv-python-headless in this project's venv, 2-core Xeon with
AVX-512; code: ``bench/bench_rectify.py::opencv_limits``; pinned by ``tests/test_rectify.py``;
tables in ``docs/backends.md``)
----------------------------------------------------------------------------------------------
* **float32 maps are not quantised** for uint8, uint16 and float32 images: 1025 sample positions
  spread over one pixel give 1025 distinct outputs on a float32 ramp. They *are* quantised to
  1/32 px (INTER_TAB_SIZE) for int16 and float64 images: 33 distinct outputs. (OpenCV 4.x
  quantised float maps for every image type.)
* **Fixed-point maps** (``cv2.convertMaps(..., CV_16SC2)``) quantise positions to 1/32 px for
  every type (33 outputs over 1 px, position error up to 1/64 px): max error 5.6 DN on the
  smooth random 12-bit bench image, 40.5 DN on a dot-grid image (p99 2.75 / 20.2 DN). They are
  also *slower* than float maps here (1.16-1.17x).
* **Integer output is rounded to whole DN**: uint16 in/out with float maps is within 0.5002 DN of
  the float64 reference (rounding plus a sliver: 768 of 8.3 M pixels round to the other integer).
* **float32 in/out with float maps**: max 2.4e-4 DN (smooth image) / 2.7e-4 DN (dots) — within
  1e-3 DN, but it needs the capture converted to float32 first, so this backend's float32 output
  costs 1.3-1.5x the uint16 ``cv2.remap`` call (the numba backend: 0.42-0.55x).
* **Size limit**: every side of the image and of the map must be < 32767 px (SHRT_MAX):
  32766 works, 32767 raises ``(-215:Assertion failed) dst.cols < SHRT_MAX && ...``. This adapter
  raises InvalidInputError first.
* **Edges**: BORDER_CONSTANT blends samples within one pixel of the outside with the border value
  (x = -0.25 gives 0.75 I[0]); the remapper treats those samples as invalid anyway.
* **NaN in a float map** gives NaN output for float images (not relied upon: invalid entries are
  replaced by an outside position before the call).
* **Threads**: ``cv2.remap`` runs on OpenCV's own pool; ``cv2.getNumThreads()`` = 2 here.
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
