"""Distribution statistics of errors and residuals: one summary, with its count, for every report.

>>> error_stats([3.0, 4.0, float("nan")])["rms"], error_stats([3.0, 4.0])["count"]
(3.5355339059327378, 2)
"""

from __future__ import annotations

import numpy as np

__all__ = ["error_stats"]


def error_stats(values: object) -> dict[str, float]:
    """``count, rms, mean, p99, max, min`` of the finite values (``count`` an int; NaN when none).

    Parameters
    ----------
    values : array_like of float
        Errors or residuals, any shape; NaN and inf are left out.
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"count": 0, "rms": float("nan"), "mean": float("nan"), "p99": float("nan"),
                "max": float("nan"), "min": float("nan")}
    return {
        "count": int(v.size),
        "rms": float(np.sqrt(np.mean(v**2))),
        "mean": float(np.mean(v)),
        "p99": float(np.percentile(v, 99)),
        "max": float(np.max(v)),
        "min": float(np.min(v)),
    }
