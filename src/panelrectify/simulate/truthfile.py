"""The simulator's ground-truth file ``truth.npz``: the exact map and what was rendered."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io import atomic_path

__all__ = ["save_truth", "TRUTH_SCHEMA_VERSION"]

TRUTH_SCHEMA_VERSION = 1


def save_truth(path: str | Path, cap) -> None:  # cap: SimCapture
    """Write ``truth.npz`` atomically: ``map_x``, ``map_y`` float64 plus metadata and defects.

    Keys: ``map_x``, ``map_y`` ``(H_panel, W_panel)`` float64 (camera (x, y) of each panel pixel
    centre); ``rig``, ``photometry``, ``defects`` (JSON strings); ``seed``; ``schema_version``;
    each key of ``SimCapture.defects_applied``; with a pattern also ``pattern`` (its JSON) and
    ``dots_xy`` ``(rows * cols, 2)`` camera (x, y) of the dot centres. Loads with
    ``allow_pickle=False``.
    """
    map_x, map_y = cap.truth_map()
    arrays = {
        "schema_version": np.array(TRUTH_SCHEMA_VERSION),
        "map_x": map_x,
        "map_y": map_y,
        "rig": np.array(cap.rig.to_json()),
        "photometry": np.array(json.dumps(cap.photometry.to_dict())),
        "defects": np.array(json.dumps(cap.defects.to_dict())),
        "seed": np.array(cap.seed),
        **{k: np.asarray(v) for k, v in cap.defects_applied.items()},
    }
    if cap.spec is not None:
        arrays["pattern"] = np.array(cap.spec.to_json())
        arrays["dots_xy"] = cap.dot_truth()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
