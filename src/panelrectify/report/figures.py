"""The report's figures as PNG bytes, drawn with matplotlib's object API (no pyplot state).

Every function takes plain arrays and returns the PNG; sizes suit a laptop screen (about 1100 px
wide at 100 dpi); every axis and colour bar names its unit (camera px, panel px).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["capture_figure", "crop_png", "distortion_figure", "dot_field_figure",
           "field_figure", "DPI", "WIDTH_IN"]

DPI = 100
WIDTH_IN = 11.0
_MARKERS = ("x", "s", "D", "^", "v", "P", "*", "o", "<", ">")
_COLOURS = ("#ff3030", "#30c0ff", "#ffb000", "#ff60ff", "#60ff60", "#ffffff", "#ff8040",
            "#a0a0ff", "#00ffc0", "#c0c000")


def _frame(aspect: float, *, panels: int = 1, legend_rows: int = 0,
           max_axes_h_in: float = 5.6) -> tuple[Any, list[Any], Any]:
    """A figure ``WIDTH_IN`` wide with ``panels`` image axes side by side and one colour bar.

    The axes are placed by hand (constrained layout draws every figure twice: measured 1.2 s
    against 0.6 s for the capture figure); ``aspect`` is the images' height / width, and the
    figure is as tall as they need (at most ``max_axes_h_in`` inches of image).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    left, gap, cbar, right = 0.75, 0.85, 0.18, 1.05  # inches: y labels, between panels, bar, bar labels
    aw = (WIDTH_IN - left - right - cbar - 0.12 - gap * (panels - 1)) / panels
    ah = aw * aspect
    if ah > max_axes_h_in:
        ah, aw = max_axes_h_in, max_axes_h_in / aspect
    top, bottom = 0.4, 0.62 + 0.22 * legend_rows
    H = top + ah + bottom
    fig = Figure(figsize=(WIDTH_IN, H), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = [fig.add_axes((( left + k * (aw + gap)) / WIDTH_IN, bottom / H, aw / WIDTH_IN, ah / H))
            for k in range(panels)]
    x_bar = left + panels * aw + (panels - 1) * gap + 0.12
    cax = fig.add_axes((x_bar / WIDTH_IN, (bottom + 0.05 * ah) / H, cbar / WIDTH_IN, 0.9 * ah / H))
    return fig, axes, cax


def _marker(n: int) -> dict[str, Any]:
    """Scatter style of category ``n``: a marker and its colour (hollow where the marker has a face)."""
    mk, col = _MARKERS[n % len(_MARKERS)], _COLOURS[n % len(_COLOURS)]
    if mk in "xP*":
        return {"marker": mk, "c": col}
    return {"marker": mk, "facecolors": "none", "edgecolors": col}


def _scatter_categories(ax: Any, xy: np.ndarray, labels: Sequence[str], *, prefix: str,
                        size: float, ncol: int) -> None:
    """One marker style per distinct label, with the count in a legend below the axes."""
    lab = np.asarray(list(labels), dtype=object)
    for n, cat in enumerate(dict.fromkeys(labels)):
        sel = lab == cat
        ax.scatter(xy[sel, 0], xy[sel, 1], s=size, linewidths=1.3,
                   label=f"{prefix}{cat} ({int(sel.sum())})", **_marker(n))
    # at the foot of the figure, below the x label: _frame keeps 0.22 in per legend row there
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 0.005), bbox_transform=ax.figure.transFigure,
              ncol=ncol, fontsize=8, frameon=False, borderaxespad=0.1)


def _panel_axes(ax: Any, extent: tuple[float, float, float, float], unit: str, title: str) -> None:
    """Limits (y down), equal aspect, panel-unit labels and the title."""
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel(f"panel x ({_unit(unit)})")
    ax.set_ylabel(f"panel y ({_unit(unit)})")
    ax.set_title(title, fontsize=11)


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def _vmax(*values: np.ndarray, q: float = 99.5) -> float:
    v = np.concatenate([np.asarray(a, dtype=np.float64).ravel() for a in values])
    v = v[np.isfinite(v)]
    top = float(np.percentile(v, q)) if v.size else 0.0
    return top if top > 0 else 1.0


