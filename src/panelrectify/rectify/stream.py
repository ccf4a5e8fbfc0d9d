"""Rectify many captures: file I/O overlapped with compute, memory flat in their number."""

from __future__ import annotations

import os
import sys
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Literal, TextIO

import numpy as np

from ..errors import InvalidInputError
from ..io import check_image, read_image, write_image
from .backends import get_backend
from .remapper import BackendName, Remapper, as_fill, as_out_dtype

__all__ = ["rectify_files"]


def rectify_files(
    remapper: Remapper,
    inputs: list[str | os.PathLike[str]],
    outdir: str | os.PathLike[str],
    *,
    dtype: Literal["float32", "uint16"] = "float32",
    fill: float | None = None,
    progress: bool | None = None,
    camera_shape: tuple[int, int] | None = None,
    backend: BackendName | str = "auto",
    prefetch: int = 2,
) -> list[Path]:
    """Read, rectify and write each capture, overlapping file I/O with compute.

    One reader and one writer thread run beside the compute (the numba kernel releases the GIL);
    at most ``prefetch`` images are read ahead and at most ``prefetch`` results wait to be
    written, so memory stays flat however many inputs there are.

    Parameters
    ----------
    remapper : Remapper
        The prepared map.
    inputs : list of path
        Mono captures (TIFF, PNG, ``.npy``, …, read with :func:`panelrectify.io.read_image`).
    outdir : path
        Output folder (created if missing). Each result is written atomically as
        ``outdir / (input stem + ".tiff")``.
    dtype : {"float32", "uint16"}
        Output dtype, as in :meth:`Remapper.apply`.
    fill : float or int, optional
        Value of invalid panel pixels, as in :meth:`Remapper.apply`.
    progress : bool, optional
        Show a progress bar on stderr. ``None`` (default): only when stderr is a terminal.
    camera_shape : tuple of int, optional
        ``(height, width)`` every input must have; default ``remapper.camera_shape``.
    backend : str
        As in :meth:`Remapper.apply`.
    prefetch : int
        Images read ahead / results queued for writing (each at most).

    Returns
    -------
    list of pathlib.Path
        The files written, in input order.

    Raises
    ------
    InvalidInputError
        An input is missing, unreadable or of the wrong size (the message names the file), two
        inputs would write the same output name, or an output would overwrite an input. Sizes of
        TIFF and ``.npy`` inputs are checked from their headers *before anything is written*;
        other formats are checked when read. Outputs already written stay (complete); no partial
        or temporary file is left behind.
    """
    shape = tuple(remapper.camera_shape if camera_shape is None else camera_shape)
    if shape != remapper.camera_shape:
        raise InvalidInputError(
            f"camera_shape {shape} differs from the remapper's camera_shape "
            f"{remapper.camera_shape}; the map samples images of the latter size"
        )
    out_dtype = as_out_dtype(dtype)
    if prefetch < 1:
        raise InvalidInputError(f"prefetch must be >= 1, got {prefetch}")
    paths = [Path(p) for p in inputs]
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InvalidInputError(f"outdir {str(outdir)!r} exists and is not a folder")
    targets = _targets(paths, outdir)
    for p in paths:
        _precheck(p, shape)
    outdir.mkdir(parents=True, exist_ok=True)
    # a bad fill or backend fails here, before any file is read or written
    as_fill(fill, out_dtype)
    get_backend(backend)

    bar = _Progress(len(paths), enabled=sys.stderr.isatty() if progress is None else progress)
    written: list[Path] = []
    pending_writes: deque[Future[None]] = deque()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="rectify-read") as reader, \
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="rectify-write") as writer:
        reads: deque[Future[np.ndarray]] = deque()
        nxt = 0
        try:
            for k, (src, dst) in enumerate(zip(paths, targets)):
                while nxt < len(paths) and len(reads) < prefetch:
                    reads.append(reader.submit(read_image, paths[nxt]))
                    nxt += 1
                image = reads.popleft().result()
                check_image(image, name=f"image {str(src)!r}", shape=shape,
                            dtypes=(np.uint8, np.uint16, np.float32))
                result = remapper.apply(image, dtype=out_dtype, fill=fill, backend=backend)
                del image
                while len(pending_writes) >= prefetch:
                    pending_writes.popleft().result()
                pending_writes.append(writer.submit(write_image, dst, result))
                written.append(dst)
                bar.update(k + 1)
            while pending_writes:
                pending_writes.popleft().result()
        finally:
            for f in reads:
                f.cancel()
            # let queued writes finish (each is atomic) so no temporary file is left behind
            for f in pending_writes:
                f.exception()
            bar.close()
    return written


def _targets(paths: list[Path], outdir: Path) -> list[Path]:
    targets = [outdir / (p.stem + ".tiff") for p in paths]
    seen: dict[Path, Path] = {}
    inputs = {p.resolve() for p in paths}
    for p, t in zip(paths, targets):
        if t in seen:
            raise InvalidInputError(
                f"inputs {str(seen[t])!r} and {str(p)!r} would both be written to {str(t)!r}; "
                f"rename one of them"
            )
        seen[t] = p
        if t.resolve() in inputs:
            raise InvalidInputError(
                f"output {str(t)!r} would overwrite an input; choose another outdir"
            )
    return targets


def _precheck(path: Path, shape: tuple[int, ...]) -> None:
    """Check that ``path`` exists and, for TIFF/.npy, that its header says ``shape``."""
    if not path.is_file():
        raise InvalidInputError(f"image {str(path)!r} does not exist or is not a file")
    suffix = path.suffix.lower()
    try:
        if suffix in (".tif", ".tiff"):
            import tifffile

            with tifffile.TiffFile(path) as tf:
                found = tuple(tf.series[0].shape)
        elif suffix == ".npy":
            found = tuple(np.load(path, mmap_mode="r", allow_pickle=False).shape)
        else:
            return
    except Exception as exc:  # decoders raise anything; this is the boundary
        raise InvalidInputError(
            f"cannot read the header of image {str(path)!r} ({type(exc).__name__}: {exc}); is the "
            f"file complete?"
        ) from None
    if len(found) == 2 or (len(found) == 3 and found[2] in (1, 3, 4)):
        if found[:2] != shape:
            raise InvalidInputError(
                f"image {str(path)!r} is {found[1]}x{found[0]} px (width x height), expected "
                f"{shape[1]}x{shape[0]} px; is it from the same camera as the calibration?"
            )


class _Progress:
    """A one-line progress bar on stderr (a few lines of code instead of a dependency)."""

    def __init__(self, total: int, *, enabled: bool, stream: TextIO | None = None) -> None:
        self.total = total
        self.enabled = enabled and total > 0
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        width = 30
        fill = int(width * done / self.total)
        dt = time.perf_counter() - self.t0
        rate = done / dt if dt > 0 else 0.0
        self.stream.write(
            f"\rrectify [{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} "
            f"({rate:.1f} img/s)"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
