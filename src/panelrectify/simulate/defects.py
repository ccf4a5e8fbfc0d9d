"""Defects the simulator injects on demand: missing and saturated dots, dust, hot pixels, particles.

Every injector takes its own numpy ``Generator`` (spawned from the capture's seed), so switching one
defect on does not change where the others land, and returns what it injected so that tests can
check the rejection of each.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidInputError

if TYPE_CHECKING:
    from ..pattern import DotGridSpec
    from .geometry import Rig

__all__ = ["Defects", "DEFECT_KEYS"]

#: keys of ``SimCapture.defects_applied`` (always all present; empty arrays when off)
DEFECT_KEYS = (
    "missing_dots",
    "saturated_dots",
    "dust",
    "hot_pixels",
    "hot_pixel_dn",
    "particles",
    "particles_panel",
)


@dataclass(frozen=True)
class Defects:
    """Which defects to inject; all off by default.

    >>> Defects(missing_dots=0.02, dust=5).any()
    True
    >>> Defects().any()
    False

    Parameters
    ----------
    missing_dots : float
        Fraction (0..1) of the ordinary (non-fiducial) dots to blank in the panel image.
    saturated_dots : int
        Number of ordinary dots shown ``saturated_gain`` times brighter (they clip in the ADC).
    saturated_gain : float
        Brightness factor of a saturated dot.
    dust : int
        Number of dust particles on the sensor: dark soft blobs ``dust_size`` px across that
        multiply the image by ``1 - depth * exp(-r² / (2 s²))``, ``s = diameter / 4``.
    dust_size : (float, float)
        Range of dust diameters, camera px (uniform).
    dust_depth : (float, float)
        Range of dust depths (peak attenuation, 0..1).
    hot_pixels : int
        Number of hot camera pixels; each gets ``hot_pixel_dn`` DN added (uniform range).
    hot_pixel_dn : (float, float)
        Range of the extra DN of a hot pixel.
    particles : int
        Number of bright particles on the panel, placed between the dots: small bright squares
        (side ``particle_size`` panel px, brightness ``particle_level`` of full drive) that the lens
        images like the dots.
    particle_size : (float, float)
        Range of particle sides, panel px.
    particle_level : (float, float)
        Range of particle brightness, relative to a full-drive panel pixel.
    include_fiducials : bool
        Whether missing/saturated dots may hit the enlarged fiducial dots (default False).
    """

    missing_dots: float = 0.0
    saturated_dots: int = 0
    saturated_gain: float = 6.0
    dust: int = 0
    dust_size: tuple[float, float] = (3.0, 15.0)
    dust_depth: tuple[float, float] = (0.2, 0.7)
    hot_pixels: int = 0
    hot_pixel_dn: tuple[float, float] = (800.0, 4095.0)
    particles: int = 0
    particle_size: tuple[float, float] = (1.0, 2.5)
    particle_level: tuple[float, float] = (0.4, 1.5)
    include_fiducials: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.missing_dots, (int, float)) and 0 <= self.missing_dots <= 1):
            raise InvalidInputError(
                f"Defects.missing_dots is a fraction in 0..1, got {self.missing_dots!r}"
            )
        for name in ("saturated_dots", "dust", "hot_pixels", "particles"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise InvalidInputError(f"Defects.{name} is a count >= 0, got {v!r}")
        if not self.saturated_gain >= 1:
            raise InvalidInputError(f"Defects.saturated_gain must be >= 1, got {self.saturated_gain!r}")
        for name in ("dust_size", "dust_depth", "hot_pixel_dn", "particle_size", "particle_level"):
            v = tuple(getattr(self, name))
            if len(v) != 2 or not all(math.isfinite(x) and x >= 0 for x in v) or v[0] > v[1]:
                raise InvalidInputError(f"Defects.{name} must be a range (low, high), got {v!r}")
            object.__setattr__(self, name, (float(v[0]), float(v[1])))
        if self.dust_depth[1] > 1:
            raise InvalidInputError(f"Defects.dust_depth must lie in 0..1, got {self.dust_depth!r}")

    def any(self) -> bool:
        """True if any defect is switched on."""
        return bool(self.missing_dots or self.saturated_dots or self.dust or self.hot_pixels
                    or self.particles)

    def needs_spec(self) -> bool:
        """True if the dot pattern's spec is needed (missing or saturated dots, particles)."""
        return bool(self.missing_dots or self.saturated_dots)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def empty_report() -> dict[str, np.ndarray]:
    return {
        "missing_dots": np.zeros((0, 2), dtype=np.int64),
        "saturated_dots": np.zeros((0, 2), dtype=np.int64),
        "dust": np.zeros((0, 4)),
        "hot_pixels": np.zeros((0, 2), dtype=np.int64),
        "hot_pixel_dn": np.zeros(0),
        "particles": np.zeros((0, 2)),
        "particles_panel": np.zeros((0, 2)),
    }


def _dot_blocks(spec: "DotGridSpec", ij: np.ndarray) -> list[tuple[slice, slice]]:
    fmask = spec.fiducial_mask()
    out = []
    for i, j in ij:
        size = int(spec.fiducial_size if fmask[j, i] else spec.dot_size)
        r = (size - 1) // 2
        cx = int(round(spec.origin_x + i * spec.pitch_x))
        cy = int(round(spec.origin_y + j * spec.pitch_y))
        out.append((slice(cy - r, cy + r + 1), slice(cx - r, cx + r + 1)))
    return out


