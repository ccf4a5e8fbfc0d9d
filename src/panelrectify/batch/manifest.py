"""The manifest of an output folder: ``OUTDIR/manifest.jsonl``, one JSON line per finished task.

One writer (the batch's client) appends a line as each task finishes and flushes it. An output
is **done** when the folder's latest line for it says ``"status": "ok"``, names the same input
and settings (task kind, calibration, dtype, fill), and the file exists with the recorded size.
A rerun skips what is done and never rewrites it; anything else is made again (atomically).
While a batch runs, the manifest is locked (``flock``), so two batches cannot share a folder.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import IO, Any

from ..errors import InvalidInputError

__all__ = ["MANIFEST_NAME", "SETTINGS", "Manifest", "recorded_input"]

MANIFEST_NAME = "manifest.jsonl"
# the fields of a record that must match for an output to count as done with this batch's settings
# (a measurement's: its sparse S, its dark and flat frames and its photometric scale; absent,
# i.e. None, for rectify)
SETTINGS = ("kind", "calibration", "dtype", "fill", "sparse", "dark", "flat", "flat_dark", "exposure",
            "flat_exposure", "flat_luminance")


def recorded_input(inputs: list[str]) -> str | list[str]:
    """A task's inputs as the manifest records them (its ``input`` key): one path as the path,
    several as their list. The worker writes it and the client compares with it (``is_done``)."""
    return inputs[0] if len(inputs) == 1 else list(inputs)


class Manifest:
    """An output folder's manifest, open and locked for one batch.

    Use :meth:`open`; then :meth:`is_done`, :meth:`append` and :meth:`close` (or ``with``).

    Attributes
    ----------
    folder : pathlib.Path
    path : pathlib.Path
        ``folder / "manifest.jsonl"``.
    latest : dict
        Output path (str) → its latest record.
    n_unreadable : int
        Lines that are not JSON objects (e.g. the torn last line of a killed batch); ignored, so
        their outputs are made again.
    """

    def __init__(self, folder: Path, fh: IO[str], latest: dict[str, dict[str, Any]], bad: int) -> None:
        self.folder = folder
        self.path = folder / MANIFEST_NAME
        self._fh = fh
        self.latest = latest
        self.n_unreadable = bad

    @classmethod
    def open(cls, folder: str | os.PathLike[str]) -> "Manifest":
        """Create ``folder`` if needed, lock its manifest and read the records already there.

        Raises
        ------
        InvalidInputError
            Another batch holds the manifest, or the folder cannot be created or written.
        """
        folder = Path(folder)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fh = open(folder / MANIFEST_NAME, "a+", encoding="utf-8")
        except OSError as exc:
            raise InvalidInputError(
                f"cannot write the manifest in {str(folder)!r} ({exc.strerror}); check the folder"
            ) from None
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise InvalidInputError(
                f"{str(folder / MANIFEST_NAME)!r} is locked by another running batch; wait for it "
                f"or give another output folder"
            ) from None
        fh.seek(0)
        latest: dict[str, dict[str, Any]] = {}
        bad = 0
        text = fh.read()
        for line in text.splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                rec = None
            if isinstance(rec, dict) and isinstance(rec.get("output"), str):
                latest[rec["output"]] = rec
            elif line.strip():
                bad += 1
        if text and not text.endswith("\n"):
            fh.write("\n")  # a torn last line stays on its own line
            fh.flush()
        return cls(folder, fh, latest, bad)

    def __enter__(self) -> "Manifest":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def is_done(self, input_: str | list[str], output: Path, settings: dict[str, Any]) -> bool:
        """Whether ``output`` is done (module docstring) with these ``settings``.

        Raises
        ------
        InvalidInputError
            ``output`` is done but was made from another input or with other settings: this batch
            would have to rewrite a done output. Give another output folder, or delete the output
            and run again.
        """
        rec = self.latest.get(str(output))
        if rec is None or rec.get("status") != "ok":
            return False
        try:
            made = output.stat().st_size == rec.get("bytes")
        except OSError:
            made = False
        if not made:
            return False
        theirs = {k: rec.get(k) for k in ("input", *SETTINGS)}
        ours = {"input": input_, **{k: settings.get(k) for k in SETTINGS}}
        if theirs != ours:
            diff = ", ".join(f"{k} {theirs[k]!r} (now {ours[k]!r})" for k in theirs if theirs[k] != ours[k])
            raise InvalidInputError(
                f"{str(output)!r} is already done with {diff} according to {str(self.path)!r}; a "
                f"batch never rewrites a done output: give another output folder, or delete that "
                f"file and run again"
            )
        return True

    def append(self, record: dict[str, Any]) -> None:
        """Append one record as a JSON line and flush it to the operating system."""
        self._fh.write(json.dumps(record, allow_nan=False) + "\n")
        self._fh.flush()
        self.latest[str(record["output"])] = record

    def remove_stale_temporaries(self, output: Path) -> int:
        """Delete temporary files a killed batch left for ``output``; returns how many.

        :func:`panelrectify.io.atomic_path` writes ``.NAME.<random>.part<suffix>`` beside the
        output and renames it; a process killed mid-write leaves it behind. Only called while
        this manifest's lock is held, so no running batch of this folder is writing it.
        """
        n = 0
        for tmp in output.parent.glob(f".{output.name}.*.part{output.suffix}"):
            try:
                tmp.unlink()
                n += 1
            except FileNotFoundError:
                pass
        return n

    def close(self) -> None:
        """Release the lock and close the file."""
        if not self._fh.closed:
            self._fh.close()
