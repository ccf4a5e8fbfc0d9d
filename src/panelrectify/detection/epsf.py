"""The effective PSF of the dot image, estimated from the dots themselves, and centres fitted with it.

:class:`EPSFModel` is Anderson & King's (2000) effective PSF — the fraction of a dot's light that
falls in a pixel at offset ``(dx, dy)`` from the dot's position, pixel response included — sampled
``oversampling`` times per pixel, one per field region on a ``(ny, nx)`` grid and blended
bilinearly between region centres, so it follows a blur that changes over the view. Its
reference point is its **centre of light** (first moment), so a dot fitted with it is placed at
its own centre of light whatever the blur's shape (a coma's tail, an asymmetric defocus), not at
the peak that a Gaussian-weighted centroid follows. :func:`build_epsf` stacks the dots' windows
(background-subtracted with :mod:`.background`, flux-normalised) and refines the ePSF by the
binned mean of the residuals, as photutils' ``EPSFBuilder``; :func:`fit_epsf` fits each dot's
position and flux by Gauss–Newton on bicubic (Keys) interpolation of the model.
:class:`EPSFCentroid` runs both from weighted-centroid starts. Method and measurements:
``docs/detection.md``, "Effective PSF".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from ..errors import InvalidInputError
from .background import window_background
from .centroid import OK, DotMeasurement, WeightedCentroid, measure_windows, window_stack

__all__ = ["EPSFCentroid", "EPSFModel", "PSFAsymmetry", "build_epsf", "fit_epsf", "psf_asymmetry"]

EPSF_VERSION = 1
#: how far (in region spacings) the fit extrapolates the blend beyond the outermost region centres
EXTRAPOLATE = 0.0
#: ``centroid="auto"`` takes the ePSF where the weighted centres' field of offsets from the dots'
#: light centres (RMS over blocks of the grid, camera px) exceeds both this and AUTO_SE of its own
#: standard errors. Measured (scale 0.25, block medians of 4 x 6 blocks): symmetric PSFs 0.0010 -
#: 0.0025 px, each at 0.8-1.1 of its standard error (default blur on paper and fisheye, wide
#: blur sigma 1.8, glare + backlight step); the coma preset (split 1.5 px) 0.040 px, 21x.
#: A field of 0.002 px is 3-6x the smooth map's own error at full size, which it would add to.
AUTO_MIN_PX = 0.002
AUTO_SE = 4.0


@dataclass(frozen=True, eq=False)
class EPSFModel:
    """A spatially varying effective PSF of the dot image (camera px).

    Attributes
    ----------
    data : (ny, nx, S, S) ndarray of float64
        The ePSF of each region on an oversampled grid: ``data[r, c, a, b]`` is the fraction of
        a dot's flux in a pixel whose centre lies at ``((b - h) / os - ref_x, (a - h) / os - ref_y)``
        from the dot's position, ``h = (S - 1) / 2``; each sums to ``os²``.
    ref : (ny, nx, 2) ndarray of float64
        Each region's centre of light on that grid (px; subtracted, so that the model's first
        moment is zero at the dot's position).
    centres_x : (nx,) ndarray of float64
        Camera x of the nodes (columns of regions), from the first dot to the last; ``centres_y``
        ``(ny,)`` likewise. A dot's ePSF is the bilinear blend of the four nodes around it.
    oversampling : int
    n_dots : (ny, nx) ndarray of int64
        Dots nearest to each node.
    camera_shape : (int, int)
    """

    data: np.ndarray
    ref: np.ndarray
    centres_x: np.ndarray
    centres_y: np.ndarray
    oversampling: int
    n_dots: np.ndarray
    camera_shape: tuple[int, int]

    @property
    def radius(self) -> float:
        """Half extent of the grid, px."""
        return (self.data.shape[-1] - 1) / 2.0 / self.oversampling

    def evaluate(self, xy: object, dxy: object) -> np.ndarray:
        """The ePSF of the dot at camera ``xy`` ``(N, 2)`` at pixel offsets ``dxy`` ``(N, M, 2)`` (x, y),
        ``(N, M)`` float64 (0 beyond the grid)."""
        p = np.ascontiguousarray(np.asarray(xy, np.float64).reshape(-1, 2))
        d = np.ascontiguousarray(np.asarray(dxy, np.float64).reshape(len(p), -1, 2))
        out = np.empty(d.shape[:2])
        _evaluate_kernel(self.data, self.ref, self.centres_x, self.centres_y,
                         float(self.oversampling), p, d, out)
        return out

    def centre_of_light(self) -> np.ndarray:
        """``(ny, nx, 2)``: the first moment of each region's model about the reference point, px
        (zero up to rounding: a check)."""
        S = self.data.shape[-1]
        t = (np.arange(S) - (S - 1) / 2.0) / self.oversampling
        tot = self.data.sum(axis=(2, 3))
        mx = (self.data * t[None, None, None, :]).sum(axis=(2, 3)) / tot - self.ref[..., 0]
        my = (self.data * t[None, None, :, None]).sum(axis=(2, 3)) / tot - self.ref[..., 1]
        return np.stack([mx, my], axis=-1)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"data": self.data, "ref": self.ref, "centres_x": self.centres_x,
                "centres_y": self.centres_y, "n_dots": self.n_dots}

    def params(self) -> dict[str, Any]:
        return {"model": "EPSFModel", "version": EPSF_VERSION, "oversampling": self.oversampling,
                "camera_shape": list(self.camera_shape), "regions": list(self.data.shape[:2])}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any]) -> "EPSFModel":
        """Rebuild from :meth:`to_arrays` and :meth:`params`; raises ``ValueError`` on a mismatch."""
        if params.get("model") != "EPSFModel" or params.get("version") != EPSF_VERSION:
            raise ValueError(f"not an EPSFModel of version {EPSF_VERSION}: {params!r}")
        data = np.asarray(arrays["data"], np.float64)
        ny, nx = data.shape[:2]
        ref = np.asarray(arrays["ref"], np.float64)
        cx = np.asarray(arrays["centres_x"], np.float64)
        cy = np.asarray(arrays["centres_y"], np.float64)
        if data.ndim != 4 or data.shape[2] != data.shape[3] or ref.shape != (ny, nx, 2) or cx.shape != (nx,) or cy.shape != (ny,):
            raise ValueError(f"ePSF arrays of inconsistent shapes: data {data.shape}, ref {ref.shape}, "
                             f"centres {cx.shape} {cy.shape}")
        return cls(data=data, ref=ref, centres_x=cx, centres_y=cy,
                   oversampling=int(params["oversampling"]),
                   n_dots=np.asarray(arrays["n_dots"], np.int64),
                   camera_shape=tuple(int(v) for v in params["camera_shape"]))  # type: ignore[arg-type]

    def __repr__(self) -> str:
        ny, nx, S, _ = self.data.shape
        return (f"EPSFModel({nx}x{ny} regions, {S}x{S} samples at {self.oversampling}x, "
                f"{int(self.n_dots.sum())} dots)")


# ------------------------------------------------------------------------------------ kernels
@numba.njit(cache=True, inline="always")
def _keys(t):  # pragma: no cover - compiled
    """Keys' cubic convolution kernel (a = -0.5) and its derivative at t."""
    a = abs(t)
    if a < 1.0:
        v = (1.5 * a - 2.5) * a * a + 1.0
        dv = (4.5 * a - 5.0) * a
    elif a < 2.0:
        v = ((-0.5 * a + 2.5) * a - 4.0) * a + 2.0
        dv = (-1.5 * a + 5.0) * a - 4.0
    else:
        return 0.0, 0.0
    return v, (dv if t >= 0 else -dv)