def _candidates(spec: "DotGridSpec", include_fiducials: bool, exclude: np.ndarray) -> np.ndarray:
    ij = spec.dot_indices()
    keep = np.ones(len(ij), dtype=bool)
    if not include_fiducials:
        keep &= ~spec.fiducial_mask().ravel()
    if len(exclude):
        k = exclude[:, 1] * spec.cols + exclude[:, 0]
        keep[k] = False
    return ij[keep]


def apply_panel_defects(
    values: np.ndarray,
    spec: "DotGridSpec | None",
    defects: Defects,
    rngs: dict[str, np.random.Generator],
    report: dict[str, np.ndarray],
) -> np.ndarray:
    """Blank missing dots and brighten saturated dots in the float panel image ``values`` (in place)."""
    if not defects.needs_spec():
        return values
    if spec is None:
        raise InvalidInputError(
            "missing_dots and saturated_dots need the dot pattern's spec; pass spec=... to "
            "simulate_capture or use render_dot_capture"
        )
    background = 0.0 if spec.polarity == "bright" else spec.dot_value / (2**spec.bit_depth - 1)
    if defects.missing_dots:
        cand = _candidates(spec, defects.include_fiducials, np.zeros((0, 2), dtype=np.int64))
        n = int(round(defects.missing_dots * len(cand)))
        sel = np.sort(rngs["missing_dots"].choice(len(cand), size=n, replace=False))
        ij = cand[sel]
        for sy, sx in _dot_blocks(spec, ij):
            values[sy, sx] = background
        report["missing_dots"] = ij.astype(np.int64)
    if defects.saturated_dots:
        if spec.polarity != "bright":
            raise InvalidInputError("saturated_dots needs a bright-dot pattern (polarity 'bright')")
        cand = _candidates(spec, defects.include_fiducials, report["missing_dots"])
        n = min(int(defects.saturated_dots), len(cand))
        sel = np.sort(rngs["saturated_dots"].choice(len(cand), size=n, replace=False))
        ij = cand[sel]
        for sy, sx in _dot_blocks(spec, ij):
            values[sy, sx] *= defects.saturated_gain
        report["saturated_dots"] = ij.astype(np.int64)
    return values


def particle_sources(
    rig: "Rig",
    spec: "DotGridSpec | None",
    defects: Defects,
    rng: np.random.Generator,
    report: dict[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bright particles on the panel as extra square sources ``(u, v, value, side)``.

    With a spec, particles keep at least ``dot_size`` px of gap (Chebyshev) from any dot.
    """
    n = int(defects.particles)
    if n == 0:
        z = np.zeros(0)
        return z, z, z, z
    h, w = rig.panel_shape
    margin = 4.0
    pts: list[np.ndarray] = []
    tries = 0
    while sum(len(p) for p in pts) < n and tries < 200:
        tries += 1
        cand = rng.uniform([margin, margin], [w - 1 - margin, h - 1 - margin], size=(4 * n, 2))
        if spec is not None:
            g = spec.panel_to_grid(cand)
            near = np.clip(np.rint(g), 0, [spec.cols - 1, spec.rows - 1])
            c = spec.grid_to_panel(near)
            ni = near.astype(np.int64)
            is_fid = spec.fiducial_mask()[ni[:, 1], ni[:, 0]]
            half = np.where(is_fid, spec.fiducial_size, spec.dot_size) / 2
            ok = np.abs(cand - c).max(axis=1) > half + spec.dot_size + defects.particle_size[1]
            cand = cand[ok]
        pts.append(cand)
    uv = np.concatenate(pts)[:n] if pts else np.zeros((0, 2))
    if len(uv) < n:
        raise InvalidInputError(
            f"could not place {n} particles between the dots of this pattern; ask for fewer"
        )
    side = rng.uniform(*defects.particle_size, size=n)
    level = rng.uniform(*defects.particle_level, size=n)
    report["particles_panel"] = uv
    report["particles"] = rig(uv)
    return uv[:, 0].copy(), uv[:, 1].copy(), level, side


def dust_transmission(
    shape: tuple[int, int], defects: Defects, rng: np.random.Generator, report: dict[str, np.ndarray]
) -> np.ndarray | None:
    """Multiplicative transmission map ``(H, W)`` of the sensor dust, or None if there is none."""
    n = int(defects.dust)
    if n == 0:
        return None
    H, W = shape
    x = rng.uniform(-0.5, W - 0.5, n)
    y = rng.uniform(-0.5, H - 0.5, n)
    d = rng.uniform(*defects.dust_size, size=n)
    depth = rng.uniform(*defects.dust_depth, size=n)
    t = np.ones((H, W))
    for k in range(n):
        s = d[k] / 4.0
        r = int(math.ceil(4 * s)) + 1
        x0, x1 = max(int(x[k]) - r, 0), min(int(x[k]) + r + 1, W)
        y0, y1 = max(int(y[k]) - r, 0), min(int(y[k]) + r + 1, H)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        t[y0:y1, x0:x1] *= 1.0 - depth[k] * np.exp(-((xx - x[k]) ** 2 + (yy - y[k]) ** 2) / (2 * s * s))
    report["dust"] = np.stack([x, y, d, depth], axis=1)
    return t


def hot_pixels(
    shape: tuple[int, int], defects: Defects, rng: np.random.Generator, report: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """``(flat indices, extra DN)`` of the hot pixels."""
    n = int(defects.hot_pixels)
    H, W = shape
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    if n > H * W:
        raise InvalidInputError(f"asked for {n} hot pixels in a {W}x{H} frame")
    idx = np.sort(rng.choice(H * W, size=n, replace=False))
    dn = rng.uniform(*defects.hot_pixel_dn, size=n)
    report["hot_pixels"] = np.stack([idx % W, idx // W], axis=1).astype(np.int64)
    report["hot_pixel_dn"] = dn
    return idx, dn
