"""Resampling: push camera pixels onto the panel grid through a dense map.

* :class:`Remapper` — built once from a dense map ``(map_x, map_y, valid, camera_shape)``;
  :meth:`Remapper.apply` rectifies one capture.
* Backends by name (:func:`get_backend`): ``"reference"`` (float64 numpy, the truth),
  ``"numba"`` (the exact fast path, the default), ``"opencv"`` (``cv2.remap``).
* :func:`rectify_file` — the per-file step of ``panelrectify rectify`` and ``batch`` (read, check,
  ``Calibration.rectify``, write atomically to :func:`output_path`).
* :func:`rectify_files` — read, rectify and write many captures with I/O overlapped with compute.

See ``docs/backends.md`` for each backend's measured accuracy and speed.
"""

from __future__ import annotations

from .backends import Backend, available_backends, get_backend, register_backend
from .remapper import Remapper
from .stream import output_path, output_paths, rectify_file, rectify_files

__all__ = [
    "Backend",
    "Remapper",
    "available_backends",
    "get_backend",
    "output_path",
    "output_paths",
    "rectify_file",
    "rectify_files",
    "register_backend",
]
