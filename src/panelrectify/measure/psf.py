"""The camera footprint of one panel pixel (:class:`PixelPSF`); its estimation is in :mod:`.psf_fit`.

A PixelPSF is an oversampled, field-dependent *effective* PSF: the fraction of a panel pixel's
light that falls in a camera pixel, tabulated against the offset of that pixel's centre from the
pixel's mapped centre, on a grid of field nodes. It holds the aperture, the lens blur and the
camera pixel's box together, so nothing about them is assumed. Layout and estimation: docs/psf.md.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["PixelPSF"]

SCHEMA = "panelrectify.PixelPSF/1"


def _phi(x: np.ndarray) -> np.ndarray:
    from scipy.special import ndtr

    return ndtr(x)


@dataclass(frozen=True, eq=False)
class PixelPSF:
    """Oversampled, field-dependent footprint of one panel pixel in the camera.

    >>> psf = PixelPSF.gaussian(0.8, camera_shape=(100, 200))
    >>> psf.tables.shape, psf.n
    ((1, 1, 73, 73), 73)
    >>> round(float(psf.tables[0, 0, ::8, ::8].sum()), 6)     # one phase's window holds the light
    1.0

    Parameters
    ----------
    tables : (gy, gx, n, n) ndarray of float32
        ``tables[j, i, a, b]``: at field node ``(i, j)``, the fraction of the light in a camera
        pixel whose centre is offset ``(dx, dy) = (b, a) / oversample − (radius + ½)`` camera px
        from the panel pixel's mapped centre; ``n = (2·radius + 1)·oversample + 1``.
    oversample : int
        Samples per camera px of the tables.
    radius : int
        Footprint window half-width, camera px (window ``2·radius + 1`` square around the nearest
        camera pixel).
    camera_shape : (int, int)
        ``(H, W)`` of the frames; node ``(i, j)`` sits at camera ``((i + ½)·W/gx, (j + ½)·H/gy)``
        and the tables are blended bilinearly between nodes (held constant beyond the outer ones).
    info : dict
        JSON-able record of how it was made (method, iterations, samples, per-node widths).
    """

    tables: np.ndarray
    oversample: int
    radius: int
    camera_shape: tuple[int, int]
    info: dict[str, Any] = field(default_factory=dict)
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.tables, dtype=np.float32)
        if t.ndim != 4 or t.shape[2] != t.shape[3]:
            raise InvalidInputError(f"PixelPSF.tables must be (gy, gx, n, n), got shape {t.shape}")
        O, R = int(self.oversample), int(self.radius)
        if O < 1 or R < 1 or t.shape[2] != (2 * R + 1) * O + 1:
            raise InvalidInputError(
                f"PixelPSF tables of {t.shape[2]} samples per axis do not match radius {R} and "
                f"oversample {O} (expected (2·radius + 1)·oversample + 1 = {(2 * R + 1) * O + 1})"
            )
        if not np.isfinite(t).all():
            raise InvalidInputError("PixelPSF.tables hold NaN or infinite values")
        object.__setattr__(self, "tables", t)
        object.__setattr__(self, "oversample", O)
        object.__setattr__(self, "radius", R)
        object.__setattr__(self, "camera_shape", (int(self.camera_shape[0]), int(self.camera_shape[1])))
        t.setflags(write=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def gaussian(cls, sigma: float, *, camera_shape: tuple[int, int], radius: int = 4,
                 oversample: int = 8) -> "PixelPSF":
        """A pixel-integrated isotropic Gaussian of ``sigma`` camera px (the estimator's start)."""
        if not (isinstance(sigma, (int, float)) and 0.05 <= sigma <= 20):
            raise InvalidInputError(f"sigma must be a number in [0.05, 20] camera px, got {sigma!r}")
        n = (2 * radius + 1) * oversample + 1
        d = np.arange(n) / oversample - (radius + 0.5)
        g = _phi((d + 0.5) / sigma) - _phi((d - 0.5) / sigma)
        t = np.outer(g, g)[None, None].astype(np.float32)
        return cls(t, oversample, radius, camera_shape,
                   {"method": "gaussian", "sigma": float(sigma)})

    # ------------------------------------------------------------------ geometry
    @property
    def n(self) -> int:
        return int(self.tables.shape[2])

    @property
    def grid(self) -> tuple[int, int]:
        """``(gy, gx)``: field nodes per axis."""
        return int(self.tables.shape[0]), int(self.tables.shape[1])

    @property
    def node_spacing(self) -> tuple[float, float]:
        """``(nx, ny)``: camera px between field nodes in x and y."""
        gy, gx = self.grid
        H, W = self.camera_shape
        return W / gx, H / gy

    def node_xy(self) -> np.ndarray:
        """``(gy, gx, 2)`` camera (x, y) of the field nodes."""
        gy, gx = self.grid
        nx, ny = self.node_spacing
        xs = (np.arange(gx) + 0.5) * nx
        ys = (np.arange(gy) + 0.5) * ny
        return np.stack(np.meshgrid(xs, ys), axis=-1)

    def _field_weights(self, coords: np.ndarray, g: int, spacing: float) -> np.ndarray:
        t = np.clip(coords / spacing - 0.5, 0.0, g - 1.0)
        j = np.minimum(np.floor(t).astype(int), max(g - 2, 0))
        a = t - j
        w = np.zeros((len(coords), g))
        w[np.arange(len(coords)), j] += 1 - a
        w[np.arange(len(coords)), np.minimum(j + 1, g - 1)] += a
        return w

    def tile_tables(self, tile: int = 128) -> np.ndarray:
        """``(nty, ntx, n, n)`` float32: the tables blended at the centre of each ``tile`` px tile
        (what the footprint kernel reads; cached)."""
        key = f"tiles{tile}"
        if key not in self._cache:
            H, W = self.camera_shape
            gy, gx = self.grid
            nx, ny = self.node_spacing
            cx = (np.arange(math.ceil(W / tile)) + 0.5) * tile
            cy = (np.arange(math.ceil(H / tile)) + 0.5) * tile
            wx = self._field_weights(cx, gx, nx)
            wy = self._field_weights(cy, gy, ny)
            # blended along x, then along y (two matrix products, not one 4-index sum)
            t = np.tensordot(wx, self.tables.astype(np.float64), axes=([1], [1]))  # (ntx, gy, n, n)
            t = np.tensordot(wy, t, axes=([1], [1]))  # (nty, ntx, n, n)
            self._cache[key] = np.ascontiguousarray(t, dtype=np.float32)
        return self._cache[key]

    def polyphase_tiles(self, tile: int = 128) -> np.ndarray:
        """``(nty, ntx, O+1, O+1, K, K)`` float32: :meth:`tile_tables` rearranged so that the window
        of phase ``(iy, ix)`` is one contiguous ``K × K`` block (``[.., iy, ix, l, k] =
        T[l·O + iy, k·O + ix]``); what the footprint kernel reads (cached)."""
        key = f"poly{tile}"
        if key not in self._cache:
            T = self.tile_tables(tile)
            O, K = self.oversample, 2 * self.radius + 1
            a = np.arange(O + 1)[:, None] + O * np.arange(K)[None, :]  # (O+1, K): index l·O + iy
            P = T[:, :, a[:, None, :, None], a[None, :, None, :]]  # (nty, ntx, O+1, O+1, K, K)
            self._cache[key] = np.ascontiguousarray(P, dtype=np.float32)
        return self._cache[key]

    def polyphase_sums(self, tile: int = 128) -> np.ndarray:
        """``(nty, ntx, O+1, O+1)`` float64: the light of each window of :meth:`polyphase_tiles`
        (what a footprint is divided by to sum to 1; cached)."""
        key = f"psum{tile}"
        if key not in self._cache:
            self._cache[key] = self.polyphase_tiles(tile).astype(np.float64).sum(axis=(-1, -2))
        return self._cache[key]

    def light_outside(self, radius: int) -> float:
        """Largest fraction (over nodes and sub-pixel phases) of a window's light that falls
        outside the smaller window of half-width ``radius``."""
        O, R = self.oversample, self.radius
        if not 1 <= radius <= R:
            raise InvalidInputError(f"radius must be in 1..{R}, got {radius!r}")
        K = 2 * R + 1
        a = np.arange(O + 1)[:, None] + O * np.arange(K)[None, :]
        P = self.tables.astype(np.float64)[:, :, a[:, None, :, None], a[None, :, None, :]]
        m = R - radius
        full = P.sum(axis=(-1, -2))
        inner = P[..., m:K - m, m:K - m].sum(axis=(-1, -2))
        return float(np.max(1.0 - inner / np.where(full > 0, full, 1.0)))

    def cropped(self, radius: int) -> "PixelPSF":
        """The same PSF on the smaller window of half-width ``radius`` (the light beyond is
        dropped; windows are renormalised when evaluated)."""
        O, R = self.oversample, self.radius
        if not 1 <= radius <= R:
            raise InvalidInputError(f"radius must be in 1..{R}, got {radius!r}")
        c = O * (R - radius)
        t = self.tables[:, :, c:self.n - c, c:self.n - c]
        info = dict(self.info, cropped_from_radius=R, light_outside=round(self.light_outside(radius), 6))
        return PixelPSF(t, O, radius, self.camera_shape, info)

    def at(self, camera_xy: Any) -> np.ndarray:
        """``(N, n, n)`` float64: the tables blended at camera points ``(N, 2)`` (x, y), not numpy
        axis order."""
        p = np.asarray(camera_xy, dtype=np.float64).reshape(-1, 2)
        gy, gx = self.grid
        nx, ny = self.node_spacing
        wx = self._field_weights(p[:, 0], gx, nx)
        wy = self._field_weights(p[:, 1], gy, ny)
        return np.einsum("na,nb,abij->nij", wy, wx, self.tables.astype(np.float64))

    def moments(self, camera_xy: Any) -> np.ndarray:
        """``(N, 5)``: centroid ``(x, y)`` and second central moments ``(xx, xy, yy)`` (camera px,
        px²) of the tabulated footprint at camera points ``(N, 2)`` (x, y)."""
        T = self.at(camera_xy)
        d = np.arange(self.n) / self.oversample - (self.radius + 0.5)
        s = T.sum(axis=(1, 2))
        mx = np.einsum("nij,j->n", T, d) / s
        my = np.einsum("nij,i->n", T, d) / s
        dx = d[None, :] - mx[:, None]
        dy = d[None, :] - my[:, None]
        xx = np.einsum("nij,nj->n", T, dx**2) / s
        yy = np.einsum("nij,ni->n", T, dy**2) / s
        xy = np.einsum("nij,ni,nj->n", T, dy, dx) / s
        return np.stack([mx, my, xx, xy, yy], axis=1)

    def __repr__(self) -> str:
        gy, gx = self.grid
        return (f"PixelPSF({self.info.get('method', '?')}, {gx}x{gy} field nodes, window "
                f"{2 * self.radius + 1} px, oversample {self.oversample})")

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """JSON-able: the tables as base64 of little-endian float32 (no pickle)."""
        raw = np.ascontiguousarray(self.tables, dtype="<f4").tobytes()
        return {
            "schema": SCHEMA,
            "oversample": self.oversample,
            "radius": self.radius,
            "camera_shape": list(self.camera_shape),
            "tables_shape": list(self.tables.shape),
            "tables_b64_f4le": base64.b64encode(raw).decode("ascii"),
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: Any) -> "PixelPSF":
        """Inverse of :meth:`to_dict`; InvalidInputError naming what is wrong."""
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            got = d.get("schema") if isinstance(d, dict) else type(d).__name__
            raise InvalidInputError(f"not a PixelPSF dict (schema {SCHEMA!r} expected, got {got!r})")
        try:
            shape = tuple(int(v) for v in d["tables_shape"])
            raw = base64.b64decode(d["tables_b64_f4le"], validate=True)
            t = np.frombuffer(raw, dtype="<f4")
            if t.size != int(np.prod(shape)):
                raise InvalidInputError(
                    f"PixelPSF tables hold {t.size} values, tables_shape {shape} needs {int(np.prod(shape))}"
                )
            return cls(t.reshape(shape).astype(np.float32), int(d["oversample"]), int(d["radius"]),
                       tuple(d["camera_shape"]), dict(d.get("info", {})))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, InvalidInputError):
                raise
            raise InvalidInputError(f"malformed PixelPSF dict: {e}") from None
