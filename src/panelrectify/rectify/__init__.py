"""Resampling: push camera pixels onto the panel grid.

* :class:`CompactMap` — a calibration's map as bicubic patches plus per-row valid spans
  (:func:`compact_map` builds it from a model); its kernel evaluates the map where the pixels are.
  What :meth:`Calibration.rectify <panelrectify.calibration.Calibration.rectify>` uses.
* :class:`Remapper` — built once from any dense map ``(map_x, map_y, valid, camera_shape)``.
* Backends by name (:func:`get_backend`): ``"reference"`` (float64 numpy, the truth),
  ``"numba"`` (the exact fast path, the default), ``"cuda"`` (numba-cuda on an NVIDIA GPU, compact
  maps only; :func:`rectify_many` overlaps transfers and kernels), ``"opencv"`` (``cv2.remap``,
  dense maps only).
* :func:`rectify_file` — the per-file step of ``panelrectify rectify`` and ``batch`` (read, check,
  ``Calibration.rectify``, write atomically to :func:`output_path`).
* :func:`rectify_files` — read, rectify and write many captures with I/O overlapped with compute.

See ``docs/backends.md`` for each backend's measured accuracy and speed and the compact layout.
"""

from __future__ import annotations

from .backends import Backend, available_backends, get_backend, register_backend
from .build import compact_map
from .compact import CompactMap, Spans
from .device import gpu_available
from .gpu import rectify_many
from .remapper import Remapper
from .stream import output_path, output_paths, rectify_file, rectify_files

__all__ = [
    "Backend",
    "CompactMap",
    "Remapper",
    "Spans",
    "available_backends",
    "compact_map",
    "get_backend",
    "gpu_available",
    "output_path",
    "output_paths",
    "rectify_file",
    "rectify_files",
    "rectify_many",
    "register_backend",
]
