"""The record of a dot left out: by detection, by a model's residual check, in the calibration report.

>>> r = RejectedDot(3, 5, 812.4, 377.0, "flux 0.41x its neighbours'")
>>> r.to_dict()["reason"], r.to_dict()["residual"] is None
("flux 0.41x its neighbours'", True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["RejectedDot"]


@dataclass(frozen=True)
class RejectedDot:
    """A dot that was looked for and not used, with the reason.

    Attributes
    ----------
    i, j : int
        Lattice index: column ``i``, row ``j`` (docs/conventions.md).
    x, y : float
        Camera (x, y) where the dot was looked for or last measured ((x, y), not numpy axis
        order); NaN where there is none.
    reason : str
        Why it was left out, for a person ("flux 0.41x its neighbours'", "residual … exceeds …").
    residual : float
        Camera px off the model, for dots a model rejected by their residual; NaN otherwise.
    """

    i: int
    j: int
    x: float
    y: float
    reason: str
    residual: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of the calibration report: ``i, j, x, y, reason, residual`` (None for NaN)."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"i": int(self.i), "j": int(self.j), "x": num(self.x), "y": num(self.y),
                "reason": str(self.reason), "residual": num(self.residual)}
