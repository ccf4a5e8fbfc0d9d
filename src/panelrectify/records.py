"""The record of a dot left out: by detection, by a model's residual check, in the calibration report.

>>> r = RejectedDot(3, 5, 812.4, 377.0, "flux 0.41x its neighbours'", code="flux")
>>> r.to_dict()["reason"], r.to_dict()["code"], r.to_dict()["residual"] is None
("flux 0.41x its neighbours'", 'flux', True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["RejectedDot", "REJECTION_CODES"]

#: The kinds of rejection: what a report groups by (the text carries the numbers).
REJECTION_CODES: tuple[str, ...] = (
    "saturated", "hot-pixel", "dust", "fiducial-dust", "centroid-failed", "off-lattice", "flux",
    "area", "window", "no-signal", "no-blob", "shared-blob", "residual", "unspecified",
)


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
    code : str
        The kind of rejection, one of :data:`REJECTION_CODES`.
    """

    i: int
    j: int
    x: float
    y: float
    reason: str
    residual: float = math.nan
    code: str = "unspecified"

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of the calibration report: ``i, j, x, y, reason, residual, code`` (None for NaN)."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"i": int(self.i), "j": int(self.j), "x": num(self.x), "y": num(self.y),
                "reason": str(self.reason), "residual": num(self.residual), "code": str(self.code)}
