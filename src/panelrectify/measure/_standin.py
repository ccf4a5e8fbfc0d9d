"""A stand-in estimator with the shared API of ``measure/estimate.py``, used only while that is absent.

Sparse frames: each lit panel pixel's flux is the sum of the corrected frame over the camera
pixels nearest to it among the lit lattice (its cell of ``S × S`` panel px, by the local affine
map); full field: the corrected frame sampled bilinearly at each panel pixel times the local
camera area ``|det J|``. Neither solves the neighbours' overlap, so the first errs by a few %
(phase-dependent crosstalk) and the second carries moiré. ``run.py`` names the estimator it used
in the report; the real one is the estimator helper's ``measure/estimate.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FluxResult", "measure_sparse", "measure_full", "NAME"]

NAME = "stand-in (nearest-cell sum / bilinear sample; no overlap solved)"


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


def measure_full(calib: Any, frame: np.ndarray, noise: Any, *, psf: Any = None) -> FluxResult:
    cm = calib.compact_map()
    hp, wp = cm.panel_shape
    inside = cm.spans.mask()
    flux = np.full((hp, wp), np.nan, np.float32)
    sig = np.full((hp, wp), np.nan, np.float32)
    ys, xs = np.nonzero(inside)
    p = np.stack([xs, ys], 1).astype(np.float64)
    import cv2

    mx, my, _ = cm.dense_map(dtype=np.float32)
    samp = cv2.remap(frame.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=np.nan)
    J = cm.jacobian(p[:: max(1, len(p) // 20000)])
    area = float(np.median(np.abs(np.linalg.det(J))))
    flux[inside] = samp[inside] * area
    fl = cv2.remap(noise.flat, mx, my, cv2.INTER_LINEAR) if noise.flat is not None else 1.0
    v = (noise.gain * np.maximum(samp, 0) * fl + noise.read_dn**2) / np.square(fl)
    sig[inside] = (np.sqrt(v) * area)[inside]
    info = {"estimator": NAME, "measured": int(np.isfinite(flux).sum()), "in_view": int(inside.sum())}
    return FluxResult(flux=flux, sigma=sig, psf=psf or _NoPSF(), info=info)
