"""The one protocol of every panel → camera model, and what the models share to follow it.

:class:`PanelToCamera` is the abstract base (after scikit-image ``transform/_geometric.py``):
``from_estimate`` returns the model or a falsy :class:`FailedEstimation` carrying the reason;
``model(panel_xy)``, ``model.inverse(camera_xy)``, ``residuals(panel_xy, camera_xy)``,
``jacobian``, ``dense_map``, ``to_arrays`` / ``params`` / ``from_arrays`` and ``__repr__``.

>>> from panelrectify.mapping import Homography
>>> H = Homography.from_estimate([[0, 0], [1, 0], [0, 1]], [[0, 0], [2, 0], [0, 2]])
>>> bool(H), H
(False, FailedEstimation('a homography needs at least 4 point pairs, got 3'))
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..io import as_points

__all__ = ["FailedEstimation", "PanelToCamera", "check_params", "newton_inverse", "numeric_jacobian"]


@dataclass(frozen=True)
class FailedEstimation:
    """A falsy result of a failed estimation; ``reason`` says why."""

    reason: str

    def __bool__(self) -> bool:
        return False

    def __repr__(self) -> str:
        return f"FailedEstimation({self.reason!r})"


class PanelToCamera(abc.ABC):
    """A geometric model panel (x, y) → camera (x, y); every model of :mod:`panelrectify.mapping`.

    Points are ``(N, 2)`` float64 (x, y), not numpy axis order (docs/conventions.md). Panel units
    are panel px (or the printed target's unit), camera units camera px.
    """

    @classmethod
    @abc.abstractmethod
    def from_estimate(cls, *args: Any, **kwargs: Any) -> Any:
        """Fit the model; return it, or a :class:`FailedEstimation` on degenerate input (never raise)."""

    @abc.abstractmethod
    def __call__(self, panel_xy: object) -> np.ndarray:
        """Camera (x, y) ``(N, 2)`` float64 of panel points ``(N, 2)``."""

    @abc.abstractmethod
    def inverse(self, camera_xy: object) -> np.ndarray:
        """Panel (x, y) ``(N, 2)`` float64 of camera points ``(N, 2)``; NaN where there is none."""

    @abc.abstractmethod
    def jacobian(self, panel_xy: object) -> np.ndarray:
        """``(N, 2, 2)`` derivative d(camera)/d(panel) at panel points."""

    def residuals(self, panel_xy: object, camera_xy: object) -> np.ndarray:
        """``(N,)`` Euclidean distance ``|model(panel_xy) - camera_xy|`` per point, camera px."""
        return np.sqrt(((self(panel_xy) - as_points(camera_xy, "camera_xy")) ** 2).sum(axis=1))

    def dense_map(
        self, panel_shape: tuple[int, int], *, dtype: type = np.float32
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(map_x, map_y, valid)`` on the panel pixel grid ``(H_panel, W_panel)``.

        The inverse map for resampling (OpenCV ``remap`` convention): camera (x, y) of every panel
        pixel centre, NaN where ``valid`` is False. This default evaluates the model row block by
        row block; models with a faster exact evaluation override it.
        """
        h, w = int(panel_shape[0]), int(panel_shape[1])
        mx, my = np.empty((h, w), dtype), np.empty((h, w), dtype)
        xs = np.arange(w, dtype=np.float64)
        block = max(1, 2**20 // max(w, 1))
        for y0 in range(0, h, block):
            ys = np.arange(y0, min(y0 + block, h), dtype=np.float64)
            X, Y = np.meshgrid(xs, ys)
            q = self(np.stack([X.ravel(), Y.ravel()], axis=1)).reshape(len(ys), w, 2)
            mx[y0 : y0 + len(ys)], my[y0 : y0 + len(ys)] = q[..., 0], q[..., 1]
        valid = np.isfinite(mx) & np.isfinite(my)
        return mx, my, valid

    @abc.abstractmethod
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for a pickle-free ``.npz`` (with :meth:`params`, all :meth:`from_arrays` needs)."""

    @abc.abstractmethod
    def params(self) -> dict[str, Any]:
        """JSON-able parameters: at least ``model`` (the class name) and ``version``."""

    @classmethod
    @abc.abstractmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any],
                    spec: object = None) -> Any:
        """Rebuild from :meth:`to_arrays` and :meth:`params` (and the pattern spec of grid models)."""

    @abc.abstractmethod
    def __repr__(self) -> str: ...


def check_params(params: dict[str, Any], model: str) -> None:
    """Raise :class:`InvalidInputError` unless ``params`` describe ``model`` version 1."""
    if not isinstance(params, dict) or params.get("model") != model or params.get("version") != 1:
        got = params.get("model") if isinstance(params, dict) else type(params).__name__
        raise InvalidInputError(f"params describe {got!r}, expected {model!r} version 1")


def numeric_jacobian(model: Any, p: np.ndarray, step: float) -> np.ndarray:
    """``(N, 2, 2)`` central-difference d(model)/d(p) with ``step`` in the units of ``p``."""
    J = np.empty((len(p), 2, 2))
    for c in range(2):
        d = np.zeros(2)
        d[c] = step
        J[:, :, c] = (model(p + d) - model(p - d)) / (2 * step)
    return J


def newton_inverse(model: Any, jacf: Any, start: Any, q: np.ndarray, *, tol: float,
                   max_iter: int) -> np.ndarray:
    """Solve ``model(p) = q`` for p by damped Newton, vectorised, from ``p = start.inverse(q)``.

    ``start`` is a model with an inverse (a homography fitted to the model); ``jacf(p)`` gives
    ``(n, 2, 2)``. NaN where the iteration does not reach ``max(tol, 1e-7)`` camera px.
    """
    out = np.full_like(q, np.nan)
    ok = np.isfinite(q).all(axis=1)
    if not ok.any():
        return out
    qq = q[ok]
    p = start.inverse(qq)
    f = model(p) - qq
    err = np.sqrt((f**2).sum(axis=1))
    active = np.isfinite(err)
    for _ in range(max_iter):
        act = active & (err > tol)
        if not act.any():
            break
        idx = np.nonzero(act)[0]
        J = jacf(p[idx])
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        fi = f[idx]
        dx = (J[:, 1, 1] * fi[:, 0] - J[:, 0, 1] * fi[:, 1]) / det
        dy = (-J[:, 1, 0] * fi[:, 0] + J[:, 0, 0] * fi[:, 1]) / det
        step = np.stack([dx, dy], axis=1)
        alpha = np.ones(len(idx))
        pending = np.ones(len(idx), dtype=bool)
        for _ in range(8):  # backtracking: accept the first step that reduces the error
            sel = np.nonzero(pending)[0]
            if len(sel) == 0:
                break
            pn = p[idx[sel]] - alpha[sel, None] * step[sel]
            fn = model(pn) - qq[idx[sel]]
            en = np.sqrt((fn**2).sum(axis=1))
            good = np.isfinite(en) & (en < err[idx[sel]])
            g = sel[good]
            p[idx[g]] = pn[good]
            f[idx[g]] = fn[good]
            err[idx[g]] = en[good]
            pending[g] = False
            alpha[sel[~good]] *= 0.5
        stuck = idx[pending]
        active[stuck] = False
    conv = np.isfinite(err) & (err <= max(tol, 1e-7))
    res = np.full_like(qq, np.nan)
    res[conv] = p[conv]
    out[ok] = res
    return out
