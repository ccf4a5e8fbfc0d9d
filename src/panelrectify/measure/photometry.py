"""From a panel pixel's light in the camera to its luminance: the photometric model of ``measure``.

A flat of a uniform-luminance source filling the view records the camera's transmission per camera
pixel (vignetting, dust, PRNU); a panel pixel of luminance ``L`` sends into the camera
``L × |det J| × T`` (``|det J|`` the area of its image, camera px² per panel px²). So the estimator's
footprint flux of the flat-divided captures is ``∝ L·|det J|``, and the luminance is that flux over
``|det J|`` (the calibration's :meth:`~panelrectify.rectify.compact.CompactMap.area_map`), over the
flat's level, times the ratio of exposures: relative to the flat source, or in cd/m² when the
source's luminance is given. :class:`Exposures` holds the exposures; :func:`to_luminance` applies
the model. Method and limits: ``docs/measure.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["Exposures", "to_luminance", "area_summary", "check_flat_darks"]


def _positive(name: str, v: Any) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (
            math.isfinite(v) and v > 0):
        raise InvalidInputError(f"{name} must be a positive number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class Exposures:
    """The exposures of a measurement and the flat source's luminance.

    >>> Exposures(exposure=2.0, flat_exposure=8.0).ratio
    4.0
    >>> Exposures().ratio, Exposures().unit
    (1.0, 'luminance relative to the flat source')
    >>> Exposures(flat_luminance=250.0).unit
    'cd/m^2'

    Parameters
    ----------
    exposure : float, optional
        The captures' exposure time (any unit, the same as ``flat_exposure``); None: the flat's.
    flat_exposure : float, optional
        The flats' exposure time; None: the captures' (the same exposure).
    flat_luminance : float, optional
        Luminance of the flat source (integrating sphere, diffuser), cd/m²; None: the map is
        relative to it (1.0 = a pixel as bright as the flat source).
    """

    exposure: float | None = None
    flat_exposure: float | None = None
    flat_luminance: float | None = None

    def __post_init__(self) -> None:
        for name in ("exposure", "flat_exposure", "flat_luminance"):
            object.__setattr__(self, name, _positive(f"--{name.replace('_', '-')}", getattr(self, name)))
        if self.flat_exposure is not None and self.exposure is None:
            raise InvalidInputError(
                "--flat-exposure needs --exposure (the captures' exposure) to compare with")

    @property
    def ratio(self) -> float:
        """``flat_exposure / exposure`` (1 where either is not given)."""
        if self.exposure is None or self.flat_exposure is None:
            return 1.0
        return self.flat_exposure / self.exposure

    @property
    def unit(self) -> str:
        return "cd/m^2" if self.flat_luminance is not None else "luminance relative to the flat source"

    def to_dict(self) -> dict[str, Any]:
        return {"exposure": self.exposure, "flat_exposure": self.flat_exposure,
                "flat_luminance_cd_m2": self.flat_luminance}


def check_flat_darks(exposures: Exposures, given: bool) -> None:
    """Refuse flats of another exposure than the darks without darks at the flats' exposure: the
    darks' signal (dark current, hot pixels) would not fit the flats."""
    if not given and exposures.ratio != 1.0:
        raise InvalidInputError(
            f"the flats ({exposures.flat_exposure:g}) and the darks' ({exposures.exposure:g}) "
            f"exposures differ: the darks' signal (dark current, hot pixels) does not fit the "
            f"flats; give darks taken at the flats' exposure (--flat-dark)")


def to_luminance(flux: np.ndarray, sigma: np.ndarray, area: np.ndarray, flat_level_dn: float,
                 exposures: Exposures | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """``(luminance, sigma, scale)``: footprint flux (DN of the flat-divided captures) to luminance.

    ``luminance = flux / area × scale``, ``scale = ratio × flat_luminance / flat_level_dn`` (the
    flat source's luminance 1 where not given); float32, NaN where ``flux`` is NaN or the area is
    not positive.

    >>> L, s, k = to_luminance(np.array([[300.0]]), np.array([[3.0]]), np.array([[1.5]]), 200.0)
    >>> float(L[0, 0]), float(s[0, 0]), k
    (1.0, 0.01, 0.005)

    Parameters
    ----------
    flux, sigma : (H_panel, W_panel) ndarray
        The estimator's flux and its 1-σ, DN of the dark-subtracted captures divided by the
        normalised flat (:func:`~.frames.prepare_frames`).
    area : (H_panel, W_panel) ndarray of float64
        ``|det J|`` of the map at each panel pixel.
    flat_level_dn : float
        The mean of the dark-subtracted flat over the view, DN: the level the flat was normalised
        by (``info["flat_mean_dn"]`` of :func:`~.frames.prepare_frames`).
    exposures : Exposures, optional
    """
    ex = Exposures() if exposures is None else exposures
    if not (math.isfinite(flat_level_dn) and flat_level_dn > 0):
        raise InvalidInputError(f"the flat's level must be a positive number of DN, got {flat_level_dn!r}")
    scale = ex.ratio * (1.0 if ex.flat_luminance is None else ex.flat_luminance) / float(flat_level_dn)
    a = np.asarray(area, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(np.isfinite(a) & (a > 0), scale / a, np.nan)
        lum = (np.asarray(flux, np.float64) * k).astype(np.float32)
        sig = (np.asarray(sigma, np.float64) * k).astype(np.float32)
    return lum, sig, float(scale)


def area_summary(area: np.ndarray, where: np.ndarray) -> dict[str, float | None]:
    """``|det J|`` over the pixels ``where``: min, median, max (camera px² per panel px²) and the
    camera px per panel px of the smallest image, ``sqrt(min)``."""
    a = np.asarray(area)[where]
    a = a[np.isfinite(a)]
    if not len(a):
        return {"min": None, "median": None, "max": None, "sqrt_min": None}
    lo = float(a.min())
    return {"min": lo, "median": float(np.median(a)), "max": float(a.max()), "sqrt_min": math.sqrt(lo)}
