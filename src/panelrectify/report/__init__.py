"""The calibration report: one self-contained HTML file a person opens in a browser.

``build_report(calib, capture=...)`` returns the HTML; ``write_report(path, calib, ...)`` writes it
atomically. Modules: :mod:`.adapter` (what is read from a calibration), :mod:`.collect` (the
numbers and small arrays shown), :mod:`.figures` (PNG figures), :mod:`.sections` and
:mod:`.measurement` (the calibration's and a luminance measurement's sections), :mod:`.html`
(the page). ``panelrectify report`` is its command.
"""

from __future__ import annotations

from .build import build_report, check_report_path, write_report
from ..measure.result import Measurement, load_measurement

__all__ = ["build_report", "write_report", "check_report_path", "Measurement", "load_measurement"]
