"""Accuracy against the simulator's exact truth, per lens and method: the published figures and their check.

One scene per lens (seeded): a capture of the dot pattern (seed 0) is calibrated by each method; its
dense map is compared with the truth map at every panel pixel (panel px, inside the dot grid and in
the border strip beyond the outer dots), and a *later* capture of a textured panel (seed 1) is
rectified through the calibration and compared, in DN, with the same capture resampled bilinearly
(float64, ``scipy.ndimage.map_coordinates``) at the truth map, inside the dot grid.

The figures are stored in ``bench/expected.json`` (``small``: scale 0.25, for ``make test``;
``full``: 4896x2752 / 3840x2160, for ``make test-slow`` and ``make bench``) with the tolerances the
tests assert; ``tests/test_promise.py`` imports this file so that both compute them one way.

Usage: ``.venv/bin/python bench/bench_accuracy.py [--size full|small] [--lenses paper,...]
[--update]`` (``--update`` rewrites the stored figures of that size: do it deliberately, and say why
in the commit).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

EXPECTED_PATH = Path(__file__).resolve().parent / "expected.json"
LENSES = ("paper", "barrel", "mustache", "fisheye")
#: variant name -> (method, centroid); None is the method's default estimator
VARIANTS: dict[str, tuple[str, str | None]] = {
    "global": ("global", None),
    "local": ("local", None),
    "guided": ("guided", None),
    "guided-weighted": ("guided", "weighted"),
    "parametric": ("parametric", None),
    "smooth": ("smooth", None),
}
#: size name -> rig scale and dot pitch (panel px); the dots are 3x3 panel px at every size
SIZES = {"small": (0.25, 20), "full": (1.0, 40)}
DOT_SEED, LATER_SEED = 0, 1
#: issue 5's targets for the smooth map inside the grid, panel px (RMS, max; strip RMS <= 0.05)
ISSUE5_TARGETS = {"paper": (0.004, 0.02), "barrel": (0.008, 0.04), "mustache": (0.008, 0.04),
                  "fisheye": (0.008, 0.04)}
#: written into a new expected.json; the stored file's own block is what tests and bench use
DEFAULT_TOLERANCE = {
    "factor": {"map_rms": 1.5, "map_p99": 2.0, "map_max": 2.0, "strip_rms": 1.5, "strip_max": 2.0,
               "dn_rms": 1.5, "dn_p99": 2.0, "dn_max": 2.0},
    "gain_floor": 1e-4,
    "coverage_drop": 0.001,
}


@dataclass
class Scene:
    """One lens at one size: the captures, the truth and what is derived from it once."""

    lens: str
    size: str
    spec: Any  # DotGridSpec
    dots: np.ndarray  # (H_cam, W_cam) uint16 capture of the dot pattern
    later: np.ndarray  # (H_cam, W_cam) uint16 capture of the textured panel
    truth_x: np.ndarray  # (H_panel, W_panel) float64
    truth_y: np.ndarray
    jac: tuple[np.ndarray, ...]  # d cam / d panel of the truth map (np.gradient), 4 arrays
    in_grid: np.ndarray  # (H_panel, W_panel) bool: inside the rectangle of the outer dot centres
    reference: np.ndarray  # (H_panel, W_panel) float64: ``later`` resampled at the truth map


def texture(panel_shape: tuple[int, int], seed: int = 7) -> np.ndarray:
    """A textured panel image: drive 0.5 +- 0.15 (1 sigma), correlated over ~2 panel px, float64."""
    from scipy.ndimage import gaussian_filter

    t = gaussian_filter(np.random.default_rng(seed).random(panel_shape), 2.0, mode="wrap")
    t = (t - t.mean()) / t.std()
    return np.clip(0.5 + 0.15 * t, 0.05, 0.95)


def make_scene(lens: str, size: str = "small") -> Scene:
    """Render the scene of ``lens`` at ``size`` (see the module docstring)."""
    from scipy.ndimage import map_coordinates

    from panelrectify import DotGridSpec, render_pattern
    from panelrectify.simulate import preset_rig, simulate_capture

    scale, pitch = SIZES[size]
    rig = preset_rig(lens, scale=scale)
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=pitch, dot=3)
    dots = simulate_capture(render_pattern(spec), rig, seed=DOT_SEED).image
    later = simulate_capture(texture((h, w)), rig, seed=LATER_SEED).image
    tx, ty = rig.truth_map()
    jac = (np.gradient(tx, axis=1), np.gradient(tx, axis=0), np.gradient(ty, axis=1),
           np.gradient(ty, axis=0))
    x0, y0, x1, y1 = spec.grid_bounds()
    in_grid = np.zeros((h, w), bool)
    in_grid[math.ceil(y0) : math.floor(y1) + 1, math.ceil(x0) : math.floor(x1) + 1] = True
    # cval NaN: a sample whose 2x2 neighbourhood leaves the capture is NaN, as in rectify
    ref = map_coordinates(later.astype(np.float64), [ty, tx], order=1, mode="constant", cval=np.nan)
    return Scene(lens, size, spec, dots, later, tx, ty, jac, in_grid, ref)


def _stats(v: np.ndarray) -> tuple[float, float, float]:
    """RMS, p99 and max of the finite values of ``v`` (NaN, NaN, NaN if none)."""
    v = v[np.isfinite(v)]
    if not v.size:
        return (math.nan,) * 3
    return float(np.sqrt(np.mean(v**2))), float(np.percentile(v, 99)), float(v.max())


def map_figures(scene: Scene, map_x: np.ndarray, map_y: np.ndarray) -> dict[str, float]:
    """Map error against the truth in panel px (camera-px error through the truth's inverse Jacobian).

    Keys: ``map_rms``, ``map_p99``, ``map_max``, ``map_coverage`` (finite fraction) inside the dot
    grid; ``strip_rms``, ``strip_max`` in the border strip beyond the outer dots.
    """
    a, b, c, d = scene.jac
    dx = map_x.astype(np.float64) - scene.truth_x
    dy = map_y.astype(np.float64) - scene.truth_y
    det = a * d - b * c
    e = np.hypot((d * dx - b * dy) / det, (-c * dx + a * dy) / det)
    rms, p99, mx = _stats(e[scene.in_grid])
    s_rms, _, s_max = _stats(e[~scene.in_grid])
    return {"map_rms": rms, "map_p99": p99, "map_max": mx,
            "map_coverage": float(np.isfinite(e[scene.in_grid]).mean()),
            "strip_rms": s_rms, "strip_max": s_max}


def dn_figures(scene: Scene, rectified: np.ndarray) -> dict[str, float]:
    """The rectified later capture against the truth-resampled one, in DN, inside the dot grid.

    Keys: ``dn_rms``, ``dn_p99``, ``dn_max`` of the absolute difference; ``dn_gain`` =
    sum(rectified) / sum(reference) - 1 (a brightness error); ``dn_coverage`` (fraction of the grid
    where both are finite).
    """
    r = rectified[scene.in_grid].astype(np.float64)
    ref = scene.reference[scene.in_grid]
    ok = np.isfinite(r) & np.isfinite(ref)
    rms, p99, mx = _stats(np.abs(r[ok] - ref[ok]))
    gain = float(r[ok].sum() / ref[ok].sum() - 1) if ok.any() else math.nan
    return {"dn_rms": rms, "dn_p99": p99, "dn_max": mx, "dn_gain": gain,
            "dn_coverage": float(ok.mean())}


def figures(scene: Scene, variant: str) -> dict[str, float]:
    """Calibrate ``scene.dots`` with ``variant``, then every figure (``dots``: dots found and used)."""
    from panelrectify import Calibration

    method, centroid = VARIANTS[variant]
    calib = Calibration.from_capture(scene.dots, scene.spec, method=method, centroid=centroid)
    d = calib.dense_map()
    out = {"dots": int(calib.report["n_found"])}
    out.update(map_figures(scene, d.map_x, d.map_y))
    out.update(dn_figures(scene, calib.rectify(scene.later)))
    return out


# ---------------------------------------------------------------------------------- the check
def load_expected(path: Path = EXPECTED_PATH) -> dict[str, Any]:
    """The stored figures: ``{"tolerance": {...}, "small"|"full": {lens: {variant: {stat: value}}}}``."""
    return json.loads(Path(path).read_text())


def check(got: dict[str, float], want: dict[str, float], tol: dict[str, Any]) -> list[str]:
    """Each figure of ``got`` that is worse than ``want`` allows, as one line; empty if none.

    Errors (RMS, p99, max) may grow to ``tol["factor"][stat]`` times the stored figure; the
    brightness error |dn_gain| to ``max(2 |stored|, tol["gain_floor"])``; coverage may drop by
    ``tol["coverage_drop"]``; the dots found may not drop at all.
    """
    bad = []
    for stat, limit_factor in tol["factor"].items():
        g, w = got[stat], want[stat]
        if not g <= limit_factor * w:  # NaN fails too
            bad.append(f"{stat} {g:.4g} > {limit_factor:g} x {w:.4g} (stored)")
    gmax = max(2 * abs(want["dn_gain"]), tol["gain_floor"])
    if not abs(got["dn_gain"]) <= gmax:
        bad.append(f"dn_gain {got['dn_gain']:+.3g}: |gain| > {gmax:.3g} (stored {want['dn_gain']:+.3g})")
    for stat in ("map_coverage", "dn_coverage"):
        if not got[stat] >= want[stat] - tol["coverage_drop"]:
            bad.append(f"{stat} {got[stat]:.5f} < {want[stat]:.5f} - {tol['coverage_drop']:g}")
    if got["dots"] < want["dots"]:
        bad.append(f"dots {got['dots']} < {want['dots']} (stored)")
    return bad


def _round(x: float) -> float:
    """``x`` to 4 significant digits (the stored figures stay readable; bounds move by < 0.05 %)."""
    return float(f"{x:.4g}") if isinstance(x, float) and math.isfinite(x) else x


def _dumps(stored: dict[str, Any]) -> str:
    """JSON with one line per lens and variant (diffs of a refresh stay readable)."""
    parts = [f'"tolerance": {json.dumps(stored["tolerance"])}']
    for size in (k for k in stored if k != "tolerance"):
        lenses = []
        for lens, rows in stored[size].items():
            body = ",\n".join(f'   "{v}": {json.dumps(f)}' for v, f in rows.items())
            lenses.append(f'  "{lens}": {{\n{body}\n  }}')
        parts.append(f'"{size}": {{\n' + ",\n".join(lenses) + "\n }")
    return "{\n " + ",\n ".join(parts) + "\n}\n"


def run(size: str, lenses: tuple[str, ...]) -> dict[str, dict[str, dict[str, float]]]:
    """Every figure of every lens and variant at ``size``."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for lens in lenses:
        t = time.perf_counter()
        scene = make_scene(lens, size)
        out[lens] = {v: figures(scene, v) for v in VARIANTS}
        print(f"({lens}: {time.perf_counter() - t:.1f} s)", file=sys.stderr, flush=True)
        del scene
    return out


def format_tables(res: dict[str, dict[str, dict[str, float]]], expected: dict[str, Any] | None) -> str:
    """The published table (Markdown), each figure with the stored one beside it where it differs."""
    lines = ["| lens | method | dots | map RMS | map p99 | map max | strip RMS | strip max | "
             "rectified DN RMS | DN p99 | DN max | gain |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for lens, rows in res.items():
        for v, f in rows.items():
            def cell(stat: str, fmt: str) -> str:
                s = format(f[stat], fmt)
                w = expected.get(lens, {}).get(v, {}).get(stat) if expected else None
                near = w is None or abs(f[stat] - w) <= 0.01 * abs(w) or format(w, fmt) == s
                return s if near else f"{s} (stored {format(w, fmt)})"
            lines.append(
                f"| {lens} | {v} | {f['dots']} | {cell('map_rms', '.4f')} | {cell('map_p99', '.4f')} | "
                f"{cell('map_max', '.4f')} | {cell('strip_rms', '.4f')} | {cell('strip_max', '.4f')} | "
                f"{cell('dn_rms', '.3f')} | {cell('dn_p99', '.3f')} | {cell('dn_max', '.2f')} | "
                f"{cell('dn_gain', '+.1e')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=tuple(SIZES), default="full")
    ap.add_argument("--lenses", default=",".join(LENSES))
    ap.add_argument("--update", action="store_true", help=f"rewrite the stored figures in {EXPECTED_PATH.name}")
    a = ap.parse_args(argv)
    lenses = tuple(x.strip() for x in a.lenses.split(",") if x.strip())
    stored = load_expected() if EXPECTED_PATH.exists() else {"tolerance": DEFAULT_TOLERANCE}
    res = run(a.size, lenses)
    scale, pitch = SIZES[a.size]
    print(f"## Accuracy against the simulator's truth ({a.size}: scale {scale:g}, dot pitch {pitch} "
          f"panel px, seeds {DOT_SEED}/{LATER_SEED}): map error in panel px, rectified later capture in DN\n")
    print(format_tables(res, stored.get(a.size)))
    print()
    if a.update:
        stored.setdefault(a.size, {}).update(
            {lens: {v: {k: _round(x) for k, x in f.items()} for v, f in rows.items()}
             for lens, rows in res.items()})
        EXPECTED_PATH.write_text(_dumps(stored))
        print(f"\nstored figures of size {a.size!r} rewritten in {EXPECTED_PATH}")
        return 0
    for lens, rows in res.items():  # the issue-5 targets of the smooth map, for the record
        rms_t, max_t = ISSUE5_TARGETS[lens]
        f = rows["smooth"]
        met = f["map_rms"] <= rms_t and f["map_max"] <= max_t and f["strip_rms"] <= 0.05
        print(f"{lens}: smooth against issue 5's targets (RMS {rms_t}, max {max_t}, strip RMS 0.05): "
              f"{'met' if met else 'NOT MET'}")
    bad = [f"{lens} {v}: {line}" for lens, rows in res.items() for v, f in rows.items()
           for line in check(f, stored[a.size][lens][v], stored["tolerance"])]
    if bad:
        bar = "!" * 78
        print(f"\n{bar}\n!! ACCURACY REGRESSION against bench/expected.json ({len(bad)} figure(s))\n"
              + "\n".join(f"!!   {b}" for b in bad) + f"\n{bar}")
    else:
        print(f"\nevery figure within its tolerance of bench/expected.json ({a.size})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
