"""A field-dependent, asymmetric (coma-like) lens PSF whose centre of light stays on the chief ray.

:class:`ComaPSF` replaces the simulator's symmetric Gaussian blur by two pixel-integrated
Gaussians displaced along the radius from the principal point: a core of weight ``1 − f`` at
``−f s`` and a wider tail of weight ``f`` at ``+(1 − f) s``, ``s`` the *split* (camera px), growing
with the field as ``split · ρ^power`` (``ρ`` the distance from the principal point over the
frame's half-diagonal). The weighted mean of the two offsets is exactly zero, so the PSF's centre
of light is the chief ray's image (the rig's exact map) while its peak is not. :func:`splat_coma`
is the renderer's splatter with that PSF (same sub-apertures, same exact geometry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from ..errors import InvalidInputError
from . import _kernels as K

__all__ = ["ComaPSF", "coma_components", "splat_coma"]


@dataclass(frozen=True)
class ComaPSF:
    """Two displaced Gaussians along the radius: a coma-like PSF, mean on the chief ray.

    >>> psf = ComaPSF(split=1.5)
    >>> w, off, sig = coma_components(psf, 0.7, 1.0)   # at the corner (rho = 1)
    >>> bool(abs(w @ off) < 1e-12), round(float(off[1] - off[0]), 12)
    (True, 1.5)

    Parameters
    ----------
    split : float
        Distance (camera px) between the core's and the tail's centres at the frame corner
        (``ρ = 1``); 0 … 10.
    tail_fraction : float
        Light in the tail, ``f`` (0 < f < 1).
    tail_sigma : float or None
        The tail's Gaussian width, camera px; None: 1.6 × the core's (``Photometry.blur_sigma``).
    power : float
        ``split(ρ) = split · ρ^power`` (1: linear in the field, like Seidel coma).
    """

    split: float = 1.5
    tail_fraction: float = 0.3
    tail_sigma: float | None = None
    power: float = 1.0

    def __post_init__(self) -> None:
        for name, lo, hi in (("split", 0.0, 10.0), ("power", 0.0, 4.0)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not lo <= v <= hi:
                raise InvalidInputError(f"ComaPSF.{name} must be a number in [{lo:g}, {hi:g}], got {v!r}")
        f = self.tail_fraction
        if not isinstance(f, (int, float)) or isinstance(f, bool) or not 0.0 < f < 1.0:
            raise InvalidInputError(f"ComaPSF.tail_fraction must lie in (0, 1), got {f!r}")
        t = self.tail_sigma
        if t is not None and (not isinstance(t, (int, float)) or isinstance(t, bool) or not 0.2 <= t <= 20):
            raise InvalidInputError(f"ComaPSF.tail_sigma must be None or in [0.2, 20] px, got {t!r}")

    def to_dict(self) -> dict[str, float | None]:
        return {"split": self.split, "tail_fraction": self.tail_fraction,
                "tail_sigma": self.tail_sigma, "power": self.power}


def coma_components(psf: ComaPSF, sigma: float, rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights ``(2,)``, radial offsets ``(2,)`` (camera px, outwards positive) and widths ``(2,)``
    of the two Gaussians at field radius ``rho``; ``weights @ offsets == 0``."""
    f = float(psf.tail_fraction)
    s = float(psf.split) * float(rho) ** float(psf.power)
    tail = 1.6 * sigma if psf.tail_sigma is None else float(psf.tail_sigma)
    return (np.array([1.0 - f, f]), np.array([-f * s, (1.0 - f) * s]), np.array([sigma, tail]))


@nb.njit(cache=True, parallel=True)
def _coma_chunks(su, sv, radiance, side, m, P, sig_core, sig_tail, f, split, power, pp, half_diag,
                 R, starts, rows0, buf, H, W, tab):  # pragma: no cover - compiled
    nch = starts.shape[0] - 1
    nb_ = 2 * R + 2
    for ch in nb.prange(nch):
        y0 = rows0[ch]
        bx = np.empty(nb_)
        by = np.empty(nb_)
        cx = np.empty((m + 1) * (m + 1))
        cy = np.empty((m + 1) * (m + 1))
        xs = np.empty(m * m)
        ys = np.empty(m * m)
        area = np.empty(m * m)
        for k in range(starts[ch], starts[ch + 1]):
            K.subapertures(su[k], sv[k], side[k], m, P, cx, cy, xs, ys, area)
            for q in range(m * m):
                x = xs[q]
                y = ys[q]
                fk = radiance[k] * area[q]
                if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(fk)):
                    continue
                rx = x - pp[0]
                ry = y - pp[1]
                r = math.sqrt(rx * rx + ry * ry)
                if r > 0.0:
                    ux = rx / r
                    uy = ry / r
                else:
                    ux = 0.0
                    uy = 0.0
                s = split * (r / half_diag) ** power
                for comp in range(2):
                    if comp == 0:
                        wgt = 1.0 - f
                        off = -f * s
                        inv_s = 1.0 / sig_core
                    else:
                        wgt = f
                        off = (1.0 - f) * s
                        inv_s = 1.0 / sig_tail
                    K.splat_gaussian(buf, ch, y0, x + off * ux, y + off * uy, fk * wgt, inv_s,
                                     R, H, W, bx, by, tab)


def splat_coma(su, sv, radiance, side, m, P, sigma_core, sigma_tail, shape, n_chunks, psf: ComaPSF,
               principal_point: tuple[float, float], *, tail: float = 5.0) -> np.ndarray:
    """:func:`~panelrectify.simulate._kernels.splat` with the :class:`ComaPSF` instead of one
    Gaussian: each sub-aperture's exact image gets the core (width ``sigma_core``) and the tail
    (``sigma_tail``), displaced along the radius from ``principal_point`` so that their
    flux-weighted mean is the image itself (both widths include the sub-aperture's extent).
    """
    H, W = shape
    out = np.zeros((H, W))
    n = su.shape[0]
    if n == 0:
        return out
    sigma, sig_tail = float(sigma_core), float(sigma_tail)
    half_diag = math.hypot(W / 2.0, H / 2.0)
    smax = psf.split * (math.hypot(max(principal_point[0], W - principal_point[0]),
                                   max(principal_point[1], H - principal_point[1])) / half_diag) ** psf.power
    R = int(math.ceil(tail * max(sigma, sig_tail) + smax + 0.5))
    starts, rows0, buf = K.chunk_buffers(su, sv, side, m, P, R, n_chunks, shape)
    pp = np.array(principal_point, dtype=np.float64)
    _coma_chunks(su, sv, radiance, side, int(m), P, float(sigma), float(sig_tail),
                 float(psf.tail_fraction), float(psf.split), float(psf.power), pp, half_diag, R,
                 starts, rows0, buf, H, W, K.get_phi_table())
    K._gather(buf, rows0, out)
    return out
