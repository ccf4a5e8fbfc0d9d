"""The homography panel → camera: the paper's global parameters (eq. (1), (6)–(8))."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..io import as_points
from .protocol import FailedEstimation, PanelToCamera, check_params

__all__ = ["Homography", "normalize_points"]


def normalize_points(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalisation: ``(T, p')`` with ``p' = T p`` centred and of mean distance √2."""
    c = points.mean(axis=0)
    d = np.sqrt(((points - c) ** 2).sum(axis=1)).mean()
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    T = np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])
    return T, (points - c) * s


def _apply(M: np.ndarray, p: np.ndarray) -> np.ndarray:
    w = p[:, 0] * M[2, 0] + p[:, 1] * M[2, 1] + M[2, 2]
    x = (p[:, 0] * M[0, 0] + p[:, 1] * M[0, 1] + M[0, 2]) / w
    y = (p[:, 0] * M[1, 0] + p[:, 1] * M[1, 1] + M[1, 2]) / w
    return np.stack([x, y], axis=1)


class Homography(PanelToCamera):
    """A plane-to-plane projective map, panel (x, y) → camera (x, y).

    >>> H = Homography(np.array([[1.27, 0.0, 10.0], [0.0, 1.27, 5.0], [0.0, 0.0, 1.0]]))
    >>> H([[0.0, 0.0], [100.0, 0.0]]).tolist()
    [[10.0, 5.0], [137.0, 5.0]]
    >>> np.allclose(H.inverse(H([[3.5, 7.25]])), [[3.5, 7.25]])
    True
    """

    def __init__(self, matrix: np.ndarray) -> None:
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (3, 3) or not np.isfinite(m).all():
            raise InvalidInputError(f"a homography is a finite 3x3 matrix, got shape {m.shape}")
        self.matrix = m / m[2, 2] if m[2, 2] != 0 else m

    @classmethod
    def from_estimate(
        cls, src: object, dst: object, *, weights: np.ndarray | None = None
    ) -> "Homography | FailedEstimation":
        """Normalised DLT fit of ``dst ≈ H(src)`` (src panel, dst camera, both ``(N, 2)``, N ≥ 4).

        Points with a NaN coordinate are ignored. Returns :class:`FailedEstimation` when fewer than
        4 usable points remain or they are degenerate (collinear).
        """
        s, d = as_points(src, "src"), as_points(dst, "dst")
        if s.shape != d.shape:
            return FailedEstimation(f"src has {len(s)} points but dst has {len(d)}")
        ok = np.isfinite(s).all(axis=1) & np.isfinite(d).all(axis=1)
        w = np.ones(len(s)) if weights is None else np.asarray(weights, dtype=np.float64)
        ok &= w > 0
        s, d, w = s[ok], d[ok], w[ok]
        if len(s) < 4:
            return FailedEstimation(f"a homography needs at least 4 point pairs, got {len(s)}")
        Ts, sn = normalize_points(s)
        Td, dn = normalize_points(d)
        n = len(s)
        A = np.zeros((2 * n, 9))
        x, y, u, v = sn[:, 0], sn[:, 1], dn[:, 0], dn[:, 1]
        A[0::2, 0], A[0::2, 1], A[0::2, 2] = -x, -y, -1
        A[0::2, 6], A[0::2, 7], A[0::2, 8] = u * x, u * y, u
        A[1::2, 3], A[1::2, 4], A[1::2, 5] = -x, -y, -1
        A[1::2, 6], A[1::2, 7], A[1::2, 8] = v * x, v * y, v
        sw = np.sqrt(w)
        A[0::2] *= sw[:, None]
        A[1::2] *= sw[:, None]
        if len(A) < 9:  # 4 pairs: 8x9; pad so that the reduced SVD holds the null vector
            A = np.vstack([A, np.zeros((9 - len(A), 9))])
        _, sv, vt = np.linalg.svd(A, full_matrices=False)
        if sv[7] < 1e-10 * sv[0]:
            return FailedEstimation("the points are degenerate (collinear or repeated)")
        Hn = vt[-1].reshape(3, 3)
        H = np.linalg.inv(Td) @ Hn @ Ts
        if abs(H[2, 2]) < 1e-15 or not np.isfinite(H).all():
            return FailedEstimation("the fitted homography is singular")
        return cls(H)

    def __call__(self, panel_xy: object) -> np.ndarray:
        """Camera (x, y) ``(N, 2)`` of panel points ``(N, 2)`` (x, y)."""
        return _apply(self.matrix, as_points(panel_xy))

    def inverse(self, camera_xy: object) -> np.ndarray:
        """Panel (x, y) ``(N, 2)`` of camera points ``(N, 2)``, through the inverse matrix."""
        return _apply(Homography(np.linalg.inv(self.matrix)).matrix, as_points(camera_xy))

    def jacobian(self, panel_xy: object) -> np.ndarray:
        """``(N, 2, 2)`` derivative d(camera)/d(panel) at each panel point."""
        p = as_points(panel_xy)
        M = self.matrix
        w = p[:, 0] * M[2, 0] + p[:, 1] * M[2, 1] + M[2, 2]
        q = _apply(M, p)
        J = np.empty((len(p), 2, 2))
        for r in range(2):
            for c in range(2):
                J[:, r, c] = (M[r, c] - q[:, r] * M[2, c]) / w
        return J

    def dense_map(
        self, panel_shape: tuple[int, int], *, dtype: type = np.float32
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(map_x, map_y, valid)`` on the panel pixel grid ``(H_panel, W_panel)``.

        ``valid`` is True wherever the homography is finite and in front of the camera (w > 0).
        """
        h, w = int(panel_shape[0]), int(panel_shape[1])
        M = self.matrix
        x = np.arange(w, dtype=np.float64)[None, :]
        y = np.arange(h, dtype=np.float64)[:, None]
        den = M[2, 0] * x + (M[2, 1] * y + M[2, 2])
        valid = den > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / den
            mx = ((M[0, 0] * x + (M[0, 1] * y + M[0, 2])) * inv).astype(dtype)
            my = ((M[1, 0] * x + (M[1, 1] * y + M[1, 2])) * inv).astype(dtype)
        mx[~valid] = np.nan
        my[~valid] = np.nan
        return mx, my, valid

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``{"matrix": (3, 3) float64}``."""
        return {"matrix": self.matrix}

    def params(self) -> dict[str, Any]:
        """``{"model": "Homography", "version": 1}``."""
        return {"model": "Homography", "version": 1}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], params: dict[str, Any],
                    spec: object = None) -> "Homography":
        """Rebuild from :meth:`to_arrays` (``params`` is ``{}`` in older files)."""
        if params:
            check_params(params, "Homography")
        return cls(arrays["matrix"])

    def __repr__(self) -> str:
        rows = "; ".join(" ".join(f"{v:.6g}" for v in r) for r in self.matrix)
        return f"Homography([{rows}])"
