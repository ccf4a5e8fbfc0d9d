"""Building the report: collect the calibration's findings, draw, assemble one HTML file."""

from __future__ import annotations

import datetime
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidInputError
from ..io import atomic_write_bytes, check_image
from .collect import collect
from .html import esc, fmt, page
from ..measure.result import Measurement
from .measurement import measurement_sections
from .sections import calibration_sections

if TYPE_CHECKING:
    from ..calibrate.calibration import Calibration

__all__ = ["build_report", "write_report", "check_report_path"]


def build_report(
    calib: "Calibration",
    *,
    capture: np.ndarray | None = None,
    measurement: Measurement | None = None,
    sources: dict[str, str] | None = None,
    timings: dict[str, float] | None = None,
) -> str:
    """The calibration report as one self-contained HTML document.

    Parameters
    ----------
    calib : Calibration
    capture : (H, W) or (H, W, C) ndarray of uint8, uint16 or float32, optional
        The capture the calibration was made from (``calib.camera_shape``); without it the dots
        are drawn on a black field.
    measurement : Measurement, optional
        A luminance measurement of the same panel: adds its sections.
    sources : dict of str to str, optional
        File names to show (``calibration``, ``capture``).
    timings : dict, optional
        Filled with the seconds each step took.

    Returns
    -------
    str
        The HTML text (figures inline as PNG data URIs; no external resource).

    Raises
    ------
    InvalidInputError
        ``capture`` is not an image of the calibration's camera size; ``measurement`` is of
        another panel size.
    """
    from .. import __version__
    from ..calibrate.calibration import Calibration

    if not isinstance(calib, Calibration):
        raise InvalidInputError(f"calib must be a Calibration, got {type(calib).__name__}")
    if capture is not None:
        capture = check_image(capture, name="capture", allow_color=True, shape=calib.camera_shape)
    if measurement is not None and calib.spec.unit == "px" and measurement.luminance.shape != calib.spec.panel_shape:
        h, w = measurement.luminance.shape
        ph, pw = calib.spec.panel_shape
        raise InvalidInputError(
            f"measurement luminance is {w}x{h} px, expected the calibration's panel {pw}x{ph}; "
            f"is it from this panel?")
    t0 = time.perf_counter()
    found = collect(calib, capture=capture)
    t1 = time.perf_counter()
    src = dict(sources or {})
    secs = list(calibration_sections(found, sources=src, version=__version__))
    if measurement is not None:
        secs += list(measurement_sections(measurement))
    t2 = time.perf_counter()
    steps = dict(found.timings)
    steps["figures and HTML"] = t2 - t1
    steps["total"] = t2 - t0
    if timings is not None:
        timings.update(steps)
    name = Path(src["calibration"]).name if "calibration" in src else "calibration"
    now = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    subtitle = (f"{esc(found.facts['method'])} method · {found.facts['n_used']} of "
                f"{found.facts['n_expected']} dots used · built {esc(now)} by panelrectify "
                f"{esc(__version__)}")
    footer = ("Built in " + ", ".join(f"{esc(k)} {fmt(v, 2)} s" for k, v in steps.items())
              + ". Units: camera px are pixels of the capture, panel px pixels of the panel; "
                "pixel centres at integer coordinates (docs/conventions.md).")
    return page(title=f"Calibration report: {name}", subtitle=subtitle, sections=secs, footer=footer)


def check_report_path(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path if it names an ``.html`` file in an existing folder, else a clear error."""
    p = Path(path)
    if p.suffix.lower() not in (".html", ".htm"):
        raise InvalidInputError(f"the report file name must end in .html, got {str(p)!r}")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidInputError(
            f"cannot write {str(p)!r}: folder {str(folder)!r} does not exist; create it first")
    if p.is_dir():
        raise InvalidInputError(f"cannot write {str(p)!r}: it is a folder")
    return p


def write_report(
    path: str | os.PathLike[str],
    calib: "Calibration",
    *,
    capture: np.ndarray | None = None,
    measurement: Measurement | None = None,
    sources: dict[str, str] | None = None,
    timings: dict[str, float] | None = None,
) -> int:
    """Build the report (:func:`build_report`) and write it atomically; returns its size in bytes."""
    p = check_report_path(path)
    text = build_report(calib, capture=capture, measurement=measurement, sources=sources,
                        timings=timings)
    data = text.encode("utf-8")
    atomic_write_bytes(p, data)
    return len(data)
