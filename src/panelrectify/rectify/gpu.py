"""The ``"cuda"`` backend: rectify through a :class:`~panelrectify.rectify.CompactMap` on an NVIDIA GPU.

Owns what is specific to the device: the compact map's arrays kept on the device per map, one
frame in and out (numpy arrays, or device arrays that stay on the device), and batches with
pinned host buffers and CUDA streams in rotation (:func:`rectify_many`). Whether a GPU is there
is :func:`~panelrectify.rectify.device.gpu_available`. The kernels are in
``_cuda_kernels`` (bit-identical to the ``"numba"`` backend; the argument is in
``docs/backends.md``). numba.cuda is imported only when this backend is first used; with
``NUMBA_ENABLE_CUDASIM=1`` everything here runs on numba's CUDA simulator (slowly, for tests).
"""

from __future__ import annotations

import os
import threading
import weakref
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import DTypeLike

from ..errors import InvalidInputError
from .checks import as_fill, as_out_dtype, check_camera_image

__all__ = ["CudaBackend", "rectify_kernel", "rectify_many"]


def rectify_kernel() -> Any:
    """The rectify kernel, a numba ``cuda.jit`` dispatcher (imports numba.cuda).

    Its ``py_func`` is the Python source that :func:`numba.cuda.compile_ptx` compiles, e.g. to
    check the PTX for fused multiply-adds without a GPU.
    """
    from . import _cuda_kernels as k

    return k.rectify