@numba.njit(cache=True, inline="always")
def _interp(G, gx, gy):  # pragma: no cover - compiled
    """Bicubic value and gradient (per grid unit) of grid G at fractional index (gx, gy)."""
    S = G.shape[0]
    ix = int(math.floor(gx))
    iy = int(math.floor(gy))
    if ix < 1 or iy < 1 or ix > S - 3 or iy > S - 3:
        return 0.0, 0.0, 0.0
    v = 0.0
    vx = 0.0
    vy = 0.0
    for a in range(-1, 3):
        ky, dky = _keys(gy - (iy + a))
        for b in range(-1, 3):
            kx, dkx = _keys(gx - (ix + b))
            g = G[iy + a, ix + b]
            v += g * kx * ky
            vx += g * dkx * ky
            vy += g * kx * dky
    return v, vx, vy


@numba.njit(cache=True, inline="always")
def _axis_cell(X, cs, ext):  # pragma: no cover - compiled
    """Along one axis of region centres ``cs``: the lower centre's index and the fraction towards
    the next one (clipped to [-ext, 1 + ext]); ``(0, 0.0)`` for a single centre."""
    n = cs.shape[0]
    if n == 1:
        return 0, 0.0
    i0 = 0
    while i0 < n - 2 and X > cs[i0 + 1]:
        i0 += 1
    return i0, min(max((X - cs[i0]) / (cs[i0 + 1] - cs[i0]), -ext), 1.0 + ext)


