"""The luminance measurement's part of the report: luminance and mura maps, the defect table.

It reads the measurement's one record, :class:`~panelrectify.measure.result.Measurement` (what
``measure`` returns, or :func:`~panelrectify.measure.result.load_measurement` reads back from its
files: a float32 luminance TIFF, an optional mura TIFF, ``defects.json`` and the JSON report).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..measure.defects import DEFECT_KINDS
from ..measure.result import Measurement
from . import figures as F
from .html import esc, figure, fmt, kv_table, note, num, table

__all__ = ["measurement_sections", "block_mean"]

_MAX_ROWS = 1000
_DISPLAY_WIDTH = 1400


def block_mean(values: np.ndarray, factor: int) -> np.ndarray:
    """Mean of ``factor × factor`` blocks, ignoring NaN (NaN where a block has no finite value).

    >>> block_mean(np.array([[1.0, 3.0], [np.nan, 5.0]]), 2).tolist()
    [[3.0]]
    """
    v = np.asarray(values, dtype=np.float64)
    if factor <= 1:
        return v
    h, w = (v.shape[0] // factor) * factor, (v.shape[1] // factor) * factor
    b = v[:h, :w].reshape(h // factor, factor, w // factor, factor)
    fin = np.isfinite(b)
    s = np.where(fin, b, 0.0).sum(axis=(1, 3))
    n = fin.sum(axis=(1, 3))
    out = np.full(s.shape, np.nan)
    np.divide(s, n, out=out, where=n > 0)
    return out


# the measurement report's entries the summary shows (the PSF tables, the estimator's internals and
# per-stage timings stay in the JSON file)
_SHOWN = ("schema_version", "mode", "S", "unit", "photometry.", "estimator", "noise.", "frames.n_",
          "frames.hot_pixels", "coverage.", "luminance.", "flux.", "defects.counts.",
          "defects.thresholds.", "mura.", "timings.total_s")
_MAX_TEXT = 120  # longer strings (e.g. base64 tables) are not shown


def _shown(key: str, value: Any) -> bool:
    if isinstance(value, str) and len(value) > _MAX_TEXT:
        return False
    return any(key == p or (p.endswith(".") and key.startswith(p)) for p in _SHOWN)


def _flat(d: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flat(v, name + ".")
        elif isinstance(v, (int, float, str, bool)) or v is None:
            out.append((name, v))
    return out


def _summary_table(m: Measurement) -> str:
    lum = m.luminance
    fin = np.isfinite(lum)
    v = lum[fin].astype(np.float64)
    rows = [
        ("panel", f"{lum.shape[1]} × {lum.shape[0]} px"),
        ("pixels measured", f'{num(int(fin.sum()), key="measurement.n_measured")} '
                            f'({num(100 * fin.mean(), key="measurement.coverage", suffix=" %")})'),
        ("luminance mean", num(float(v.mean()) if v.size else None, key="measurement.mean")),
        ("luminance p1 / p99", f"{fmt(np.percentile(v, 1) if v.size else None)} / "
                               f"{fmt(np.percentile(v, 99) if v.size else None)}"),
    ]
    counts = {k: sum(d["kind"] == k for d in m.defects) for k in DEFECT_KINDS}
    rows.append(("defects", ", ".join(f'{num(counts[k], key=f"measurement.n_{k}")} {k}'
                                      for k in DEFECT_KINDS)))
    for k, val in [kv for kv in _flat(m.report) if _shown(*kv)][:60]:
        rows.append((k, esc(val) if isinstance(val, str) else num(val, key=f"measurement.report.{k}")))
    return kv_table(rows)


def _extent(shape: tuple[int, int]) -> tuple[float, float, float, float]:
    h, w = shape
    return (-0.5, w - 0.5, h - 0.5, -0.5)


def _defect_table(m: Measurement) -> str:
    if not m.defects:
        return "<p>No defect listed.</p>" if "defects" in m.sources else "<p>No defect file given.</p>"
    order = sorted(m.defects, key=lambda d: (DEFECT_KINDS.index(d["kind"]), -abs(math.log(max(d["relative"], 1e-6)))))
    rows = [[str(d["x"]), str(d["y"]), esc(d["kind"]), fmt(float(d["relative"]), 4)]
            for d in order[:_MAX_ROWS]]
    more = (note(f"The first {_MAX_ROWS} of {len(order)} defects are listed.")
            if len(order) > _MAX_ROWS else "")
    tab = table(["panel x (px)", "panel y (px)", "kind", "relative to local median"], rows,
                numeric=[True, True, False, True], attrs='id="defect-table"')
    return more + f'<div class="scroll">{tab}</div>'


def measurement_sections(m: Measurement) -> Sequence[tuple[str, str, str]]:
    """The measurement's sections: summary and luminance map, mura map, defect table."""
    h, w = m.luminance.shape
    s = max(1, math.ceil(w / _DISPLAY_WIDTH))
    ext = _extent((h // s * s, w // s * s))
    pts = np.array([[d["x"], d["y"]] for d in m.defects], dtype=np.float64).reshape(-1, 2)
    kinds = [d["kind"] for d in m.defects]
    unit = m.report.get("unit")
    unit = unit if isinstance(unit, str) else "the measurement's scale"
    lum_png = F.field_figure(values=block_mean(m.luminance, s), extent=ext, unit="px",
                             cmap="gray", label=f"luminance ({unit})",
                             title="luminance per panel pixel", points=pts if len(pts) else None,
                             point_labels=kinds)
    body = _summary_table(m) + figure(
        lum_png, fig_id="fig-luminance", alt="luminance map",
        caption=(f"Luminance of {esc(m.sources.get('luminance', 'the measurement'))}, shown as "
                 f"means of {s} × {s} panel pixels (colour scale over the 0.5–99.5 % range); defects marked by kind at "
                 f"their panel pixel. Grey: not measured."
                 + "".join(f" Units: {esc(m.report[k])}." for k in ("unit", "units")
                           if isinstance(m.report.get(k), str))))
    out = [("luminance", "Luminance", body)]
    if m.mura is not None:
        dev = 100.0 * (block_mean(m.mura, s) - 1.0)
        png = F.field_figure(values=dev, extent=ext, unit="px", cmap="RdBu_r", centre=0.0,
                             label="deviation from the panel mean (%)", title="mura (low-frequency luminance)")
        out.append(("mura", "Mura", figure(png, fig_id="fig-mura", alt="mura map",
                    caption="Low-frequency luminance relative to the panel mean, % (0 = the mean).")))
    out.append(("defects", f"Defects ({len(m.defects)})", _defect_table(m)))
    return out