class CudaBackend:
    """Rectify on the GPU with numba-cuda kernels (compact maps only).

    Host arrays in: the capture is uploaded, the result downloaded into ``out``. Device arrays in
    (:meth:`remap_compact_device`): the result stays on the device. The map's arrays are uploaded
    once per :class:`~panelrectify.rectify.CompactMap` and kept while the map lives.

    Raises
    ------
    InvalidInputError
        On construction, where numba.cuda reports no usable device (no GPU, no driver).
    """

    name = "cuda"

    def __init__(self) -> None:
        from numba import cuda

        if not cuda.is_available():
            raise InvalidInputError(
                "backend='cuda' cannot be used: numba.cuda finds no CUDA GPU or driver here; "
                "install the gpu extra (pip install 'panelrectify[gpu]') on a machine with an "
                "NVIDIA GPU, or use backend='numba'"
            )
        self.cuda = cuda
        self._maps: weakref.WeakKeyDictionary[Any, tuple[Any, ...]] = weakref.WeakKeyDictionary()
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ the Backend protocol
    def prepare(self, remapper: Any) -> None:
        raise InvalidInputError(
            "backend='cuda' evaluates the compact map only; use Calibration.rectify(..., "
            "backend='cuda') or CompactMap.apply(..., backend='cuda') instead of a Remapper"
        )

    def remap(self, remapper: Any, state: Any, image: np.ndarray, out: np.ndarray) -> None:
        self.prepare(remapper)

    # ------------------------------------------------------------------ compact maps
    def device_map(self, cmap: Any) -> tuple[Any, ...]:
        """The kernel's map arguments on the device (uploaded on first use, kept per map)."""
        with self._lock:
            state = self._maps.get(cmap)
            if state is None:
                sp = cmap.spans
                arrays = (cmap.coef, cmap.ox, cmap.oy, cmap.col_cell, cmap.row_cell, sp.ptr,
                          sp.spans)
                state = tuple(self.cuda.to_device(np.ascontiguousarray(a)) for a in arrays)
                self._maps[cmap] = state
        return state

    def launch(self, cmap: Any, d_image: Any, d_out: Any, fill: float, *, stream: Any = 0) -> None:
        """Enqueue the kernel on ``stream``: ``d_image`` ``(H_cam, W_cam[, C])`` → ``d_out``
        ``(H_panel, W_panel[, C])``, both C-contiguous device arrays."""
        from . import _cuda_kernels as k

        hc, wc = cmap.camera_shape
        hp, wp = cmap.panel_shape
        nch = 1 if len(d_image.shape) == 2 else d_image.shape[2]
        to_int = np.dtype(d_out.dtype) == np.uint16
        fill_out = float(np.rint(fill)) if to_int else float(fill)
        bx, by = k.BLOCK
        grid = ((wp + bx - 1) // bx, (hp + by - 1) // by)
        k.rectify[grid, k.BLOCK, stream](d_image.reshape(hc * wc, nch), hc, wc,
                                         *self.device_map(cmap), d_out.reshape(hp, wp, nch),
                                         fill_out, to_int)

    def remap_compact(self, cmap: Any, image: np.ndarray, out: np.ndarray, fill: float) -> None:
        """Host arrays: upload ``image``, run the kernel, download into ``out`` (checked by
        :meth:`CompactMap.apply <panelrectify.rectify.CompactMap.apply>`)."""
        cuda = self.cuda
        d_image = cuda.to_device(image)
        d_out = cuda.device_array(out.shape, dtype=out.dtype)
        self.launch(cmap, d_image, d_out, fill)
        if out.flags.c_contiguous:
            d_out.copy_to_host(out)
        else:
            out[...] = d_out.copy_to_host()

    def remap_compact_device(self, cmap: Any, image: Any, out: Any | None, fill: float,
                             out_dtype: np.dtype) -> Any:
        """Device arrays: ``image`` and ``out`` (allocated when None) stay on the device; returns
        ``out`` as a numba device array (zero-copy into CuPy or PyTorch through
        ``__cuda_array_interface__``). The kernel is enqueued on the default stream."""
        cuda = self.cuda
        d_image = _as_device(cuda, image)
        shape = tuple(cmap.panel_shape) + tuple(d_image.shape[2:])
        d_out = cuda.device_array(shape, dtype=out_dtype) if out is None else _as_device(cuda, out)
        self.launch(cmap, d_image, d_out, fill)
        return d_out


def _as_device(cuda: Any, obj: Any) -> Any:
    """A numba device array for ``obj``: numba's own (and the simulator's) pass through, anything
    else with ``__cuda_array_interface__`` (CuPy, PyTorch) is wrapped without a copy."""
    if getattr(obj, "__cuda_ndarray__", False):
        return obj
    return cuda.as_cuda_array(obj)


class _Slot:
    """One stream of :func:`rectify_many` with its pinned host buffers and device buffers."""

    def __init__(self, cuda: Any, in_shape: tuple[int, ...], in_dtype: np.dtype,
                 out_shape: tuple[int, ...], out_dtype: np.dtype) -> None:
        self.stream = cuda.stream()
        self.h_in = cuda.pinned_array(in_shape, dtype=in_dtype)
        self.h_out = cuda.pinned_array(out_shape, dtype=out_dtype)
        self.d_in = cuda.device_array(in_shape, dtype=in_dtype, stream=self.stream)
        self.d_out = cuda.device_array(out_shape, dtype=out_dtype, stream=self.stream)
        self.index = -1  # the frame in flight, -1: none


class _Copier:
    """``dst[...] = src`` in row blocks on ``threads`` threads (numpy releases the GIL while it
    copies): the host side of :func:`rectify_many`, into and out of pinned memory."""

    def __init__(self, threads: int) -> None:
        self.threads = threads
        self.pool = ThreadPoolExecutor(threads, thread_name_prefix="pinned-copy") if threads > 1 else None

    def __call__(self, dst: np.ndarray, src: np.ndarray) -> None:
        if self.pool is None or dst.shape[0] < 64:
            np.copyto(dst, src)
            return
        edges = np.linspace(0, dst.shape[0], self.threads + 1).astype(int)
        jobs = [self.pool.submit(np.copyto, dst[a:b], src[a:b]) for a, b in zip(edges[:-1], edges[1:])]
        for j in jobs:
            j.result()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)


