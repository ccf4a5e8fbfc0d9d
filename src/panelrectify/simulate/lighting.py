"""Uneven light in simulated captures: glare bands, backlight steps and shadows (all optional, seeded).

- :class:`GlareBand`: an *additive* bright band across the camera's view (a window or lamp
  reflected in the panel's surface), a Gaussian profile across a straight centre line.
- :class:`BacklightStep`: a *multiplicative* drop of the panel's brightness beyond a soft (erf)
  edge, a straight line in panel coordinates (an edge-lit backlight's falloff).
- :class:`Shadow`: the same multiplicative field with a sharper edge and a deeper drop, for a
  printed (dark-dot, ``polarity="dark"``) target whose paper is partly shadowed.

:class:`Lighting` holds any of them; where a line's angle or position is None it is drawn from
the capture's seed (:meth:`Lighting.resolve`), so the same seed gives the same light. The panel
factor multiplies each panel pixel's drive (each pixel stays a uniform emitter); the glare is
added to the irradiance before vignetting, shot noise and the ADC.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["BacklightStep", "GlareBand", "LIGHTING_PRESETS", "Lighting", "Shadow"]


def _check(obj: Any, name: str, lo: float, hi: float, *, optional: bool = False) -> None:
    v = getattr(obj, name)
    if optional and v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi) or not math.isfinite(v):
        raise InvalidInputError(
            f"{type(obj).__name__}.{name} must be a number in [{lo:g}, {hi:g}]"
            f"{' or None' if optional else ''}, got {v!r}")


def _line_distance(shape: tuple[int, int], angle_deg: float, offset: float) -> np.ndarray:
    """Signed distance (px) of every pixel centre of ``shape`` from the line through the point
    ``offset`` half-diagonals from the centre along the line's normal, at ``angle_deg`` (its
    direction, from +x towards +y)."""
    h, w = shape
    a = math.radians(angle_deg)
    nx, ny = -math.sin(a), math.cos(a)
    half_diag = math.hypot(w / 2.0, h / 2.0)
    x = np.arange(w) - (w - 1) / 2.0
    y = np.arange(h) - (h - 1) / 2.0
    return (nx * x)[None, :] + (ny * y)[:, None] - offset * half_diag


@dataclass(frozen=True)
class GlareBand:
    """An additive band of light across the camera's view.

    Parameters
    ----------
    level : float
        Peak irradiance added, in units of a flat full-drive panel region at the centre (a 3×3
        dot of the paper's rig peaks at about 0.55 of that).
    width : float
        1-σ half-width of the Gaussian profile across the band, as a fraction of the frame's
        diagonal (0.02: 112 px at full size).
    angle_deg : float or None
        Direction of the band, degrees from +x towards +y; None: drawn from the seed.
    offset : float or None
        Signed distance of its centre line from the frame centre, in half-diagonals; None: drawn
        from the seed in [-0.4, 0.4].
    """

    level: float = 0.25
    width: float = 0.02
    angle_deg: float | None = None
    offset: float | None = None

    def __post_init__(self) -> None:
        _check(self, "level", 0.0, 10.0)
        _check(self, "width", 1e-4, 1.0)
        _check(self, "angle_deg", -360.0, 360.0, optional=True)
        _check(self, "offset", -2.0, 2.0, optional=True)

    def irradiance(self, camera_shape: tuple[int, int]) -> np.ndarray:
        """``(H, W)`` float64 irradiance added (angle and offset must be resolved)."""
        if self.angle_deg is None or self.offset is None:
            raise InvalidInputError("GlareBand.irradiance needs angle_deg and offset (see Lighting.resolve)")
        h, w = camera_shape
        s = self.width * 2.0 * math.hypot(w / 2.0, h / 2.0)
        d = _line_distance(camera_shape, self.angle_deg, self.offset)
        return self.level * np.exp(-0.5 * (d / s) ** 2)


@dataclass(frozen=True)
class BacklightStep:
    """A multiplicative drop of the panel's brightness beyond a soft edge (panel coordinates).

    Parameters
    ----------
    depth : float
        Fractional drop far beyond the edge (0.35: the far side shows 65 % of the drive).
    edge : float
        1-σ width of the erf edge, fraction of the panel's diagonal (0.025: 110 panel px at full
        size). A dot of 3 × 3 panel pixels on the edge has a brightness slope across it; its
        centre of light moves by at most ``(2/3) depth / (sqrt(2 pi) sigma)`` panel px (8e-4 px at
        the defaults at full size, 3e-3 px at scale 0.25), a property of the scene that no centre
        estimator removes.
    angle_deg, offset : float or None
        The edge line as for :class:`GlareBand`, in panel coordinates; None: drawn from the seed.
    """

    depth: float = 0.35
    edge: float = 0.025
    angle_deg: float | None = None
    offset: float | None = None

    def __post_init__(self) -> None:
        _check(self, "depth", 0.0, 0.99)
        _check(self, "edge", 1e-5, 1.0)
        _check(self, "angle_deg", -360.0, 360.0, optional=True)
        _check(self, "offset", -2.0, 2.0, optional=True)

    def factor(self, panel_shape: tuple[int, int]) -> np.ndarray:
        """``(H_panel, W_panel)`` float64 factor, 1 on the near side, ``1 - depth`` far beyond."""
        if self.angle_deg is None or self.offset is None:
            raise InvalidInputError(
                f"{type(self).__name__}.factor needs angle_deg and offset (see Lighting.resolve)")
        h, w = panel_shape
        s = self.edge * 2.0 * math.hypot(w / 2.0, h / 2.0)
        d = _line_distance(panel_shape, self.angle_deg, self.offset)
        from scipy.special import erf  # here: scipy.special adds ~0.1 s to importing simulate

        return 1.0 - self.depth * 0.5 * (1.0 + erf(d / (math.sqrt(2.0) * s)))


@dataclass(frozen=True)
class Shadow(BacklightStep):
    """A shadow on a printed target's paper: a :class:`BacklightStep` with a sharper edge
    (1-σ 0.3 % of the diagonal, 13 px at full size) and a deeper drop (55 %)."""

    depth: float = 0.55
    edge: float = 0.003


@dataclass(frozen=True)
class Lighting:
    """What uneven light a capture gets; every part optional.

    >>> from panelrectify.simulate import preset_rig
    >>> rig = preset_rig("paper", scale=0.1)
    >>> lit = Lighting(glare=GlareBand(), backlight=BacklightStep()).resolve(0, rig)
    >>> lit.glare.angle_deg is not None, lit.panel_factor(rig.panel_shape).shape
    (True, (216, 384))
    """

    glare: GlareBand | None = None
    backlight: BacklightStep | None = None
    shadow: Shadow | None = None

    def __post_init__(self) -> None:
        for name, cls in (("glare", GlareBand), ("backlight", BacklightStep), ("shadow", BacklightStep)):
            v = getattr(self, name)
            if v is not None and not isinstance(v, cls):
                raise InvalidInputError(f"Lighting.{name} must be a {cls.__name__} or None, got {type(v).__name__}")

    def resolve(self, seed: int | np.random.Generator, rig: Any = None) -> "Lighting":
        """A copy with every undrawn angle and offset drawn from ``seed`` (an int or a Generator)."""
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        parts = {}
        for name in ("glare", "backlight", "shadow"):
            p = getattr(self, name)
            ang, off = rng.uniform(-90.0, 90.0), rng.uniform(-0.4, 0.4)  # drawn always: stable streams
            if p is not None:
                parts[name] = dataclasses.replace(
                    p, angle_deg=ang if p.angle_deg is None else p.angle_deg,
                    offset=off if p.offset is None else p.offset)
        return Lighting(**parts)

    def panel_factor(self, panel_shape: tuple[int, int]) -> np.ndarray | None:
        """Product of the backlight and shadow factors on the panel grid; None if neither."""
        out = None
        for p in (self.backlight, self.shadow):
            if p is not None:
                f = p.factor(panel_shape)
                out = f if out is None else out * f
        return out

    def glare_irradiance(self, camera_shape: tuple[int, int]) -> np.ndarray | None:
        return None if self.glare is None else self.glare.irradiance(camera_shape)

    def to_dict(self) -> dict[str, Any]:
        return {k: (None if v is None else dataclasses.asdict(v))
                for k, v in (("glare", self.glare), ("backlight", self.backlight), ("shadow", self.shadow))}


#: Named lighting scenes (fixed lines, so every seed sees the same light). ``"saturating-glare"``:
#: a glare band bright enough to clip the dots along its centre line (level 1.2 of a flat
#: full-drive region, 1-σ width 3 % of the diagonal) plus a backlight step; with the paper rig and
#: the default photometry it clips 230-330 of the 5184 dots at full size (level 1.0: 135, 1.3:
#: 324; scale 0.25, 1296 dots: about 50).
LIGHTING_PRESETS: dict[str, Lighting] = {
    "saturating-glare": Lighting(
        glare=GlareBand(level=1.2, width=0.03, angle_deg=35.0, offset=0.1),
        backlight=BacklightStep(depth=0.35, angle_deg=100.0, offset=-0.15)),
}