def capture_figure(
    *,
    camera_shape: tuple[int, int],
    thumb: np.ndarray | None,
    thumb_scale: int,
    dots_xy: np.ndarray,
    dots_value: np.ndarray,
    value_label: str,
    rejected_xy: np.ndarray,
    rejected_category: Sequence[str],
    title: str,
) -> bytes:
    """The capture (or a black field) with the used dots coloured by a value and rejected dots marked.

    Parameters
    ----------
    camera_shape : (int, int)
        ``(height, width)`` of the capture, camera px.
    thumb : (h, w) ndarray of uint8 or None
        The capture downsampled by ``thumb_scale`` (pixel (r, c) covers camera rows
        ``r*s - 0.5 … (r+1)*s - 0.5``); None draws the dots alone.
    dots_xy : (N, 2) ndarray of float64
        Camera (x, y) of the used dots ((x, y), not numpy axis order).
    dots_value : (N,) ndarray of float64
        Their colour value (e.g. residual, camera px).
    rejected_xy : (M, 2) ndarray of float64
    rejected_category : sequence of M str
        One marker and colour per distinct category, with its count in the legend.
    """
    h, w = camera_shape
    fig, (ax,), cax = _frame(h / w, legend_rows=(len(set(rejected_category)) + 1) // 2)
    ax.set_facecolor("black")
    if thumb is not None:
        th, tw = thumb.shape
        ax.imshow(thumb, cmap="gray", vmin=0, vmax=255, interpolation="antialiased",
                  extent=(-0.5, tw * thumb_scale - 0.5, th * thumb_scale - 0.5, -0.5))
    vmax = _vmax(dots_value)
    sc = ax.scatter(dots_xy[:, 0], dots_xy[:, 1], c=dots_value, s=5, cmap="plasma", vmin=0,
                    vmax=vmax, linewidths=0)
    fig.colorbar(sc, cax=cax, label=value_label, extend="max")
    if len(rejected_category):
        _scatter_categories(ax, rejected_xy, rejected_category, prefix="rejected: ", size=36, ncol=2)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)  # y down, as in the image
    ax.set_aspect("equal")
    ax.set_xlabel("camera x (camera px)")
    ax.set_ylabel("camera y (camera px)")
    ax.set_title(title, fontsize=11)
    return _png(fig)


