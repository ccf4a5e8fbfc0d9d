"""The noise model of a corrected (dark-subtracted, flat-divided) frame: gain, read noise, flat.

It owns one formula, the expected variance of each camera pixel given its expected value, which the
estimator's weights, its 1-σ and the floor (:mod:`.floor`) all use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["NoiseModel"]


@dataclass(frozen=True)
class NoiseModel:
    """Shot + read noise of a dark-subtracted, flat-divided frame.

    >>> nm = NoiseModel(gain=0.4, read_dn=2.0)
    >>> nm.variance(np.array([0.0, 100.0], np.float32)).tolist()
    [4.0, 44.0]

    Parameters
    ----------
    gain : float
        DN per electron of the raw capture (> 0).
    read_dn : float
        Read noise, DN RMS per camera pixel (>= 0), of one raw frame after the dark is subtracted.
    flat : (H_cam, W_cam) ndarray of float32, optional
        The flat the frames were divided by (mean 1 in view, > 0 where used); None: no flat (1).

    Notes
    -----
    A raw pixel whose expected signal is ``s = corrected · flat`` DN holds ``s / gain`` electrons,
    so its variance is ``gain · s + read_dn²`` DN²; dividing by the flat divides it by ``flat²``.
    """

    gain: float
    read_dn: float
    flat: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name, lo_open in (("gain", True), ("read_dn", False)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise InvalidInputError(f"NoiseModel.{name} must be a number, got {v!r}")
            if not math.isfinite(v) or v < 0 or (lo_open and v == 0):
                raise InvalidInputError(
                    f"NoiseModel.{name} must be {'> 0' if lo_open else '>= 0'} and finite, got {v!r}"
                )
        if self.flat is not None:
            f = self.flat
            if not isinstance(f, np.ndarray) or f.ndim != 2:
                raise InvalidInputError(
                    f"NoiseModel.flat must be a 2-D (H_cam, W_cam) array or None, got "
                    f"{type(f).__name__} of shape {getattr(f, 'shape', '?')}"
                )
            object.__setattr__(self, "flat", np.ascontiguousarray(f, dtype=np.float32))

    def variance(self, corrected: np.ndarray) -> np.ndarray:
        """Per-camera-pixel variance (DN²) of a corrected frame whose *expected* value is `corrected`.

        ``(gain · corrected · flat + read_dn²) / flat²``; negative expectations count as 0. The
        result is float64 of ``corrected``'s shape (the flat's shape when a flat is set).
        """
        c = np.maximum(np.asarray(corrected, dtype=np.float64), 0.0)
        if self.flat is None:
            return self.gain * c + self.read_dn**2
        f = self.flat.astype(np.float64)
        if c.shape != f.shape:
            raise InvalidInputError(
                f"NoiseModel.variance: the frame is {c.shape}, the flat {f.shape}; they must match"
            )
        return (self.gain * c * f + self.read_dn**2) / (f * f)

    def flat_or_ones(self, shape: tuple[int, int]) -> np.ndarray:
        """The flat as float32 ``shape``, or ones when none is set (checked against ``shape``)."""
        if self.flat is None:
            return np.ones(shape, np.float32)
        if self.flat.shape != tuple(shape):
            raise InvalidInputError(
                f"the noise model's flat is {self.flat.shape[1]}x{self.flat.shape[0]} px "
                f"(width x height) but the frames are {shape[1]}x{shape[0]} px; use the flat "
                f"measured with this camera"
            )
        return self.flat

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (the flat is described, not stored)."""
        d: dict[str, Any] = {"gain": float(self.gain), "read_dn": float(self.read_dn)}
        if self.flat is not None:
            f = self.flat
            d["flat"] = {"shape": list(f.shape), "min": float(np.min(f)), "max": float(np.max(f))}
        return d
