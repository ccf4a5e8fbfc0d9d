"""Backends that push pixels through a :class:`~panelrectify.rectify.Remapper`, chosen by name.

A backend only moves pixels; the :class:`~panelrectify.rectify.Remapper` owns the map, the
validation and the fill of invalid pixels. Backends are imported lazily (numba and OpenCV are
loaded only when their backend is first asked for) and every one is tested against
``"reference"``, the float64 numpy implementation that is the exact truth.

* ``"reference"`` — float64 numpy bilinear, in row blocks: the truth.
* ``"numba"`` — the exact fast path (``parallel=True``, fastmath off): float32 output differs from
  the reference only by its final float32 rounding (≤ 1.22e-4 DN for 12-bit data); uint16
  output is bit-identical. What ``"auto"`` picks.
* ``"opencv"`` — ``cv2.remap`` INTER_LINEAR, BORDER_CONSTANT, float32 maps: float32 output
  ≤ 1e-3 DN for 12-bit data (measured 2.7e-4); uint16 output ≤ 1 DN (OpenCV rounds).
* ``"cuda"`` — numba-cuda kernels on an NVIDIA GPU (``rectify.gpu``), compact maps only, the
  same numbers as ``"numba"``; what ``"auto"`` picks for a compact map when a GPU is there.

See ``docs/backends.md`` for OpenCV's measured limits.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..errors import InvalidInputError
from . import device

if TYPE_CHECKING:
    from .remapper import Remapper

__all__ = [
    "Backend",
    "ReferenceBackend",
    "available_backends",
    "get_backend",
    "register_backend",
    "resolve_backend_name",
]


class Backend(Protocol):
    """What a backend provides.

    ``prepare`` is called once per :class:`Remapper` (its result is cached on the remapper);
    ``remap`` fills ``out`` at every valid panel pixel (what it writes at invalid pixels does not
    matter: the remapper overwrites them with the fill value afterwards).
    """

    name: str

    def prepare(self, remapper: Remapper) -> Any: ...

    def remap(self, remapper: Remapper, state: Any, image: np.ndarray, out: np.ndarray) -> None: ...


# name -> (module, class); modules are imported only when the backend is first requested.
_REGISTRY: dict[str, tuple[str, str]] = {
    "reference": ("panelrectify.rectify.backends", "ReferenceBackend"),
    "numba": ("panelrectify.rectify._numba", "NumbaBackend"),
    "opencv": ("panelrectify.rectify._opencv", "OpenCVBackend"),
    "cuda": ("panelrectify.rectify.gpu", "CudaBackend"),
}
_INSTANCES: dict[str, Backend] = {}


def register_backend(name: str, module: str, attribute: str) -> None:
    """Register a backend class ``module.attribute`` under ``name`` (imported on first use)."""
    _REGISTRY[name] = (module, attribute)
    _INSTANCES.pop(name, None)


def available_backends() -> list[str]:
    """Names of the registered backends (whether or not their dependency imports)."""
    return sorted(_REGISTRY)


def resolve_backend_name(name: str, *, compact: bool = False) -> str:
    """Turn ``"auto"`` into a concrete name.

    For a compact map (``compact=True``): ``"cuda"`` where
    :func:`~panelrectify.rectify.device.gpu_available` (the ``gpu`` extra, a real GPU, not the
    simulator); otherwise, and for dense maps: ``"numba"``
    if numba imports, else ``"reference"``. ``"auto"`` never picks ``"opencv"``: it is fast but
    not the exact path (see module docs).
    """
    if name != "auto":
        return name
    if compact and device.gpu_available():
        return "cuda"
    try:
        get_backend("numba")
    except InvalidInputError:
        return "reference"
    return "numba"


def get_backend(name: str) -> Backend:
    """Return the backend registered as ``name``, importing it on first use.

    Raises
    ------
    InvalidInputError
        If ``name`` is not registered, or its module (numba, OpenCV) cannot be imported.
    """
    name = resolve_backend_name(name)
    if name in _INSTANCES:
        return _INSTANCES[name]
    if name not in _REGISTRY:
        raise InvalidInputError(
            f"backend={name!r} is not a known backend; use one of "
            f"{', '.join(repr(n) for n in ['auto', *available_backends()])}"
        )
    module, attribute = _REGISTRY[name]
    try:
        cls = getattr(importlib.import_module(module), attribute)
    except ImportError as exc:
        raise InvalidInputError(
            f"backend={name!r} cannot be used: importing {module} failed ({exc}); install its "
            f"dependency or use backend='reference'"
        ) from None
    inst = cls()
    _INSTANCES[name] = inst
    return inst


class ReferenceBackend:
    """Float64 numpy bilinear interpolation: the exact truth the other backends are tested against.

    Every sample is computed in float64 from the remapper's integer base index and its exact
    fractional offsets, as ``t = a + fx (b - a)``, ``u = c + fx (d - c)``, ``v = t + fy (u - t)``,
    then rounded once to the output dtype. Works in blocks of rows to bound memory.
    """

    name = "reference"
    rows_per_block = 128

    def prepare(self, remapper: Remapper) -> None:
        return None

    def remap(self, remapper: Remapper, state: Any, image: np.ndarray, out: np.ndarray) -> None:
        hc, wc = remapper.camera_shape
        nch = 1 if image.ndim == 2 else image.shape[2]
        flat = image.reshape(hc * wc, nch)
        hp = remapper.panel_shape[0]
        for r0 in range(0, hp, self.rows_per_block):
            r1 = min(hp, r0 + self.rows_per_block)
            idx = remapper.base_index[r0:r1].astype(np.intp)
            fx = remapper.frac_x[r0:r1, :, None].astype(np.float64)
            fy = remapper.frac_y[r0:r1, :, None].astype(np.float64)
            a = flat[idx].astype(np.float64)
            b = flat[idx + 1].astype(np.float64)
            c = flat[idx + wc].astype(np.float64)
            d = flat[idx + wc + 1].astype(np.float64)
            t = a + fx * (b - a)
            u = c + fx * (d - c)
            v = t + fy * (u - t)
            if out.dtype == np.uint16:
                v = round_to_uint16(v)
            block = out[r0:r1]
            block[...] = v.reshape(block.shape)


    def remap_compact(self, cmap: Any, image: np.ndarray, out: np.ndarray, fill: float) -> None:
        """Rectify through a :class:`~panelrectify.rectify.CompactMap`: positions evaluated
        directly (Horner, float64, :meth:`CompactMap.points`) at every pixel of its spans, then
        the float64 bilinear sample; ``fill`` elsewhere."""
        hc, wc = cmap.camera_shape
        nch = 1 if image.ndim == 2 else image.shape[2]
        flat = image.reshape(hc * wc, nch)
        hp, wp = cmap.panel_shape
        sp = cmap.spans
        out[...] = round_to_uint16(np.float64(fill)) if out.dtype == np.uint16 else fill
        for r0 in range(0, hp, self.rows_per_block):
            r1 = min(hp, r0 + self.rows_per_block)
            seg = sp.spans[sp.ptr[r0] : sp.ptr[r1]]
            if len(seg) == 0:
                continue
            rows = np.repeat(np.arange(r0, r1), np.diff(sp.ptr[r0 : r1 + 1]))
            lens = seg[:, 1] - seg[:, 0]
            rr = np.repeat(rows, lens)
            cc = np.repeat(seg[:, 0] - np.cumsum(lens) + lens, lens) + np.arange(lens.sum())
            xy = cmap.points(np.stack([cc, rr], axis=1).astype(np.float64))
            x0 = np.clip(np.floor(xy[:, 0]), 0, wc - 2)
            y0 = np.clip(np.floor(xy[:, 1]), 0, hc - 2)
            fx = (xy[:, 0] - x0)[:, None]
            fy = (xy[:, 1] - y0)[:, None]
            idx = y0.astype(np.intp) * wc + x0.astype(np.intp)
            a, b = flat[idx].astype(np.float64), flat[idx + 1].astype(np.float64)
            c, d = flat[idx + wc].astype(np.float64), flat[idx + wc + 1].astype(np.float64)
            t = a + fx * (b - a)
            u = c + fx * (d - c)
            v = t + fy * (u - t)
            if out.dtype == np.uint16:
                v = round_to_uint16(v)
            out[rr, cc] = v.reshape((len(rr),) + out.shape[2:])


def round_to_uint16(v: np.ndarray) -> np.ndarray:
    """Round to the nearest integer (ties to even), clip to [0, 65535], NaN → 0; as uint16."""
    v = np.rint(v)
    v = np.where(np.isnan(v), 0.0, v)
    return np.clip(v, 0.0, 65535.0).astype(np.uint16)
