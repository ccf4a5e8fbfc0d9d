"""The luminance measurement's part of the report: luminance and mura maps, the defect table.

It reads a small documented input, :class:`Measurement` (arrays and dicts), so that it does not
depend on how the measurement is produced; :func:`load_measurement` builds one from files (a
float32 luminance TIFF, an optional mura TIFF, ``defects.json`` and the measurement's JSON report).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..io import read_json
from ..measure.defects import DEFECT_KINDS
from . import figures as F
from .html import esc, figure, fmt, kv_table, note, num, table

__all__ = ["Measurement", "load_measurement", "measurement_sections", "DEFECT_KINDS",
           "block_mean"]

_MAX_ROWS = 1000
_DISPLAY_WIDTH = 1400


@dataclass(frozen=True)
class Measurement:
    """A luminance measurement of the panel, as the report shows it.

    Attributes
    ----------
    luminance : (H_panel, W_panel) ndarray of float32
        Each panel pixel's light output on one scale over the panel; NaN where not measured.
    mura : (H_panel, W_panel) ndarray of float32, optional
        Low-frequency luminance relative to the panel mean (1 = the mean); shown as % deviation.
    defects : tuple of dict
        ``{"x": int, "y": int, "kind": "dead" | "dim" | "bright", "relative": float}``, panel px;
        ``relative`` is the pixel's luminance over its local median.
    summary : dict
        The measurement's JSON report (uniformity, thresholds, ...): its scalars are listed.
    sources : dict of str to str
        File names, for the captions.
    """

    luminance: np.ndarray
    mura: np.ndarray | None = None
    defects: tuple[dict[str, Any], ...] = ()
    summary: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        lum = np.asarray(self.luminance)
        if lum.ndim != 2 or lum.dtype.kind != "f":
            raise InvalidInputError(
                f"luminance must be a 2-D float array (H_panel, W_panel), got {lum.dtype} {lum.shape}")
        if self.mura is not None:
            m = np.asarray(self.mura)
            if m.shape != lum.shape or m.dtype.kind != "f":
                raise InvalidInputError(
                    f"mura must be a float array of the luminance's shape {lum.shape}, got "
                    f"{m.dtype} {m.shape}")
        h, w = lum.shape
        for k, d in enumerate(self.defects):
            _check_defect(d, k, w, h, self.sources.get("defects", "defects"))


def _check_defect(d: object, k: int, w: int, h: int, where: str) -> None:
    ok = (isinstance(d, dict) and isinstance(d.get("x"), int) and isinstance(d.get("y"), int)
          and d.get("kind") in DEFECT_KINDS and isinstance(d.get("relative"), (int, float)))
    if not ok:
        raise InvalidInputError(
            f"{where}: entry {k} is {str(d)[:120]!r}, expected {{\"x\": int, \"y\": int, \"kind\": "
            f"\"dead\"|\"dim\"|\"bright\", \"relative\": float}}")
    if not (0 <= d["x"] < w and 0 <= d["y"] < h):  # type: ignore[index]
        raise InvalidInputError(
            f"{where}: entry {k} is at panel ({d['x']}, {d['y']}), outside the {w}x{h} panel; "  # type: ignore[index]
            f"is it from another panel?")


def _read_map(path: str | os.PathLike[str], what: str) -> np.ndarray:
    """A float TIFF map of the panel (NaN allowed: pixels not measured)."""
    p = Path(path)
    if not p.is_file():
        raise InvalidInputError(f"{what} {str(p)!r} does not exist")
    if p.suffix.lower() not in (".tif", ".tiff"):
        raise InvalidInputError(f"{what} {str(p)!r} must be a float32 TIFF (.tif, .tiff)")
    import tifffile

    try:
        a = tifffile.imread(p)
    except Exception as exc:  # noqa: BLE001 - the decoder's errors vary; this is the boundary
        raise InvalidInputError(
            f"cannot read {what} {str(p)!r} ({type(exc).__name__}: {exc}); is it a complete TIFF?"
        ) from None
    a = np.squeeze(np.asarray(a))
    if a.ndim != 2 or a.dtype.kind != "f":
        raise InvalidInputError(
            f"{what} {str(p)!r} holds {a.dtype} {a.shape}, expected a 2-D float32 TIFF (the "
            f"measurement's {what} map of the panel)")
    return a


def load_measurement(
    *,
    luminance: str | os.PathLike[str],
    mura: str | os.PathLike[str] | None = None,
    defects: str | os.PathLike[str] | None = None,
    report: str | os.PathLike[str] | None = None,
    panel_shape: tuple[int, int] | None = None,
) -> Measurement:
    """Read a measurement's files (a float32 luminance TIFF, mura TIFF, defects and report JSON).

    Parameters
    ----------
    luminance, mura : path
        Float TIFFs of the panel's shape.
    defects, report : path, optional
        ``defects.json`` (a list, see :class:`Measurement`) and the measurement's JSON report
        (an object).
    panel_shape : (int, int), optional
        ``(height, width)`` the maps must have (the calibration's panel).

    Raises
    ------
    InvalidInputError
        A file is missing, unreadable, of the wrong kind, shape or content.
    """
    sources = {"luminance": str(luminance)}
    lum = _read_map(luminance, "luminance")
    if panel_shape is not None and lum.shape != tuple(panel_shape):
        raise InvalidInputError(
            f"luminance {str(luminance)!r} is {lum.shape[1]}x{lum.shape[0]} px, expected the "
            f"calibration's panel {panel_shape[1]}x{panel_shape[0]}; is it from this panel?")
    mura_a = None
    if mura is not None:
        sources["mura"] = str(mura)
        mura_a = _read_map(mura, "mura")
        if mura_a.shape != lum.shape:
            raise InvalidInputError(
                f"mura {str(mura)!r} is {mura_a.shape[1]}x{mura_a.shape[0]} px, expected the "
                f"luminance's size {lum.shape[1]}x{lum.shape[0]}")
    dl: list[Any] = []
    if defects is not None:
        sources["defects"] = str(defects)
        dl = read_json(defects, "defects file")
        if not isinstance(dl, list):
            raise InvalidInputError(
                f"defects file {str(defects)!r} holds a {type(dl).__name__}, expected a JSON list")
    summ: Any = {}
    if report is not None:
        sources["report"] = str(report)
        summ = read_json(report, "measurement report file")
        if not isinstance(summ, dict):
            raise InvalidInputError(
                f"measurement report {str(report)!r} holds a {type(summ).__name__}, expected a "
                f"JSON object")
    return Measurement(lum, mura_a, tuple(dl), summ, sources)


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
    for k, val in [kv for kv in _flat(m.summary) if _shown(*kv)][:60]:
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
    unit = m.summary.get("unit")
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
                 + "".join(f" Units: {esc(m.summary[k])}." for k in ("unit", "units")
                           if isinstance(m.summary.get(k), str))))
    out = [("luminance", "Luminance", body)]
    if m.mura is not None:
        dev = 100.0 * (block_mean(m.mura, s) - 1.0)
        png = F.field_figure(values=dev, extent=ext, unit="px", cmap="RdBu_r", centre=0.0,
                             label="deviation from the panel mean (%)", title="mura (low-frequency luminance)")
        out.append(("mura", "Mura", figure(png, fig_id="fig-mura", alt="mura map",
                    caption="Low-frequency luminance relative to the panel mean, % (0 = the mean).")))
    out.append(("defects", f"Defects ({len(m.defects)})", _defect_table(m)))
    return out