@numba.njit(cache=True, inline="always")
def _region_weights(X, Y, cxs, cys, wts, idx, ext=0.0):  # pragma: no cover - compiled
    """Bilinear weights of the (up to) 4 regions around camera (X, Y): fills idx (4, 2), wts (4,).
    Beyond the outermost region centres the blend is extrapolated linearly by up to ``ext`` of a
    region (the weights still sum to 1, so the blend's centre of light stays at zero)."""
    nx = cxs.shape[0]
    ny = cys.shape[0]
    i0, fx = _axis_cell(X, cxs, ext)
    j0, fy = _axis_cell(Y, cys, ext)
    m = 0
    for a in range(2):
        for b in range(2):
            j = min(j0 + a, ny - 1)
            i = min(i0 + b, nx - 1)
            wy = fy if a == 1 else 1.0 - fy
            wx = fx if b == 1 else 1.0 - fx
            idx[m, 0] = j
            idx[m, 1] = i
            wts[m] = wx * wy
            m += 1


@numba.njit(cache=True, inline="always")
def _model(data, ref, idx, wts, os, h, dx, dy):  # pragma: no cover - compiled
    """Blended ePSF value and gradient (per px of dx, dy) at pixel offset (dx, dy)."""
    v = 0.0
    vx = 0.0
    vy = 0.0
    for m in range(4):
        if wts[m] == 0.0:
            continue
        j = idx[m, 0]
        i = idx[m, 1]
        g, gx, gy = _interp(data[j, i], (dx + ref[j, i, 0]) * os + h, (dy + ref[j, i, 1]) * os + h)
        v += wts[m] * g
        vx += wts[m] * gx * os
        vy += wts[m] * gy * os
    return v, vx, vy


@numba.njit(cache=True, parallel=True)
def _evaluate_kernel(data, ref, cxs, cys, os, p, d, out):  # pragma: no cover - compiled
    h = (data.shape[2] - 1) / 2.0
    for k in numba.prange(p.shape[0]):
        idx = np.empty((4, 2), np.int64)
        wts = np.empty(4)
        _region_weights(p[k, 0], p[k, 1], cxs, cys, wts, idx, EXTRAPOLATE)
        for q in range(d.shape[1]):
            out[k, q] = _model(data, ref, idx, wts, os, h, d[k, q, 0], d[k, q, 1])[0]


@numba.njit(cache=True)
def _accumulate(G, S_acc, W_acc, data, ref, cxs, cys, os, use_model, sig, origin, cxy, flux,
                ok):  # pragma: no cover - compiled
    """Bin each window pixel's flux-normalised value (or its residual about the current model) at
    its offset from the dot's centre, weighted by the dot's region weights."""
    n, w, _ = sig.shape
    S = G.shape[2]
    h = (S - 1) / 2.0
    idx = np.empty((4, 2), np.int64)
    wts = np.empty(4)
    for k in range(n):
        if not ok[k]:
            continue
        X = cxy[k, 0]
        Y = cxy[k, 1]
        _region_weights(X, Y, cxs, cys, wts, idx)
        lx = X - origin[k, 0]
        ly = Y - origin[k, 1]
        for yy in range(w):
            for xx in range(w):
                dx = xx - lx
                dy = yy - ly
                val = sig[k, yy, xx] / flux[k]
                if use_model:
                    val -= _model(data, ref, idx, wts, os, h, dx, dy)[0]
                for m in range(4):
                    if wts[m] == 0.0:
                        continue
                    j = idx[m, 0]
                    i = idx[m, 1]
                    # each region's grid in its own frame: offset plus its reference point
                    bx = int(math.floor((dx + ref[j, i, 0]) * os + h + 0.5))
                    by = int(math.floor((dy + ref[j, i, 1]) * os + h + 0.5))
                    if bx < 0 or by < 0 or bx >= S or by >= S:
                        continue
                    S_acc[j, i, by, bx] += wts[m] * val
                    W_acc[j, i, by, bx] += wts[m]