def rectify_many(source: Any, frames: Iterable[np.ndarray], *, dtype: DTypeLike = np.float32,
                 fill: float | None = None, streams: int = 3, copy: bool = True,
                 copy_threads: int | None = None) -> Iterator[np.ndarray]:
    """Rectify a sequence of captures on the GPU, overlapping upload, kernel and download.

    Each frame is copied into a pinned host buffer, uploaded, rectified and downloaded into
    another pinned buffer on one of ``streams`` CUDA streams in rotation, so that while one frame
    is in the kernel the next is uploading and the previous downloading. Results come out in
    input order.

    Parameters
    ----------
    source : Calibration or CompactMap
        The map (a calibration's :meth:`compact_map
        <panelrectify.calibration.Calibration.compact_map>`).
    frames : iterable of (H_cam, W_cam) or (H_cam, W_cam, C) ndarray of uint8, uint16 or float32
        All of one shape and dtype. Read lazily: at most ``streams`` frames are in flight.
    dtype : {numpy.float32, numpy.uint16}
        As in :meth:`CompactMap.apply <panelrectify.rectify.CompactMap.apply>`; so is ``fill``.
    streams : int
        Streams (and buffer sets) in rotation, 1 to 8; 2–3 give the overlap.
    copy : bool
        True: each result is a new array. False: each result is a pinned buffer reused
        ``streams`` frames later — valid until the next result is asked for (no copy: faster).
    copy_threads : int, optional
        Threads for the host-side copies into and out of pinned memory (default
        ``min(4, os.cpu_count())``; 1: in the calling thread).

    Yields
    ------
    (H_panel, W_panel[, C]) ndarray of ``dtype``

    Raises
    ------
    InvalidInputError
        Bad ``dtype``, ``fill``, ``streams``; a frame of the wrong type, size, or of another shape
        or dtype than the first (raised when that frame is reached); no usable GPU.
    """
    from .backends import get_backend

    cmap = source.compact_map() if hasattr(source, "compact_map") else source
    out_dtype = as_out_dtype(dtype)
    fill_value = float(as_fill(fill, out_dtype))
    if not (isinstance(streams, int) and 1 <= streams <= 8):
        raise InvalidInputError(f"streams must be an integer from 1 to 8, got {streams!r}")
    threads = min(4, os.cpu_count() or 1) if copy_threads is None else int(copy_threads)
    if threads < 1:
        raise InvalidInputError(f"copy_threads must be >= 1, got {copy_threads!r}")
    backend: CudaBackend = get_backend("cuda")  # type: ignore[assignment]
    return _pipeline(backend, cmap, iter(frames), out_dtype, fill_value, streams, copy, threads)


def _pipeline(backend: CudaBackend, cmap: Any, frames: Iterator[np.ndarray], out_dtype: np.dtype,
              fill: float, nstreams: int, copy: bool, threads: int) -> Iterator[np.ndarray]:
    """The generator behind :func:`rectify_many` (arguments checked)."""
    cuda = backend.cuda
    slots: list[_Slot] = []
    pending: deque[_Slot] = deque()
    first: np.ndarray | None = None
    copier = _Copier(threads)

    def finish(slot: _Slot) -> np.ndarray:
        slot.stream.synchronize()
        slot.index = -1
        if not copy:
            return slot.h_out
        res = np.empty(slot.h_out.shape, slot.h_out.dtype)
        copier(res, slot.h_out)
        return res

    try:
        for k, frame in enumerate(frames):
            img = check_camera_image(frame, cmap.camera_shape)
            if first is None:
                first = img
                shape = tuple(cmap.panel_shape) + img.shape[2:]
                slots = [_Slot(cuda, img.shape, img.dtype, shape, out_dtype) for _ in range(nstreams)]
            elif img.shape != first.shape or img.dtype != first.dtype:
                raise InvalidInputError(
                    f"frame {k} has shape {img.shape} and dtype {img.dtype}, but frame 0 had "
                    f"{first.shape} and {first.dtype}; rectify_many needs frames of one kind"
                )
            slot = slots[k % nstreams]
            if slot.index >= 0:  # the frame nstreams back: its result comes out first, in order
                yield finish(pending.popleft())
            copier(slot.h_in, img)
            slot.d_in.copy_to_device(slot.h_in, stream=slot.stream)
            backend.launch(cmap, slot.d_in, slot.d_out, fill, stream=slot.stream)
            slot.d_out.copy_to_host(slot.h_out, stream=slot.stream)
            slot.index = k
            pending.append(slot)
        while pending:
            yield finish(pending.popleft())
    finally:
        for s in pending:  # an abandoned generator: let queued work end before buffers go
            s.stream.synchronize()
        copier.close()
