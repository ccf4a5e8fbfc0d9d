"""A stand-in estimator with the shared API of ``measure/estimate.py``, used only while that is absent.

Sparse frames: each lit panel pixel's flux is the sum of the corrected frame over the camera
pixels nearest to it among the lit lattice (its cell of ``S × S`` panel px, by the local affine
map); full field: the corrected frame integrated over each panel pixel's camera cell. Neither solves the neighbours' overlap, so the first errs by a few %
(phase-dependent crosstalk) and the second mixes in the neighbours' light (moiré-free at low
frequency, but no deconvolution). ``run.py`` names the estimator it used
in the report; the real one is the estimator helper's ``measure/estimate.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FluxResult", "measure_sparse", "measure_full", "NAME"]

NAME = "stand-in (sparse: nearest-cell sum; full field: flux-conserving box integral; no overlap solved)"


@dataclass
class FluxResult:
    flux: np.ndarray
    sigma: np.ndarray
    psf: Any
    info: dict[str, Any] = field(default_factory=dict)


class _NoPSF:
    def to_dict(self) -> dict[str, Any]:
        return {"model": "none", "note": "the stand-in estimator uses no PSF"}


def measure_sparse(calib: Any, frames: list[np.ndarray], S: int, noise: Any, *, psf: Any = None) -> FluxResult:
    cm = calib.compact_map()
    hp, wp = cm.panel_shape
    H, W = frames[0].shape
    inside = cm.spans.mask()
    flux = np.full((hp, wp), np.nan, np.float32)
    var = np.full((hp, wp), np.nan, np.float32)
    r = int(np.ceil(S * 1.35 / 2)) + 1
    d = np.arange(-r, r + 1)
    for k, fr in enumerate(frames):
        dy, dx = divmod(k, S)
        ys, xs = np.mgrid[dy:hp:S, dx:wp:S]
        ys, xs = ys.ravel(), xs.ravel()
        ok = inside[ys, xs]
        ys, xs = ys[ok], xs[ok]
        p = np.stack([xs, ys], 1).astype(np.float64)
        c = cm.points(p)
        J = cm.jacobian(p)
        Ji = np.linalg.inv(J)
        cx = np.rint(c[:, 0]).astype(np.int64)
        cy = np.rint(c[:, 1]).astype(np.int64)
        qx = cx[:, None, None] + d[None, None, :]
        qy = cy[:, None, None] + d[None, :, None]
        qx, qy = np.broadcast_arrays(qx, qy)
        ox = qx - c[:, 0, None, None]
        oy = qy - c[:, 1, None, None]
        u = Ji[:, 0, 0, None, None] * ox + Ji[:, 0, 1, None, None] * oy
        v = Ji[:, 1, 0, None, None] * ox + Ji[:, 1, 1, None, None] * oy
        cell = (np.abs(u) < S / 2) & (np.abs(v) < S / 2)
        inb = (qx >= 0) & (qx < W) & (qy >= 0) & (qy < H)
        qxc, qyc = np.clip(qx, 0, W - 1), np.clip(qy, 0, H - 1)
        vals = fr[qyc, qxc].astype(np.float64)
        w = cell & inb
        full = (cell & ~inb).sum(axis=(1, 2)) == 0
        f = np.where(w, vals, 0).sum(axis=(1, 2))
        vv = noise.variance(np.maximum(vals, 0).astype(np.float32)) if noise.flat is None else \
            (noise.gain * np.maximum(vals, 0) * noise.flat[qyc, qxc] + noise.read_dn**2) / noise.flat[qyc, qxc] ** 2
        s2 = np.where(w, vv, 0).sum(axis=(1, 2))
        flux[ys[full], xs[full]] = f[full]
        var[ys[full], xs[full]] = s2[full]
    info = {"estimator": NAME, "measured": int(np.isfinite(flux).sum()), "in_view": int(inside.sum())}
    return FluxResult(flux=flux, sigma=np.sqrt(var).astype(np.float32), psf=psf or _NoPSF(), info=info)


def _bilinear(S: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``S`` at (column u, row v), clamped to its edges; float64."""
    h, w = S.shape
    u = np.clip(u, 0, w - 1 - 1e-9)
    v = np.clip(v, 0, h - 1 - 1e-9)
    i0 = np.floor(u).astype(np.int64)
    j0 = np.floor(v).astype(np.int64)
    fu, fv = u - i0, v - j0
    a = S[j0, i0] * (1 - fu) + S[j0, i0 + 1] * fu
    b = S[j0 + 1, i0] * (1 - fu) + S[j0 + 1, i0 + 1] * fu
    return a * (1 - fv) + b * fv


def measure_full(calib: Any, frame: np.ndarray, noise: Any, *, psf: Any = None) -> FluxResult:
    """Flux-conserving box integral: the corrected frame integrated over each panel pixel's cell.

    The cell is the camera box ``|J_xx| × |J_yy|`` around the pixel's camera position (the map's
    rotation, ~0.15°, neglected); the frame is integrated exactly as piecewise constant camera
    pixels through its float64 integral image. Cells tile the view, so every low-frequency mean
    keeps the light exactly (moiré-free); per pixel it mixes in the neighbours' light (no PSF is
    deconvolved). The outermost panel row and column, whose cells reach beyond the lit panel, are NaN.
    """
    cm = calib.compact_map()
    hp, wp = cm.panel_shape
    inside = cm.spans.mask().copy()
    inside[[0, -1], :] = False
    inside[:, [0, -1]] = False
    mx, my, _ = cm.dense_map(dtype=np.float64)
    gxx, gyy = np.gradient(mx, axis=1), np.gradient(my, axis=0)
    H, W = frame.shape
    S = np.zeros((H + 1, W + 1))
    S[1:, 1:] = np.cumsum(np.cumsum(frame.astype(np.float64), axis=0), axis=1)
    flat = noise.flat if noise.flat is not None else np.ones((H, W), np.float32)
    var = (noise.gain * np.maximum(frame.astype(np.float64), 0) * flat + noise.read_dn**2) / np.square(flat)
    V = np.zeros((H + 1, W + 1))
    V[1:, 1:] = np.cumsum(np.cumsum(var, axis=0), axis=1)
    ys, xs = np.nonzero(inside)
    x, y = mx[ys, xs], my[ys, xs]
    hx, hy = 0.5 * np.abs(gxx[ys, xs]), 0.5 * np.abs(gyy[ys, xs])
    u0, u1 = x - hx + 0.5, x + hx + 0.5  # integral-image coordinates: pixel c spans [c, c + 1)
    v0, v1 = y - hy + 0.5, y + hy + 0.5

    def box(T: np.ndarray) -> np.ndarray:
        return _bilinear(T, u1, v1) - _bilinear(T, u0, v1) - _bilinear(T, u1, v0) + _bilinear(T, u0, v0)

    flux = np.full((hp, wp), np.nan, np.float32)
    sig = np.full((hp, wp), np.nan, np.float32)
    flux[ys, xs] = box(S)
    # the box's variance: camera pixels are independent, so about Σ var over the box (its
    # fractional edge pixels counted by area, which slightly overstates them)
    sig[ys, xs] = np.sqrt(np.maximum(box(V), 0))
    info = {"estimator": NAME, "measured": int(np.isfinite(flux).sum()), "in_view": int(cm.spans.mask().sum())}
    return FluxResult(flux=flux, sigma=sig, psf=psf or _NoPSF(), info=info)