@numba.njit(cache=True, parallel=True)
def _fit_kernel(data, ref, cxs, cys, os, sig, origin, start, n_iter, lim, out):  # pragma: no cover
    """Gauss-Newton fit of (x, y, flux) per window; out columns: x, y (full image), flux, code."""
    n, w, _ = sig.shape
    h = (data.shape[2] - 1) / 2.0
    for k in numba.prange(n):
        idx = np.empty((4, 2), np.int64)
        wts = np.empty(4)
        mv = np.empty((w, w))  # the model and its gradient at this step's position, per pixel
        mvx = np.empty((w, w))
        mvy = np.empty((w, w))
        out[k, 0] = np.nan
        out[k, 1] = np.nan
        out[k, 2] = np.nan
        out[k, 3] = 3.0
        if not (np.isfinite(start[k, 0]) and np.isfinite(start[k, 1])):
            continue
        px = start[k, 0] - origin[k, 0]
        py = start[k, 1] - origin[k, 1]
        F = 0.0
        good = True
        for it in range(n_iter):
            _region_weights(px + origin[k, 0], py + origin[k, 1], cxs, cys, wts, idx, EXTRAPOLATE)
            # flux by linear least squares at the current position
            spp = 0.0
            spd = 0.0
            for yy in range(w):
                for xx in range(w):
                    v, vx, vy = _model(data, ref, idx, wts, os, h, xx - px, yy - py)
                    mv[yy, xx] = v
                    mvx[yy, xx] = vx
                    mvy[yy, xx] = vy
                    spp += v * v
                    spd += v * sig[k, yy, xx]
            if not spp > 0:
                good = False
                break
            F = spd / spp
            a11 = 0.0
            a12 = 0.0
            a22 = 0.0
            b1 = 0.0
            b2 = 0.0
            for yy in range(w):
                for xx in range(w):
                    r = sig[k, yy, xx] - F * mv[yy, xx]
                    jx = -F * mvx[yy, xx]  # d model / d px
                    jy = -F * mvy[yy, xx]
                    a11 += jx * jx
                    a12 += jx * jy
                    a22 += jy * jy
                    b1 += jx * r
                    b2 += jy * r
            det = a11 * a22 - a12 * a12
            if not det > 0:
                good = False
                break
            sx = (a22 * b1 - a12 * b2) / det
            sy = (a11 * b2 - a12 * b1) / det
            sx = min(max(sx, -0.5), 0.5)
            sy = min(max(sy, -0.5), 0.5)
            px += sx
            py += sy
            if abs(sx) < 1e-6 and abs(sy) < 1e-6:
                break
        c = (w - 1) / 2.0
        if not good or not F > 0:
            continue
        if abs(px - c) > lim or abs(py - c) > lim:
            out[k, 3] = 4.0
            continue
        out[k, 0] = px + origin[k, 0]
        out[k, 1] = py + origin[k, 1]
        out[k, 2] = F
        out[k, 3] = 0.0


# ---------------------------------------------------------------------------------- the API
def _signal(image: np.ndarray, xy: np.ndarray, half: int) -> tuple[np.ndarray, ...]:
    """Windows at ``xy`` minus their fitted background: ``(signal, origin, inside, noise)``."""
    stack, origin, inside = window_stack(image, np.where(np.isfinite(xy), xy, -1e9), half)
    s = stack.astype(np.float64)
    bg, noise = window_background(s)
    return np.ascontiguousarray(s - bg), np.ascontiguousarray(origin, np.float64), inside, noise