def crop_png(crop: np.ndarray, extent: tuple[float, float, float, float], x: float, y: float,
             *, size: int = 176) -> bytes:
    """A close-up of the capture as a small PNG, enlarged (nearest) and square-root stretched.

    The red cross (with a gap at its centre) marks ``(x, y)``.

    Parameters
    ----------
    crop : (h, w) ndarray of float
        Capture pixels at full resolution.
    extent : (float, float, float, float)
        ``(left, right, bottom, top)`` of the crop in camera px.
    x, y : float
        Camera position to mark with a red cross.
    size : int
        Width of the PNG, px.
    """
    import cv2

    c = np.asarray(crop, dtype=np.float64)
    lo, hi = (np.percentile(c, [1.0, 100.0]) if c.size else (0.0, 1.0))
    v = np.clip((c - lo) / max(hi - lo, 1e-9), 0.0, 1.0) ** 0.5
    f = max(1, size // max(c.shape[1], 1))
    g = np.repeat(np.repeat((v * 255 + 0.5).astype(np.uint8), f, axis=0), f, axis=1)
    rgb = np.ascontiguousarray(np.stack([g, g, g], axis=2))
    px = int(round((x - extent[0]) * f))
    py = int(round((y - extent[3]) * f))
    gap, arm = max(4, f * 3), max(6, f * 4)  # a cross with a gap, so that the dot stays visible
    for ux, uy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        cv2.line(rgb, (px + ux * gap, py + uy * gap), (px + ux * (gap + arm), py + uy * (gap + arm)),
                 (48, 48, 255), 1)
    ok, buf = cv2.imencode(".png", rgb)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise RuntimeError("OpenCV could not encode a PNG")
    return buf.tobytes()


def distortion_figure(*, xs: np.ndarray, ys: np.ndarray, d: np.ndarray, unit: str, title: str,
                      arrows: int = 24) -> bytes:
    """Magnitude of a displacement field with arrows, over the panel.

    Parameters
    ----------
    xs, ys : 1-D ndarray of float64
        Panel x and y of the nodes (``unit``).
    d : (len(ys), len(xs), 2) ndarray of float64
        Displacement (x, y) at each node, camera px; NaN where the map is not valid.
    arrows : int
        About this many arrows along the panel's width.
    """
    mag = np.sqrt((d**2).sum(axis=2))
    dx, dy = xs[1] - xs[0], ys[1] - ys[0]
    ext = (xs[0] - dx / 2, xs[-1] + dx / 2, ys[-1] + dy / 2, ys[0] - dy / 2)
    fig, (ax,), cax = _frame((ext[2] - ext[3]) / (ext[1] - ext[0]))
    im = ax.imshow(mag, cmap="viridis", extent=ext, interpolation="bilinear", vmin=0,
                   vmax=max(float(np.nanmax(mag)) if np.isfinite(mag).any() else 0.0, 1e-9))
    fig.colorbar(im, cax=cax, label="displacement (camera px)")
    st = max(1, len(xs) // arrows)
    X, Y = np.meshgrid(xs[::st], ys[::st])
    U, V = d[::st, ::st, 0], d[::st, ::st, 1]
    m = float(np.nanmax(np.sqrt(U**2 + V**2))) if np.isfinite(U).any() else 0.0
    if m > 0:
        # arrows drawn so that the longest is about 1.5 node spacings, in panel units
        scale = m / (1.5 * st * abs(dx))
        q = ax.quiver(X, Y, U, V, angles="xy", scale_units="xy", scale=scale, color="white",
                      width=0.0018)
        ax.quiverkey(q, 0.86, 1.02, _nice(m), f"{_nice(m):g} camera px", labelpos="E",
                     coordinates="axes", fontproperties={"size": 8})
    _panel_axes(ax, ext, unit, title)
    return _png(fig)


def _nice(v: float) -> float:
    """A round number near ``v`` (1, 2 or 5 times a power of ten, not above it)."""
    if not v > 0:
        return 1.0
    e = 10 ** np.floor(np.log10(v))
    return float(max(c for c in (1, 2, 5) if c * e <= v * 1.0000001) * e)


def _unit(unit: str) -> str:
    return "panel px" if unit == "px" else unit


def dot_field_figure(*, extent: tuple[float, float, float, float], fields: Sequence[tuple[np.ndarray, str]],
                     label: str, unit: str, vmax: float | None = None) -> bytes:
    """Per-dot values as images on the dot grid, side by side, one shared colour scale.

    Parameters
    ----------
    extent : (float, float, float, float)
        ``(left, right, bottom, top)`` of the dot grid in panel units (half a pitch beyond the
        outer dot centres).
    fields : sequence of ((rows, cols) ndarray of float64, str)
        The values (NaN: no value, drawn grey) and each panel's title.
    label : str
        Colour bar label, with its unit.
    """
    import matplotlib

    vmax = _vmax(*[f for f, _ in fields]) if vmax is None else vmax
    n = len(fields)
    aspect = (extent[2] - extent[3]) / (extent[1] - extent[0])
    fig, axes, cax = _frame(aspect, panels=n)
    cmap = matplotlib.colormaps["magma"].with_extremes(bad="#9a9a9a")
    im = None
    for ax, (f, t) in zip(axes, fields):
        im = ax.imshow(np.ma.masked_invalid(f), cmap=cmap, vmin=0, vmax=vmax, extent=extent,
                       interpolation="nearest")
        ax.set_title(t, fontsize=10)
        ax.set_xlabel(f"panel x ({_unit(unit)})")
        ax.set_ylabel(f"panel y ({_unit(unit)})")
    fig.colorbar(im, cax=cax, label=label, extend="max")
    return _png(fig)


def field_figure(*, values: np.ndarray, extent: tuple[float, float, float, float], label: str,
                 title: str, unit: str, cmap: str = "viridis", vmin: float | None = None,
                 vmax: float | None = None, centre: float | None = None,
                 points: np.ndarray | None = None, point_labels: Sequence[str] = (),
                 interpolation: str = "antialiased") -> bytes:
    """A field over the panel (σ map, luminance, mura) with its colour bar and optional markers.

    Parameters
    ----------
    values : (h, w) ndarray of float
        Already downsampled for display; NaN drawn grey.
    extent : (float, float, float, float)
        ``(left, right, bottom, top)`` in panel units.
    centre : float, optional
        Centre a diverging colour scale on this value (``vmin``/``vmax`` symmetric about it).
    points : (K, 2) ndarray of float64, optional
        Panel (x, y) to mark, each with the category in ``point_labels`` (legend with counts).
    interpolation : str
        matplotlib's ``imshow`` interpolation ("bilinear" for smooth fields on coarse nodes).
    """
    import matplotlib

    v = np.asarray(values, dtype=np.float64)
    fin = v[np.isfinite(v)]
    if centre is not None:
        r = float(np.percentile(np.abs(fin - centre), 99.5)) if fin.size else 1.0
        vmin, vmax = centre - max(r, 1e-12), centre + max(r, 1e-12)
    else:
        vmin = float(np.percentile(fin, 0.5)) if vmin is None and fin.size else (vmin or 0.0)
        vmax = float(np.percentile(fin, 99.5)) if vmax is None and fin.size else (vmax or 1.0)
        if not vmax > vmin:
            vmax = vmin + max(abs(vmin) * 1e-6, 1e-12)
    aspect = (extent[2] - extent[3]) / (extent[1] - extent[0])
    n_cat = len(set(point_labels)) if points is not None and len(points) else 0
    fig, (ax,), cax = _frame(aspect, legend_rows=(n_cat + 3) // 4)
    cm = matplotlib.colormaps[cmap].with_extremes(bad="#9a9a9a")
    im = ax.imshow(np.ma.masked_invalid(v), cmap=cm, vmin=vmin, vmax=vmax, extent=extent,
                   interpolation=interpolation)
    fig.colorbar(im, cax=cax, label=label)
    if points is not None and len(points):
        _scatter_categories(ax, points, point_labels, prefix="", size=30, ncol=4)
    _panel_axes(ax, extent, unit, title)
    return _png(fig)
