"""Whether the dots' PSF is asymmetric enough to fit the centres with their ePSF
(``centroid="auto"``): the field of offsets between the dots' light centres and their weighted
centres (:func:`psf_asymmetry`), and the rule that calls it a field (:class:`PSFAsymmetry`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .epsf import signal_windows

__all__ = ["AUTO_MIN_PX", "AUTO_SE", "PSFAsymmetry", "psf_asymmetry"]

#: ``centroid="auto"`` takes the ePSF where the weighted centres' field of offsets from the dots'
#: light centres (RMS over blocks of the grid, camera px) exceeds both this and AUTO_SE of its own
#: standard errors. Measured (scale 0.25, block medians of 4 x 6 blocks): symmetric PSFs 0.0010 -
#: 0.0025 px, each at 0.8-1.1 of its standard error (default blur on paper and fisheye, wide
#: blur sigma 1.8, glare + backlight step); the coma preset (split 1.5 px) 0.040 px, 21x.
#: A field of 0.002 px is 3-6x the smooth map's own error at full size, which it would add to.
AUTO_MIN_PX = 0.002
AUTO_SE = 4.0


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
    sig, origin, inside, _ = signal_windows(np.asarray(image), flat, hw)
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

