"""Build a :class:`~panelrectify.rectify.CompactMap` from a calibration's panel → camera model.

* ``CellBilinearMap`` (methods ``local``, ``guided``): its own cells, exactly — the paper's c1…c8
  per cell (:meth:`~panelrectify.mapping.CellBilinearMap.coefficients`) rewritten about each cell's
  top-left dot; the outer cells extend to the panel border as the model's do.
* Every other model (``SmoothMap``, ``ParametricMap``, ``Homography``): the tensor-product
  not-a-knot cubic spline through the model's values on a knot grid every ``step`` panel px, aligned
  with the dot centres, turned into one bicubic polynomial per knot cell. On the dot-aligned grid
  the smooth model's residual spline is reproduced exactly; what remains is the lens part's
  interpolation error, checked at build time against ``tol`` (1e-5 px; at full size the knots at
  the dot centres pass, worst 4.9e-6 px over every pixel: ``bench/bench_rectify.py``).

Only the model's public API is used: ``__call__``, ``coefficients``, ``cell_ok``, ``valid_points``,
``measured``, ``matrix``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..pattern import DotGridSpec
from .compact import CompactMap, Spans, eval_patches

__all__ = ["TOL_PX", "compact_map", "support_spans"]

TOL_PX = 1e-5  # the spline patches' agreement with the model, camera px (checked at build time)
MAX_ERR_PX = 1e-4  # worse than this after the finest knots: refused


def compact_map(model: Any, spec: DotGridSpec, camera_shape: tuple[int, int], *,
                step: float | None = None, tol: float = TOL_PX) -> CompactMap:
    """The compact form of ``model`` on ``spec``'s panel, for captures of ``camera_shape``.

    Parameters
    ----------
    model
        A panel → camera model: ``CellBilinearMap``, ``SmoothMap``, ``ParametricMap`` or
        ``Homography`` (anything callable on ``(N, 2)`` panel points is fitted by patches).
    spec : DotGridSpec
        The display pattern (unit px); its panel size is the output size.
    camera_shape : (int, int)
        ``(height, width)`` of the captures.
    step : float, optional
        Knot spacing of the spline patches in panel px. Default: the dot pitch, halved until the
        patches agree with the model to ``tol`` at the centre of every knot cell (where a cubic
        spline's error peaks). Ignored for ``CellBilinearMap``, whose cells
        are exact.
    tol : float
        Camera px; the default 1e-5 px is 10× below the 1e-4 px the rectification needs (it
        moves a sample by 1e-5 px: < 0.02 DN on the steepest 12-bit edges, ~1700 DN/px).

    Returns
    -------
    CompactMap

    Raises
    ------
    InvalidInputError
        ``spec`` is a printed target (no panel pixel grid), ``step`` is not positive, or the model
        is not finite on the panel (e.g. a homography that maps part of it behind the camera).
    """
    if not isinstance(spec, DotGridSpec) or spec.unit != "px":
        raise InvalidInputError(
            "a compact map needs a display pattern spec (unit 'px'); a printed target's calibration "
            "maps target units to camera px and has no panel pixel grid to rectify onto"
        )
    panel_shape = spec.panel_shape
    if hasattr(model, "coefficients") and hasattr(model, "cell_ok"):
        coef, ox, oy, bx, by = _bilinear_cells(model, spec)
        source = "the per-cell bilinear map (exact)"
    else:
        if step is not None and not (isinstance(step, (int, float)) and math.isfinite(step)
                                     and step > 0):
            raise InvalidInputError(f"step must be a positive number of panel px, got {step!r}")
        pitch = min(spec.pitch_x, spec.pitch_y)
        steps = [float(step)] if step is not None else [pitch / 2**k for k in range(4)]
        for st in steps:
            coef, ox, oy, bx, by = _spline_patches(model, spec, st)
            err = _check_error(model, spec, coef, ox, oy, bx, by)
            if err <= tol:
                break
        if not err <= MAX_ERR_PX:
            raise InvalidInputError(
                f"the {type(model).__name__} model cannot be represented by cubic patches to "
                f"{MAX_ERR_PX:g} camera px (off by {err:.3g} px with knots every {st:g} px); is it "
                f"singular on the panel, e.g. a homography that maps part of it behind the camera?"
            )
        source = (f"bicubic spline patches every {st:g} px through {type(model).__name__} (max "
                  f"{err:.1e} px off it at the cell centres)")
    return CompactMap(coef, ox, oy, bx, by, support_spans(model, spec), panel_shape, camera_shape,
                      source=source)


def _check_error(model: Any, spec: DotGridSpec, *patches: np.ndarray) -> float:
    """Max |patches - model| (camera px) at the centres of the knot cells that hold panel pixels,
    where a cubic spline's interpolation error peaks."""
    coef, ox, oy, bx, by = patches
    h, w = spec.panel_shape
    px, py = _cell_centres(bx, ox, w), _cell_centres(by, oy, h)
    X, Y = np.meshgrid(px, py)
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    return float(np.abs(eval_patches(coef, ox, oy, bx, by, P) - model(P)).max())


# ---------------------------------------------------------------------------------- patches
def _bilinear_cells(model: Any, spec: DotGridSpec) -> tuple[np.ndarray, ...]:
    """The model's c1…c8 per cell, about each cell's top-left dot centre (ox, oy)."""
    c = np.asarray(model.coefficients(), dtype=np.float64)  # (rows-1, cols-1, 8)
    ox = spec.origin_x + spec.pitch_x * np.arange(spec.cols - 1, dtype=np.float64)
    oy = spec.origin_y + spec.pitch_y * np.arange(spec.rows - 1, dtype=np.float64)
    X, Y = ox[None, :], oy[:, None]
    coef = np.zeros((spec.rows - 1, spec.cols - 1, 2, 4, 4))
    for k in range(2):  # u = c1 x + c2 y + c3 x y + c4 with x = X + tx, y = Y + ty
        c1, c2, c3, c4 = (c[..., 4 * k + m] for m in range(4))
        coef[:, :, k, 0, 0] = c4 + c1 * X + c2 * Y + c3 * X * Y
        coef[:, :, k, 1, 0] = c1 + c3 * Y
        coef[:, :, k, 0, 1] = c2 + c3 * X
        coef[:, :, k, 1, 1] = c3
    bx = np.concatenate([[-np.inf], ox[1:], [np.inf]])
    by = np.concatenate([[-np.inf], oy[1:], [np.inf]])
    return coef, ox, oy, bx, by


def _knots(origin: float, step: float, n: int) -> np.ndarray:
    """Knots ``origin + k·step`` covering ``[0, n - 1]`` with two to spare on each side."""
    k0 = math.floor((0.0 - origin) / step) - 2
    k1 = math.ceil((n - 1.0 - origin) / step) + 2
    return origin + step * np.arange(k0, k1 + 1, dtype=np.float64)


def _power_coefficients(nodes: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Not-a-knot cubic interpolation along axis 0; per polynomial piece, its left end and its
    power coefficients ``(4, n_pieces, ...)`` about it (``f^(p)(left) / p!``)."""
    from scipy.interpolate import make_interp_spline

    spl = make_interp_spline(nodes, values, k=3, axis=0)
    left = np.unique(spl.t)[:-1]  # piece m is [left[m], left[m + 1]); scipy evaluates right-limits
    coefs = np.stack([spl(left, nu=p) / math.factorial(p) for p in range(4)])
    return left, coefs


def _spline_patches(model: Any, spec: DotGridSpec, step: float) -> tuple[np.ndarray, ...]:
    h, w = spec.panel_shape
    xs = _knots(spec.origin_x, step, w)
    ys = _knots(spec.origin_y, step, h)
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    M = getattr(model, "matrix", None)
    in_front = M is None or bool((P @ M[2, :2] + M[2, 2] > 0).all())
    with np.errstate(all="ignore"):
        vals = np.asarray(model(P), dtype=np.float64)
    if not in_front or vals.shape != (X.size, 2) or not np.isfinite(vals).all():
        raise InvalidInputError(
            f"the {type(model).__name__} model is not finite everywhere on the panel (and the "
            f"knots {step:g} px beyond it), so it cannot be represented by patches; is part of the "
            f"panel mapped behind the camera?"
        )
    V = vals.reshape(len(ys), len(xs), 2)
    ox, cx = _power_coefficients(xs, V.transpose(1, 0, 2))  # (4, ncx, ny, 2): along x first
    oy, cxy = _power_coefficients(ys, cx.transpose(2, 0, 1, 3))  # (4q, ncy, 4p, ncx, 2)
    coef = np.ascontiguousarray(cxy.transpose(1, 3, 4, 2, 0))  # (ncy, ncx, 2, 4p, 4q)
    bx = np.concatenate([[-np.inf], ox[1:], [np.inf]])
    by = np.concatenate([[-np.inf], oy[1:], [np.inf]])
    return coef, ox, oy, bx, by


def _cell_centres(b: np.ndarray, o: np.ndarray, n: int) -> np.ndarray:
    """Centres of the cells along one axis that hold panel pixels (clipped to ``[0, n - 1]``)."""
    half = 0.5 * (o[1] - o[0]) if len(o) > 1 else 0.5
    with np.errstate(invalid="ignore"):
        mid = 0.5 * (b[:-1] + b[1:])
    mid = np.where(np.isfinite(mid), mid, o + half)  # the outer cells extend to infinity
    return np.unique(np.clip(mid, 0, n - 1))


# ---------------------------------------------------------------------------------- support
def _dot_cell_ok(model: Any, spec: DotGridSpec) -> np.ndarray | None:
    """``(rows-1, cols-1)`` cells of the dot grid with support, or None (support everywhere)."""
    cell_ok = getattr(model, "cell_ok", None)
    if cell_ok is not None:
        return np.asarray(cell_ok, dtype=bool)
    xc = spec.origin_x + spec.pitch_x * (np.arange(spec.cols - 1) + 0.5)
    yc = spec.origin_y + spec.pitch_y * (np.arange(spec.rows - 1) + 0.5)
    centres = np.stack(np.meshgrid(xc, yc), axis=-1).reshape(-1, 2)
    if hasattr(model, "valid_points"):
        return np.asarray(model.valid_points(centres), dtype=bool).reshape(len(yc), len(xc))
    if getattr(model, "measured", None) is not None and hasattr(model, "theta"):
        # a ParametricMap: the same support rule as the SmoothMap built on it with no residual
        # field (public constructor; its valid_points depends only on the measured dots)
        from ..mapping import SmoothMap

        wrapped = SmoothMap(spec, model, np.zeros((spec.rows, spec.cols, 2)), order=2,
                            lam=math.inf, measured=model.measured, sigma_hat=0.0)
        return np.asarray(wrapped.valid_points(centres), dtype=bool).reshape(len(yc), len(xc))
    return None


def support_spans(model: Any, spec: DotGridSpec) -> Spans:
    """Per panel row, the column spans where ``model`` has support (its ``dense_map`` valid).

    Dot-grid models are supported cell by cell (the outer cells extended to the panel border); a
    homography wherever it maps in front of the camera (``w > 0``).
    """
    h, w = spec.panel_shape
    cell_ok = _dot_cell_ok(model, spec)
    if cell_ok is not None:
        cx = np.clip(np.floor((np.arange(w) - spec.origin_x) / spec.pitch_x), 0, spec.cols - 2)
        cy = np.clip(np.floor((np.arange(h) - spec.origin_y) / spec.pitch_y), 0, spec.rows - 2)
        cx, cy = cx.astype(np.intp), cy.astype(np.intp)
        # rows in one cell row share their spans: build the cell rows' masks only
        uniq, inv = np.unique(cy, return_inverse=True)
        per_cell_row = Spans.from_mask(cell_ok[uniq][:, cx])
        return _repeat_rows(per_cell_row, inv, w)
    M = getattr(model, "matrix", None)
    if M is not None:
        x = np.arange(w, dtype=np.float64)[None, :]
        y = np.arange(h, dtype=np.float64)[:, None]
        return Spans.from_mask(M[2, 0] * x + (M[2, 1] * y + M[2, 2]) > 0)
    return Spans(np.arange(h + 1, dtype=np.int64), np.tile([0, w], (h, 1)), w)


def _repeat_rows(base: Spans, rows: np.ndarray, width: int) -> Spans:
    """Spans whose row ``r`` is row ``rows[r]`` of ``base``."""
    counts = np.diff(base.ptr)[rows]
    ptr = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    idx = np.concatenate([np.arange(base.ptr[r], base.ptr[r + 1]) for r in rows]) if len(rows) else []
    return Spans(ptr, base.spans[np.asarray(idx, dtype=np.int64)], width)