def _region_centres(xy: np.ndarray, shape: tuple[int, int],
                    regions: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The nodes of the blend: ``regions`` per axis from the first to the last dot (so every dot
    lies between nodes and the blend never extrapolates); the frame's centre where there is one."""
    H, W = shape
    ny, nx = regions
    ok = np.isfinite(xy).all(axis=1)
    lo = xy[ok].min(axis=0) if ok.any() else np.array([0.0, 0.0])
    hi = xy[ok].max(axis=0) if ok.any() else np.array([W - 1.0, H - 1.0])
    cx = np.linspace(lo[0], hi[0], nx) if nx > 1 else np.array([(W - 1) / 2.0])
    cy = np.linspace(lo[1], hi[1], ny) if ny > 1 else np.array([(H - 1) / 2.0])
    return cx, cy


def build_epsf(
    image: np.ndarray,
    xy: object,
    *,
    half_window: int,
    regions: tuple[int, int] = (4, 6),
    oversampling: int = 4,
    n_iter: int = 3,
    smooth: bool = True,
    n_passes: int = 4,
    ref_radius: float | None = None,
) -> tuple[EPSFModel, np.ndarray]:
    """Estimate the ePSF from the dots at camera ``xy`` and refit them with it, ``n_iter`` times.

    >>> import numpy as np
    >>> yy, xx = np.mgrid[0:120, 0:160]
    >>> rng = np.random.default_rng(0)
    >>> g = np.meshgrid(np.arange(10, 150, 12.0), np.arange(10, 110, 12.0))
    >>> true = np.stack(g, -1).reshape(-1, 2) + rng.uniform(-0.5, 0.5, (108, 2))
    >>> img = np.zeros(yy.shape)
    >>> for x, y in true:  # lopsided: a core 0.3 px left, a tail 0.7 px right (fluxes 7 : 3)
    ...     img += np.exp(-((xx - x + 0.3) ** 2 + (yy - y) ** 2) / 1.6)
    ...     img += 0.12 / 0.7 * np.exp(-((xx - x - 0.7) ** 2 + (yy - y) ** 2) / 4.0)
    >>> model, fitted = build_epsf(1000 * img, true + 0.2, half_window=6, regions=(1, 1))
    >>> model.data.shape[:2], bool(np.abs(model.centre_of_light()).max() < 1e-9)
    ((1, 1), True)
    >>> bool(np.abs(fitted - true).max() < 0.01)   # on the centre of light, not the core
    True

    Parameters
    ----------
    image : (H, W) ndarray
        Bright dots on a dark background (invert dark-dot captures first). Not modified.
    xy : (N, 2) array_like of float
        Starting camera (x, y) of the dots ((x, y), not numpy axis order), e.g. weighted
        centroids; NaN rows are skipped.
    half_window : int
        Windows of ``2 half_window + 1`` px, as the centroid stage's.
    regions : (int, int)
        ``(ny, nx)`` field regions; each needs a few hundred dots (4 x 6 on the paper's 5184).
    oversampling : int
        Samples of the ePSF per pixel and axis.
    n_iter : int
        Build-and-refit rounds (the first from the starting positions).
    smooth : bool
        Smooth each update with a [1, 2, 1] / 4 kernel per axis of the oversampled grid.
    n_passes : int
        Residual passes per round (each adds the binned mean residual about the current model).
    ref_radius : float or None
        Take each grid's centre of light within this radius (px) of its current reference point
        instead of over the whole grid (None). Within 5 px the common shift under a glare band
        falls from 0.0011 to 0.0002 px, but a coma's tail is cut (scale 0.25: dot RMS 0.0109 →
        0.0143 px); within 7 px, 0.0006 px and no loss. An option until an adaptive radius is
        measured.

    Returns
    -------
    (EPSFModel, (N, 2) ndarray)
        The model and the dots' fitted camera (x, y) (NaN where a fit failed).
    """
    img = np.asarray(image)
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    os_ = int(oversampling)
    if os_ < 1 or os_ > 16:
        raise InvalidInputError(f"oversampling must be 1..16, got {oversampling!r}")
    ny, nx = (int(v) for v in regions)
    if ny < 1 or nx < 1:
        raise InvalidInputError(f"regions must be two positive ints (ny, nx), got {regions!r}")
    hw = int(half_window)
    sig, origin, inside, _ = _signal(img, p, hw)
    R = hw + 1.5
    S = 2 * int(math.ceil(R * os_)) + 1
    cx, cy = _region_centres(p, img.shape[:2], (ny, nx))
    data = np.zeros((ny, nx, S, S))
    ref = np.zeros((ny, nx, 2))
    cur = p.copy()
    ok = inside & np.isfinite(p).all(axis=1)
    flux = np.where(ok, sig.sum(axis=(1, 2)), np.nan)
    ok &= flux > 0
    t = (np.arange(S) - (S - 1) / 2.0) / os_
    kern = np.array([0.25, 0.5, 0.25])
    frame = np.zeros_like(ref)  # the grids' frame relative to the current positions
    for it in range(max(int(n_iter), 1)):
        for sub in range(n_passes + 1 if it == 0 else n_passes):  # the raw stack, then residuals
            acc = np.zeros_like(data)
            wacc = np.zeros_like(data)
            _accumulate(data, acc, wacc, data, frame, cx, cy, float(os_), it > 0 or sub > 0, sig,
                        origin, cur, np.where(ok, flux, 1.0), ok)
            upd = np.where(wacc > 0, acc / np.where(wacc > 0, wacc, 1.0), 0.0)
            if smooth:
                from scipy.ndimage import convolve1d

                upd = convolve1d(convolve1d(upd, kern, axis=2, mode="constant"), kern, axis=3,
                                 mode="constant")
            data = upd if (it == 0 and sub == 0) else data + upd
            data = _normalise(data, os_)
        # the reference point: each grid's centre of light; fitted positions are then centres of light
        ref = _first_moment(data, t, frame, ref_radius)
        fitted, F = _fit(data, ref, cx, cy, os_, sig, origin, np.where(ok[:, None], cur, np.nan), hw)
        good = np.isfinite(fitted).all(axis=1)
        cur = np.where(good[:, None], fitted, cur)
        flux = np.where(good, F, flux)
        ok &= good
        frame = ref
    # dots per region (weight > 1/2: nearest region)
    n_dots = np.zeros((ny, nx), np.int64)
    if ok.any():
        ix = np.abs(cur[ok, 0][:, None] - cx[None, :]).argmin(axis=1)
        iy = np.abs(cur[ok, 1][:, None] - cy[None, :]).argmin(axis=1)
        np.add.at(n_dots, (iy, ix), 1)
    model = EPSFModel(data=data, ref=ref, centres_x=cx, centres_y=cy, oversampling=os_,
                      n_dots=n_dots, camera_shape=(int(img.shape[0]), int(img.shape[1])))
    return model, np.where(ok[:, None], cur, np.nan)


def _first_moment(data: np.ndarray, t: np.ndarray, frame: np.ndarray,
                  radius: float | None) -> np.ndarray:
    """Each grid's centre of light (px), over the whole grid or within ``radius`` of the frame's
    current reference point."""
    if radius is None:
        w = np.ones(data.shape[2:])[None, None]
    else:
        dx = t[None, None, None, :] - frame[..., 0, None, None]
        dy = t[None, None, :, None] - frame[..., 1, None, None]
        w = (dx**2 + dy**2 <= radius**2).astype(np.float64)
    tot = (data * w).sum(axis=(2, 3))
    return np.stack([(data * w * t[None, None, None, :]).sum(axis=(2, 3)) / tot,
                     (data * w * t[None, None, :, None]).sum(axis=(2, 3)) / tot], axis=-1)


def _normalise(data: np.ndarray, os_: int) -> np.ndarray:
    tot = data.sum(axis=(2, 3), keepdims=True)
    return np.where(tot > 0, data * (os_**2) / np.where(tot > 0, tot, 1.0), data)


def _fit(data, ref, cx, cy, os_, sig, origin, start, hw, n_iter: int = 8):
    out = np.empty((len(sig), 4))
    if len(sig):
        _fit_kernel(data, ref, cx, cy, float(os_), sig, origin, np.ascontiguousarray(start),
                    int(n_iter), float(hw - 1.0), out)
    return out[:, :2], out[:, 2]


def fit_epsf(model: EPSFModel, image: np.ndarray, xy: object, *, half_window: int,
             n_iter: int = 8) -> DotMeasurement:
    """Fit each dot near ``xy`` ``(N, 2)`` with ``model``: its position (the centre of light) and flux.

    Each ``(2 half_window + 1)²`` window, minus its border's robust quadratic background, is fitted
    by least squares with ``flux × ePSF(x − x0, y − y0)`` (Gauss–Newton on the bicubic model).
    Returns a :class:`~panelrectify.detection.DotMeasurement` (flux: the fitted flux, DN).
    """
    if not isinstance(model, EPSFModel):
        raise InvalidInputError(f"model must be an EPSFModel, got {type(model).__name__}")
    img = np.asarray(image)
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    hw = int(half_window)
    if hw + 1 > model.radius:
        raise InvalidInputError(f"half_window {hw} needs an ePSF of radius >= {hw + 1} px; this one "
                                f"has {model.radius:g}")
    sig, origin, inside, noise = _signal(img, p, hw)
    fitted, F = _fit(model.data, model.ref, model.centres_x, model.centres_y, model.oversampling,
                     sig, origin, np.where(inside[:, None], p, np.nan), hw, n_iter)
    ok = np.isfinite(fitted).all(axis=1) & inside
    code = np.where(ok, OK, np.where(inside, 3, 1)).astype(np.int8)
    stack, _, _ = window_stack(img, np.where(np.isfinite(p), p, -1e9), hw)
    return DotMeasurement(xy=np.where(ok[:, None], fitted, np.nan), flux=np.where(ok, F, np.nan),
                          area=np.zeros(len(p), np.int64),
                          peak=np.where(inside, stack.reshape(len(p), -1).max(axis=1), np.nan),
                          background=np.full(len(p), np.nan), ok=ok, code=code, noise=noise)


class EPSFCentroid:
    """Centres fitted with the dots' own effective PSF (see the module docstring).

    ``detect_grid(..., centroid="epsf")`` measures every dot with a :class:`WeightedCentroid`
    first (its width from the dots' size, as ``"weighted"``), builds the ePSF from the ordinary
    dots with those starts and refits them with it; the model is kept on the detection
    (``GridDetection.epsf``) and the calibration (``Calibration.epsf``).

    Parameters
    ----------
    regions : (int, int) or None
        ``(ny, nx)`` field regions; None: about 200 dots per region, at most 4 x 6.
    oversampling, n_iter, n_passes : int
        As :func:`build_epsf`.
    ref_radius : float or None
        As :func:`build_epsf`.
    """

    def __init__(self, *, regions: tuple[int, int] | None = None, oversampling: int = 4,
                 n_iter: int = 3, n_passes: int = 4, ref_radius: float | None = None) -> None:
        if regions is not None and (len(regions) != 2 or min(int(v) for v in regions) < 1):
            raise InvalidInputError(f"regions must be None or two positive ints, got {regions!r}")
        self.regions = None if regions is None else (int(regions[0]), int(regions[1]))
        self.oversampling = int(oversampling)
        self.n_iter = int(n_iter)
        self.n_passes = int(n_passes)
        self.ref_radius = ref_radius

    def regions_for(self, n_dots: int, shape: tuple[int, int]) -> tuple[int, int]:
        if self.regions is not None:
            return self.regions
        H, W = shape
        n_reg = max(1, min(24, n_dots // 200))
        nx = max(1, min(6, int(round(math.sqrt(n_reg * W / H)))))
        ny = max(1, min(4, n_reg // nx))
        return ny, nx

    def measure_image(self, image: np.ndarray, start: np.ndarray, weighted: WeightedCentroid,
                      half_window: int, *, first: DotMeasurement | None = None,
                      model: EPSFModel | None = None
                      ) -> tuple[DotMeasurement, EPSFModel | None]:
        """Weighted centroids at ``start`` (or ``first``, those already measured), then the ePSF
        built from them and the dots refitted; with ``model``, the dots fitted with that ePSF
        (built from another capture of the view) instead of a new one."""
        m0 = first if first is not None else measure_windows(image, start, half_window=half_window,
                                                             centroid=weighted)
        good = m0.ok
        if model is not None:
            sig, origin, inside, _ = _signal(np.asarray(image), np.where(good[:, None], m0.xy, np.nan),
                                             half_window)
            fitted, _ = _fit(model.data, model.ref, model.centres_x, model.centres_y,
                             model.oversampling, sig, origin,
                             np.where((good & inside)[:, None], m0.xy, np.nan), half_window)
        elif good.sum() < 20:
            return m0, None
        else:
            regions = self.regions_for(int(good.sum()), image.shape[:2])
            model, fitted = build_epsf(image, np.where(good[:, None], m0.xy, np.nan),
                                       half_window=half_window, regions=regions,
                                       oversampling=self.oversampling, n_iter=self.n_iter,
                                       n_passes=self.n_passes, ref_radius=self.ref_radius)
        ok = good & np.isfinite(fitted).all(axis=1)
        xy = np.where(ok[:, None], fitted, np.nan)
        code = np.where(ok, OK, np.where(good, 3, m0.code)).astype(np.int8)
        return DotMeasurement(xy=xy, flux=m0.flux, area=m0.area, peak=m0.peak,
                              background=m0.background, ok=ok, code=code, noise=m0.noise,
                              aperture_flux=m0.aperture_flux, aperture_px=m0.aperture_px), model

    def __repr__(self) -> str:
        return f"EPSFCentroid(regions={self.regions}, oversampling={self.oversampling}, n_iter={self.n_iter})"


@dataclass(frozen=True)
class PSFAsymmetry:
    """How far the weighted centres sit from the dots' light centres, over the field
    (:func:`psf_asymmetry`).

    Attributes
    ----------
    offset : (by, bx, 2) ndarray of float64
        Per block of the grid, the median over its dots of light centre minus weighted centre,
        camera (x, y) px (NaN for a block with fewer than 10 dots).
    se : (by, bx, 2) ndarray of float64
        Its standard error (1.2533 × the spread over √n).
    rms_px, se_rms_px : float
        RMS of ``offset`` and of ``se`` over the blocks and both axes.
    n_dots : int
    """

    offset: np.ndarray
    se: np.ndarray
    rms_px: float
    se_rms_px: float
    n_dots: int

    @property
    def asymmetric(self) -> bool:
        """The offsets are a field worth correcting: > ``AUTO_MIN_PX`` and > ``AUTO_SE`` standard
        errors."""
        return bool(self.rms_px > AUTO_MIN_PX and self.rms_px > AUTO_SE * self.se_rms_px)

    def reason(self) -> str:
        by, bx = self.offset.shape[:2]
        what = (f"the dots' light centres sit {self.rms_px:.3g} camera px RMS from their weighted "
                f"centres over {by}x{bx} blocks of the grid ({self.rms_px / self.se_rms_px:.1f} "
                f"standard errors of {self.se_rms_px:.2g} px; {self.n_dots} dots)")
        if self.asymmetric:
            return f"{what}: an asymmetric PSF, so the centres are fitted with the dots' ePSF"
        return (f"{what}: within max({AUTO_MIN_PX:g} px, {AUTO_SE:g} standard errors), so the "
                f"PSF counts as symmetric and the weighted centres are kept")

    def to_dict(self) -> dict[str, Any]:
        return {"rms_px": self.rms_px, "se_rms_px": self.se_rms_px, "n_dots": self.n_dots,
                "blocks": list(self.offset.shape[:2]), "asymmetric": self.asymmetric,
                "limit_px": AUTO_MIN_PX, "limit_se": AUTO_SE}


def psf_asymmetry(image: np.ndarray, xy: object, half_window: int, *,
                  blocks: tuple[int, int] = (4, 6)) -> PSFAsymmetry:
    """The weighted centroid's bias from an asymmetric PSF, measured from the dots themselves.

    Each dot's light centre (the first moment of its window above the window's robust quadratic
    background, as the ePSF's reference point) minus its weighted centre; the medians over
    ``blocks = (by, bx)`` blocks of the grid's rows and columns. A symmetric PSF puts both
    centres on the same point, so the field is noise; a coma's tail moves the light centre off the
    weighted centre (which follows the core) by a field that grows with the radius. The whole
    field counts, its mean and linear part too: the map follows the centres, so a bias the lens
    model absorbs is still an error of the map.

    Parameters
    ----------
    image : (H, W) ndarray
        Bright dots (the detection's working image).
    xy : (rows, cols, 2) array_like of float
        Weighted centres, camera (x, y) ((x, y), not numpy axis order); NaN where none (leave
        the enlarged dots out).
    half_window : int
        The weighted centroid's half window.
    """
    p = np.asarray(xy, np.float64)
    rows, cols = p.shape[:2]
    flat = p.reshape(-1, 2)
    hw = int(half_window)
    sig, origin, inside, _ = _signal(np.asarray(image), flat, hw)
    a = np.arange(2 * hw + 1, dtype=np.float64)
    tot = sig.sum(axis=(1, 2))
    ok = inside & np.isfinite(flat).all(axis=1) & (tot > 0)
    d = np.full((len(flat), 2), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        d[:, 0] = (sig * a[None, None, :]).sum(axis=(1, 2)) / tot - (flat[:, 0] - origin[:, 0])
        d[:, 1] = (sig * a[None, :, None]).sum(axis=(1, 2)) / tot - (flat[:, 1] - origin[:, 1])
    d[~ok] = np.nan
    D = d.reshape(rows, cols, 2)
    by, bx = blocks
    off = np.full((by, bx, 2), np.nan)
    se = np.full((by, bx, 2), np.nan)
    for r, jr in enumerate(np.array_split(np.arange(rows), by)):
        for c, ic in enumerate(np.array_split(np.arange(cols), bx)):
            v = D[np.ix_(jr, ic)].reshape(-1, 2)
            v = v[np.isfinite(v).all(axis=1)]
            if len(v) >= 10:
                off[r, c] = np.median(v, axis=0)
                se[r, c] = 1.2533 * v.std(axis=0, ddof=1) / math.sqrt(len(v))
    has = np.isfinite(off).all(axis=2)
    rms = float(np.sqrt(np.mean(off[has] ** 2))) if has.any() else math.nan
    se_rms = float(np.sqrt(np.mean(se[has] ** 2))) if has.any() else math.nan
    return PSFAsymmetry(off, se, rms, se_rms, int(ok.sum()))
