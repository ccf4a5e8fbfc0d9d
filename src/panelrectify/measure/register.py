"""Registration of sparse frames to the calibration's map: where each frame's lit pixels really are.

A rig is knocked or warms up between the dot capture (the calibration) and the sparse frames, and
then each frame's light sits a little away from where the map puts it. Every sparse frame is a
dense lattice of point sources ``S`` panel px apart, so :func:`register_frames` measures that from
the frames themselves: at anchors spread over the panel (a ``48 × 30`` grid of the frame's lit
pixels) it fits, in a 5×5 camera-px window, the lattice's own model — the anchor and its 8 lit
neighbours (on one colour's checkerboard, its own lattice's), pixel-integrated Gaussians of one
width, one amplitude and a background — for its displacement from the map (Gauss–Newton,
:func:`anchor_offsets`), and then fits per frame a
smooth field through the anchors' displacements (a polynomial of ``ORDER`` in the camera
coordinates, by least squares with outliers clipped: a defect, a dust spot). The result,
:class:`Registration`, moves the map's camera positions of frame ``k``'s pixels
(:meth:`Registration.warp`) for the footprints; the fields' median over the frames
(:meth:`Registration.common_warp`) is what the capture set's lattice check reads through (a frame
swapped with another stays one panel pixel away from the others and is still refused).

The fit is symmetric in the sub-pixel phase, so a Gaussian that is not the true footprint moves
no anchor on average; what the estimator then uses is the PSF estimated from the registered
frames. The capture range is half the lattice spacing (``S`` panel px) where the first, affine
pass starts (a turn moves the corners further; the robust fit follows them): a common drift whose
median over the panel is beyond ``MAX_DRIFT_FRACTION`` of the spacing is refused, one beyond
``WARN_DRIFT_PX`` anywhere warned about.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

__all__ = ["Registration", "register_frames", "anchor_offsets", "ORDER", "WARN_DRIFT_PX",
           "MAX_DRIFT_FRACTION"]

#: order of the per-frame displacement polynomial in the camera coordinates (3: 10 terms per axis)
ORDER = 3
#: the measurement warns where a frame's displacement exceeds this anywhere on the panel (camera px)
WARN_DRIFT_PX = 0.25
#: a displacement beyond this fraction of the lattice spacing (S panel px in camera px) is refused:
#: half the spacing would put the light on the neighbouring lattice site
MAX_DRIFT_FRACTION = 0.4
_ANCHORS = (48, 30)       # anchors across the panel, per frame (x, y)
_COARSE = 4               # the first pass uses every 4th anchor
_R = 2                    # window half-width, camera px
_SIGMA0 = 0.8             # starting Gaussian width, camera px


@numba.njit(cache=True, inline="always")
def _phi(z, g):  # pragma: no cover - numba
    """The normal CDF at ``z`` given ``g = exp(-z²/2)`` (Abramowitz & Stegun 7.1.26: within
    1.5e-7), so that one ``exp`` serves the CDF and the density."""
    t = 1.0 / (1.0 + 0.3275911 * abs(z) * 0.7071067811865476)
    half = 0.5 * g * t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027
                                                                                   + t * 1.061405429))))
    return 1.0 - half if z >= 0 else half


@numba.njit(cache=True)
def _solve5(M, b):  # pragma: no cover - numba
    """Solve ``M x = b`` in place in ``b`` (Gaussian elimination, partial pivoting; ``M`` is
    overwritten); False where ``M`` is singular."""
    n = b.shape[0]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if not abs(M[p, c]) > 0:
            return False
        if p != c:
            for q in range(n):
                M[c, q], M[p, q] = M[p, q], M[c, q]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            for q in range(c, n):
                M[r, q] -= f * M[c, q]
            b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        acc = b[c]
        for q in range(c + 1, n):
            acc -= M[c, q] * b[q]
        b[c] = acc / M[c, c]
    return True


@numba.njit(cache=True, parallel=True)
def anchor_offsets(frame, pos, valid, start, R, n_iter, out):  # pragma: no cover - numba
    """For each anchor ``n``: fit ``A · Σ_j G(q − pos[n, j] − d; s) + B`` (``G`` a pixel-integrated
    Gaussian of width ``s``, ``j`` the anchor and its lit neighbours where ``valid``) to the
    ``(2R+1)²`` window of ``frame`` centred on ``pos[n, 0] + start[n]`` by Gauss–Newton from
    ``d = start[n]``. ``out[n]``: ``dx, dy, s, A, B, rms`` (the residual RMS over ``A``), NaN
    where the window leaves the frame or the fit fails."""
    H, W = frame.shape
    N, J = pos.shape[0], pos.shape[1]
    K = 2 * R + 1
    for n in numba.prange(N):
        for c in range(6):
            out[n, c] = np.nan
        ox = int(math.floor(pos[n, 0, 0] + start[n, 0] + 0.5)) - R
        oy = int(math.floor(pos[n, 0, 1] + start[n, 1] + 0.5)) - R
        if ox < 0 or oy < 0 or ox + K > W or oy + K > H:
            continue
        win = np.empty((K, K))
        tot = 0.0
        for b in range(K):
            for a in range(K):
                win[b, a] = frame[oy + b, ox + a]
                tot += win[b, a]
        if not tot > 0:
            continue
        th = np.array([start[n, 0], start[n, 1], 0.8, tot, 0.0])
        gx = np.empty((J, K))
        gy = np.empty((J, K))
        dgx = np.empty((J, K))
        dgy = np.empty((J, K))
        sgx = np.empty((J, K))
        sgy = np.empty((J, K))
        M = np.empty((5, 5))
        v = np.empty(5)
        act = np.zeros(J, np.bool_)
        ex, px, tx = np.empty(K + 1), np.empty(K + 1), np.empty(K + 1)
        ey, py, ty = np.empty(K + 1), np.empty(K + 1), np.empty(K + 1)
        jac = np.empty(5)
        ok = True
        rms = 0.0
        for it in range(n_iter + 1):
            s = th[2]
            for j in range(J):
                X = pos[n, j, 0] + th[0] - ox
                Y = pos[n, j, 1] + th[1] - oy
                reach = 0.5 + 3.5 * s  # a source further than this from the window adds < 2e-4
                act[j] = valid[n, j] and -reach < X < K - 1 + reach and -reach < Y < K - 1 + reach
                if not act[j]:
                    continue
                for a in range(K + 1):
                    e = (a - 0.5 - X) / s
                    f = (a - 0.5 - Y) / s
                    ge, gf = math.exp(-0.5 * e * e), math.exp(-0.5 * f * f)
                    ex[a], px[a] = _phi(e, ge), ge * 0.3989422804014327
                    ey[a], py[a] = _phi(f, gf), gf * 0.3989422804014327
                    tx[a], ty[a] = px[a] * e, py[a] * f
                for a in range(K):
                    gx[j, a] = ex[a + 1] - ex[a]
                    dgx[j, a] = -(px[a + 1] - px[a]) / s
                    sgx[j, a] = -(tx[a + 1] - tx[a]) / s
                    gy[j, a] = ey[a + 1] - ey[a]
                    dgy[j, a] = -(py[a + 1] - py[a]) / s
                    sgy[j, a] = -(ty[a + 1] - ty[a]) / s
            M[:, :] = 0.0
            v[:] = 0.0
            ss = 0.0
            for b in range(K):
                for a in range(K):
                    m = 0.0
                    jac[:] = 0.0
                    for j in range(J):
                        if not act[j]:
                            continue
                        m += gx[j, a] * gy[j, b]
                        jac[0] += dgx[j, a] * gy[j, b]
                        jac[1] += gx[j, a] * dgy[j, b]
                        jac[2] += sgx[j, a] * gy[j, b] + gx[j, a] * sgy[j, b]
                    jac[0] *= th[3]
                    jac[1] *= th[3]
                    jac[2] *= th[3]
                    jac[3] = m
                    jac[4] = 1.0
                    r = win[b, a] - (th[3] * m + th[4])
                    ss += r * r
                    for p in range(5):
                        v[p] += jac[p] * r
                        for q in range(5):
                            M[p, q] += jac[p] * jac[q]
            rms = math.sqrt(ss / (K * K)) / max(th[3], 1e-30)
            if it == n_iter:
                break
            for p in range(5):
                M[p, p] *= 1.0 + 1e-6
            step = v.copy()
            if not _solve5(M, step):
                ok = False
                break
            lim = max(abs(step[0]), abs(step[1])) / 0.4
            if lim > 1.0:
                step /= lim
            th += step
            if not (0.3 < th[2] < 2.5) or not th[3] > 0:
                ok = False
                break
            if abs(step[0]) < 1e-5 and abs(step[1]) < 1e-5:
                break
        if ok:
            out[n, 0] = th[0]
            out[n, 1] = th[1]
            out[n, 2] = th[2]
            out[n, 3] = th[3]
            out[n, 4] = th[4]
            out[n, 5] = rms


@numba.njit(cache=True, inline="always")
def _displacement(c, order, u, v):  # pragma: no cover
    """``c @ terms(u, v)`` (``c`` ``(2, T)``, the monomials of :func:`_terms` in its order);
    order 3, the default, written out."""
    if order == 3:
        u2, v2 = u * u, v * v
        t = (1.0, u, v, u2, u * v, v2, u2 * u, u2 * v, u * v2, v2 * v)
        dx = 0.0
        dy = 0.0
        for i in range(10):
            dx += c[0, i] * t[i]
            dy += c[1, i] * t[i]
        return dx, dy
    dx = 0.0
    dy = 0.0
    k = 0
    for d in range(order + 1):
        for j in range(d + 1):
            m = 1.0
            for _ in range(d - j):
                m *= u
            for _ in range(j):
                m *= v
            dx += c[0, k] * m
            dy += c[1, k] * m
            k += 1
    return dx, dy


@numba.njit(cache=True, parallel=True)
def _polynomial(p, cx, cy, norm, c, order, out):  # pragma: no cover
    """``out[n] = c @ terms(((x, y) − centre) / norm)`` (``c`` ``(2, T)``, the monomials of
    :func:`_terms` in its order) without the ``(N, T)`` matrix."""
    for n in numba.prange(p.shape[0]):
        u = (p[n, 0] - cx) / norm
        v = (p[n, 1] - cy) / norm
        dx, dy = _displacement(c, order, u, v)
        out[n, 0] = dx
        out[n, 1] = dy


@numba.njit(cache=True, parallel=True)
def _polynomial_maps(mx, my, valid, cx, cy, norm, c, order, Hc, Wc, ox, oy, view):  # pragma: no cover
    """:func:`_polynomial` on maps: ``(ox, oy) = (mx, my)`` plus the displacement where ``valid``,
    NaN elsewhere (no stacked copy of the points); ``view`` where the moved position lies in the
    ``Hc × Wc`` frame (``-0.5 <= x <= Wc - 0.5``, the same for y)."""
    H, W = mx.shape
    for y in numba.prange(H):
        for x in range(W):
            if not valid[y, x]:
                ox[y, x] = np.nan
                oy[y, x] = np.nan
                view[y, x] = False
                continue
            u = (mx[y, x] - cx) / norm
            v = (my[y, x] - cy) / norm
            dx, dy = _displacement(c, order, u, v)
            a = mx[y, x] + dx
            b = my[y, x] + dy
            ox[y, x] = a
            oy[y, x] = b
            view[y, x] = -0.5 <= a <= Wc - 0.5 and -0.5 <= b <= Hc - 0.5


def _terms(uv: np.ndarray, order: int) -> np.ndarray:
    """``(N, T)`` monomials ``u^i v^j`` (``i + j <= order``, 1 first, then u, v, …)."""
    u, v = uv[:, 0], uv[:, 1]
    cols = [u ** (d - j) * v ** j for d in range(order + 1) for j in range(d + 1)]
    return np.stack(cols, axis=1)


@dataclass
class Registration:
    """Per-frame displacement fields (camera px) of the sparse frames from the calibration's map.

    ``coeffs`` ``(K, 2, T)``: frame ``k``'s displacement ``(dx, dy)`` at camera ``(x, y)`` is
    ``coeffs[k] @ terms((x − centre) / norm)``; ``frames`` the per-frame report entries;
    ``lattice_px`` the camera spacing of the lit lattice (median), for the capture range;
    ``probe`` camera points over the panel where the fields are summarised.
    """

    coeffs: np.ndarray
    centre: tuple[float, float]
    norm: float
    order: int
    frames: list[dict[str, Any]] = field(default_factory=list)
    lattice_px: float = float("nan")
    probe: np.ndarray | None = None  # camera (x, y) of a 33×33 grid over the panel

    def common_px(self, stat: str = "max") -> float:
        """The ``"max"`` or ``"median"`` magnitude over the panel of the frames' median displacement
        (camera px)."""
        if self.probe is None or not len(self.probe):
            return 0.0
        d = self.common_warp(self.probe) - self.probe
        m = np.hypot(d[:, 0], d[:, 1])
        return float(np.max(m) if stat == "max" else np.median(m))

    def displacement(self, k: int, xy: np.ndarray) -> np.ndarray:
        """``(N, 2)`` displacement of frame ``k`` at camera ``xy`` ``(N, 2)`` (x, y), not numpy axis order."""
        return self._eval(self.coeffs[int(k)], xy)

    def _eval(self, c: np.ndarray, xy: np.ndarray) -> np.ndarray:
        p = np.ascontiguousarray(xy, np.float64).reshape(-1, 2)
        if len(p) < 20000:  # a few points: the term matrix (no parallel launch)
            return _terms((p - np.asarray(self.centre)) / self.norm, self.order) @ np.asarray(c).T
        out = np.empty_like(p)
        _polynomial(p, float(self.centre[0]), float(self.centre[1]), float(self.norm),
                    np.ascontiguousarray(c, np.float64), int(self.order), out)
        return out

    def warp(self, k: int, xy: np.ndarray) -> np.ndarray:
        """Camera positions of frame ``k``'s pixels: ``xy`` (the map's) plus the displacement."""
        return np.asarray(xy, np.float64) + self.displacement(k, xy)

    def mean_warp_maps(self, map_x: np.ndarray, map_y: np.ndarray, valid: np.ndarray,
                       camera_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera maps ``(map_x, map_y)`` (the calibration's, ``(H_panel, W_panel)``) moved by the
        mean of the frames' displacement fields (one polynomial, the mean of their coefficients:
        one evaluation, where :meth:`common_warp` takes S² and a median), NaN outside ``valid``,
        and where the moved positions are in the ``camera_shape`` frame (and ``valid``)."""
        ox, oy = np.empty(map_x.shape), np.empty(map_x.shape)
        view = np.empty(map_x.shape, np.bool_)
        c = np.ascontiguousarray(self.coeffs.mean(axis=0))
        _polynomial_maps(np.ascontiguousarray(map_x, np.float64), np.ascontiguousarray(map_y, np.float64),
                         np.ascontiguousarray(valid, np.bool_), float(self.centre[0]),
                         float(self.centre[1]), float(self.norm), c, int(self.order),
                         int(camera_shape[0]), int(camera_shape[1]), ox, oy, view)
        return ox, oy, view

    def common_warp(self, xy: np.ndarray) -> np.ndarray:
        """``xy`` plus the median over the frames of their displacements (per point)."""
        p = np.asarray(xy, np.float64)
        d = np.stack([self.displacement(k, p) for k in range(len(self.coeffs))])
        return p + np.median(d, axis=0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: the model, the limits, the per-frame entries and the fields themselves
        (``coefficients`` of the monomials ``u^i v^j``, ``u, v = ((x, y) − centre) / norm``)."""
        return {"model": f"polynomial of order {self.order} in camera (x, y) per frame, camera px",
                "warn_above_px": WARN_DRIFT_PX, "lattice_px": round(self.lattice_px, 4),
                "max_px": max((f["max_px"] for f in self.frames), default=0.0), "frames": self.frames,
                "order": self.order, "centre": list(self.centre), "norm": self.norm,
                "coefficients": np.round(self.coeffs, 9).tolist()}


#: the anchor and its 8 neighbours on the frame's lattice (steps of S panel px), and which of them
#: are its side neighbours
_SQUARE = np.array([(0, 0)] + [(a, b) for b in (-1, 0, 1) for a in (-1, 0, 1) if (a, b) != (0, 0)])
_SIDES = (2, 4, 5, 7)


def _neighbours(S: int, k: int, subpixel: dict[str, np.ndarray] | None, X: np.ndarray,
                Y: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    """The anchor's 8 neighbours (steps of ``S`` panel px, the anchor first) and the indices of the
    4 nearest: the square around it, or, where one colour's sub-pixels leave its side neighbours
    dark (a colour on every other pixel at an odd ``S``: a checkerboard), the 8 nearest steps of
    the colour's own lattice (there the diagonals, then two steps along x and y). ``X``, ``Y``:
    the anchors' panel pixels."""
    if subpixel is None:
        return _SQUARE, _SIDES
    has = np.asarray(subpixel["has"], bool)
    hp, wp = has.shape
    own = has[Y, X]
    if not own.any():
        return _SQUARE, _SIDES
    X, Y = X[own], Y[own]

    def lit(a: int, b: int) -> float:  # the share of the anchors whose neighbour (a, b) has the colour
        x, y = X + S * a, Y + S * b
        inside = (x >= 0) & (x < wp) & (y >= 0) & (y < hp)
        return float(has[y[inside], x[inside]].mean()) if inside.any() else 0.0

    if all(lit(*_SQUARE[j]) > 0.5 for j in _SIDES):
        return _SQUARE, _SIDES
    steps = sorted(((a, b) for b in range(-2, 3) for a in range(-2, 3) if (a, b) != (0, 0)),
                   key=lambda ab: ab[0] ** 2 + ab[1] ** 2)
    keep = [ab for ab in steps if lit(*ab) > 0.5][:8]
    if len(keep) < 8:  # not a lattice the 8-neighbour model describes
        return _SQUARE, _SIDES
    return np.array([(0, 0)] + keep), (1, 2, 3, 4)


def _anchor_points(cm: Any, S: int, k: int, subpixel: dict[str, np.ndarray] | None,
                   n: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Camera positions ``(N, 9, 2)`` of frame ``k``'s anchors and their 8 lit neighbours (the
    anchor first, :func:`_neighbours`), which of them are there (``(N, 9)`` bool), and the
    indices of the 4 nearest neighbours."""
    hp, wp = cm.panel_shape
    dy, dx = divmod(k, S)
    ni, nj = (wp - 1 - dx) // S, (hp - 1 - dy) // S
    off, sides = _SQUARE, _SIDES
    for margin in (1, 2):  # anchors far enough in for their neighbours (2 steps on a checkerboard)
        ii = np.unique(np.linspace(margin, ni - margin, n[0]).round().astype(np.int64))
        jj = np.unique(np.linspace(margin, nj - margin, n[1]).round().astype(np.int64))
        I, Jg = np.meshgrid(ii, jj)
        if margin == 1:
            off, sides = _neighbours(S, k, subpixel, dx + S * I.ravel(), dy + S * Jg.ravel())
            if np.abs(off).max() <= 1:
                break
    X = dx + S * (I.ravel()[:, None] + off[None, :, 0])
    Y = dy + S * (Jg.ravel()[:, None] + off[None, :, 1])
    pts = np.stack([X, Y], axis=2).reshape(-1, 2).astype(np.float64)
    if subpixel is not None:
        xi, yi = pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64)
        pts = pts + np.stack([subpixel["dx"][yi, xi], subpixel["dy"][yi, xi]], axis=1)
    cam = np.full(pts.shape, np.nan)
    ok = np.isfinite(pts).all(axis=1)
    cam[ok] = cm.points(pts[ok])
    cam = cam.reshape(-1, 9, 2)
    return cam, np.isfinite(cam).all(axis=2), sides


def _fit_field(xy: np.ndarray, d: np.ndarray, centre: np.ndarray, norm: float, order: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares polynomial field through displacements ``d`` at ``xy``, refitted thrice
    without the points beyond 4 robust σ (at least 0.02 px): ``(coeffs (2, T), kept mask)``."""
    A = _terms((xy - centre) / norm, order)
    keep = np.isfinite(d).all(axis=1)
    c = np.zeros((2, A.shape[1]))
    for _ in range(4):
        if keep.sum() < 3 * A.shape[1]:
            return np.full((2, A.shape[1]), np.nan), keep
        Ak = A[keep]
        # the normal equations without BLAS (a 10-column fit; BLAS threads cost more than it)
        N_ = np.einsum("ni,nj->ij", Ak, Ak)
        c = np.linalg.solve(N_ + 1e-12 * np.trace(N_) * np.eye(len(N_)), np.einsum("ni,nc->ic", Ak, d[keep])).T
        res = np.hypot(*(d - A @ c.T).T)
        mad = float(np.median(res[keep]))
        keep = np.isfinite(res) & (res <= max(4.0 * 1.2 * mad, 0.02))
    return c, keep


class NoLattice(Exception):
    """The frames' lit pixels have no lattice of lit neighbours: the anchor model does not apply."""


def _lattice_spacing(cam: np.ndarray, sides: tuple[int, ...]) -> np.ndarray:
    """Per anchor, the smallest camera distance to its 4 nearest neighbours (``sides``: their
    indices in :func:`_anchor_points` order)."""
    d = np.stack([np.hypot(*(cam[:, j] - cam[:, 0]).T) for j in sides])
    m = np.where(np.isfinite(d), d, np.inf).min(axis=0)  # no warning where a colour has no neighbour
    return np.where(np.isfinite(m), m, np.nan)


def register_frames(calib: Any, frames: Any, S: int, *, subpixel: dict[str, np.ndarray] | None = None,
                    order: int = ORDER) -> Registration:
    """Displacement fields of the ``S²`` sparse ``frames`` (dark-subtracted, flat-divided, in
    ``sparse.json`` order) from ``calib``'s map (module docstring).

    Raises :class:`~panelrectify.errors.InvalidInputError` where a frame's displacement is beyond
    what the lattice lets it measure (``MAX_DRIFT_FRACTION`` of its spacing).
    """
    cm = calib.compact_map()
    H, W = (int(v) for v in calib.camera_shape)
    hp, wp = cm.panel_shape
    centre = np.array([(W - 1) / 2, (H - 1) / 2])
    norm = max(H, W) / 2
    probe = np.stack(np.meshgrid(np.linspace(0, wp - 1, 33), np.linspace(0, hp - 1, 33)), -1).reshape(-1, 2)
    probe_cam = cm.points(np.concatenate([[[(wp - 1) / 2, (hp - 1) / 2]], probe]))
    probe_cam = probe_cam[np.isfinite(probe_cam).all(axis=1)]
    T = (order + 1) * (order + 2) // 2
    coeffs = np.zeros((S * S, 2, T))
    report, spacing = [], []
    for k in range(S * S):
        cam, valid, sides = _anchor_points(cm, S, k, subpixel, _ANCHORS)
        use = valid[:, 0] & valid.sum(axis=1).astype(bool)
        sp = _lattice_spacing(cam, sides)
        if not np.isfinite(sp).any():
            raise NoLattice(f"frame {divmod(k, S)} lights no pixel with lit neighbours within {2 * S} "
                            f"panel px (the colour's own lattice)")
        spacing.append(float(np.nanmedian(sp)))
        use &= np.nan_to_num(sp) >= min(2.4, float(np.nanpercentile(sp, 50)))
        cam, valid = np.ascontiguousarray(cam[use]), np.ascontiguousarray(valid[use])
        fr = np.ascontiguousarray(frames[k], dtype=np.float32)
        c = np.zeros((2, T))
        for coarse in (True, False):
            sel = np.arange(len(cam))[::_COARSE] if coarse else np.arange(len(cam))
            start = np.zeros((len(sel), 2)) if coarse else _terms((cam[sel, 0] - centre) / norm, order) @ c.T
            out = np.empty((len(sel), 6))
            anchor_offsets(fr, np.ascontiguousarray(cam[sel]), np.ascontiguousarray(valid[sel]),
                           np.ascontiguousarray(start), _R, 10 if coarse else 5, out)
            c, keep = _fit_field(cam[sel, 0], out[:, :2], centre, norm, 1 if coarse else order)
            if coarse:
                c = np.concatenate([c, np.zeros((2, T - c.shape[1]))], axis=1)
            if not np.isfinite(c).all():
                c = np.zeros((2, T))
                keep = np.zeros(len(sel), bool)
                break
        coeffs[k] = c
        report.append(_frame_entry(c, cam[sel, 0], out, keep, probe_cam, centre, norm, order, (k // S, k % S)))
    reg = Registration(coeffs, (float(centre[0]), float(centre[1])), float(norm), order, report,
                       float(np.nanmedian(spacing)), probe_cam)
    return reg


def _frame_entry(c: np.ndarray, xy: np.ndarray, out: np.ndarray, keep: np.ndarray, probe: np.ndarray,
                 centre: np.ndarray, norm: float, order: int, phase: tuple[int, int]) -> dict[str, Any]:
    """One frame's report: the displacement at the panel centre (camera px), the field's turn
    (degrees) and scale change (ppm) there, its largest magnitude over the panel, the anchors'
    residual RMS about it, their count and kept share, and their median Gaussian width."""
    A = _terms((probe - centre) / norm, order)
    d = A @ c.T
    eps = 1.0
    q = probe[:1] + np.array([[0.0, 0.0], [eps, 0.0], [0.0, eps]])
    dq = _terms((q - centre) / norm, order) @ c.T
    J = np.stack([(dq[1] - dq[0]) / eps, (dq[2] - dq[0]) / eps], axis=1)  # J[:, 0] = d(disp)/dx
    res = np.hypot(*(out[:, :2] - _terms((xy - centre) / norm, order) @ c.T).T)
    ok = keep & np.isfinite(res)
    return {"frame": list(phase), "centre_px": [round(float(d[0, 0]), 5), round(float(d[0, 1]), 5)],
            "turn_deg": round(math.degrees(0.5 * float(J[1, 0] - J[0, 1])), 6),
            "scale_ppm": round(1e6 * 0.5 * float(J[0, 0] + J[1, 1]), 3),
            "max_px": round(float(np.max(np.hypot(d[:, 0], d[:, 1]))), 5),
            "residual_rms_px": round(float(np.sqrt(np.mean(res[ok] ** 2))), 5) if ok.any() else None,
            "anchors": int(len(out)), "kept": round(float(ok.mean()), 4) if len(ok) else 0.0,
            "sigma_px": round(float(np.nanmedian(out[ok, 2])), 4) if ok.any() else None}


def edge_light(calib: Any, frames: Any, S: int, warp: Any, subpixel: dict[str, np.ndarray] | None = None
               ) -> list[dict[str, float]]:
    """Per frame, the light at its outermost lit column or row on each panel edge over the light one
    lattice step inside (``left``, ``right``, ``top``, ``bottom``; NaN where the edge is out of the
    frame), read through ``warp`` (camera ``(N, 2)`` → camera). About 1 where the registration is
    right; about 0 on one side where it is a whole lattice step (``S`` panel px) off — a drift of
    more than half the lattice spacing, locked onto the neighbouring site."""
    cm = calib.compact_map()
    hp, wp = cm.panel_shape
    H, W = (int(v) for v in calib.camera_shape)
    out = []
    for k in range(S * S):
        dy, dx = divmod(k, S)
        xs = np.arange(dx, wp, S)[1:-1:2]
        ys = np.arange(dy, hp, S)[1:-1:2]
        x0, x1 = dx, dx + S * ((wp - 1 - dx) // S)
        y0, y1 = dy, dy + S * ((hp - 1 - dy) // S)
        sides = {"left": (np.full_like(ys, x0), ys, S, 0), "right": (np.full_like(ys, x1), ys, -S, 0),
                 "top": (xs, np.full_like(xs, y0), 0, S), "bottom": (xs, np.full_like(xs, y1), 0, -S)}
        entry = {}
        for name, (px, py, sx, sy) in sides.items():
            vals = []
            for ox, oy in ((0, 0), (sx, sy)):
                pts = np.stack([px + ox, py + oy], axis=1).astype(np.float64)
                if subpixel is not None:
                    xi, yi = pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64)
                    pts = pts + np.stack([subpixel["dx"][yi, xi], subpixel["dy"][yi, xi]], axis=1)
                ok = np.isfinite(pts).all(axis=1)
                cam = np.full(pts.shape, np.nan)
                cam[ok] = warp(cm.points(pts[ok]))
                c = np.floor(cam + 0.5)
                inside = np.isfinite(c).all(axis=1) & (c[:, 0] >= 1) & (c[:, 0] < W - 1) & (c[:, 1] >= 1) & (c[:, 1] < H - 1)
                ci = np.where(inside[:, None], c, 1).astype(np.int64)
                v = np.asarray(frames[k][ci[:, 1], ci[:, 0]], np.float64)
                vals.append(np.where(inside, v, np.nan))
            both = np.isfinite(vals[0]) & np.isfinite(vals[1])
            inner = float(np.mean(vals[1][both])) if both.sum() >= 8 else float("nan")
            entry[name] = float(np.mean(vals[0][both]) / inner) if inner > 0 else float("nan")
        out.append(entry)
    return out
