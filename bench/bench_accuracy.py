"""Map accuracy against the simulator's truth, per lens and method (full size by default).

For each lens preset one capture of the 96x54 dot pattern is simulated (seeded), calibrated by
each method, and its dense map compared with the exact truth map at every panel pixel, converted to
panel px: inside the dot grid (the rectangle of the outer dot centres) and in the border strip
beyond it to the panel edge. Targets (issues 3 and 5) are printed beside the figures.

Usage: ``.venv/bin/python bench/bench_accuracy.py [--scale S] [--seeds N] [--lenses paper,barrel,...]``
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from panelrectify import DotGridSpec, render_pattern
from panelrectify.calibration import Calibration
from panelrectify.evaluate import _grid_region, truth_error_panel_px
from panelrectify.simulate import preset_rig, simulate_capture

METHODS = (("guided", "threshold"), ("guided", "weighted"), ("parametric", "weighted"), ("smooth", "weighted"))
# issue 5: smooth targets (RMS, max) inside the grid; border strip RMS <= 0.05
TARGETS = {"paper": (0.004, 0.02), "barrel": (0.008, 0.04), "mustache": (0.008, 0.04), "fisheye": (0.008, 0.04)}


def bench_accuracy(lenses: list[str], *, scale: float = 1.0, seeds: int = 1) -> list[dict]:
    rows = []
    for lens in lenses:
        rig = preset_rig(lens, scale=scale)
        h, w = rig.panel_shape
        spec = DotGridSpec.for_panel(width=w, height=h, pitch=max(10, int(round(40 * scale))), dot=3)
        tx, ty = rig.truth_map()
        ys, xs = _grid_region(spec, (h, w))
        inside = np.zeros((h, w), bool)
        inside[ys, xs] = True
        acc: dict[tuple[str, str], list] = {m: [] for m in METHODS}
        for seed in range(seeds):
            cap = simulate_capture(render_pattern(spec), rig, seed=seed)
            for method, centroid in METHODS:
                t = time.perf_counter()
                c = Calibration.from_capture(cap.image, spec, method=method, centroid=centroid)
                d = c.dense_map()
                dt = time.perf_counter() - t
                e = truth_error_panel_px(d.map_x, d.map_y, tx, ty)
                acc[(method, centroid)].append((e[inside], e[~inside], c.report["n_found"], dt))
        for (method, centroid), runs in acc.items():
            gi = np.concatenate([r[0] for r in runs])
            bo = np.concatenate([r[1] for r in runs])
            rows.append({
                "lens": lens, "method": method, "centroid": centroid,
                "dots": f"{min(r[2] for r in runs)}/{spec.n_dots}",
                "grid_rms": float(np.sqrt(np.nanmean(gi**2))), "grid_p99": float(np.nanpercentile(gi, 99)),
                "grid_max": float(np.nanmax(gi)), "grid_coverage": float(np.isfinite(gi).mean()),
                "strip_rms": float(np.sqrt(np.nanmean(bo**2))), "strip_max": float(np.nanmax(bo)),
                "strip_coverage": float(np.isfinite(bo).mean()),
                "calibrate_s": float(np.median([r[3] for r in runs])),
            })
    return rows


def format_rows(rows: list[dict], seeds: int) -> str:
    out = [f"Map error vs truth, panel px ({seeds} seed(s) pooled); smooth targets: paper RMS 0.004 / max 0.02, "
           "other lenses 0.008 / 0.04, border strip RMS 0.05", "",
           "| lens | method | centroid | dots | grid RMS | grid p99 | grid max | strip RMS | strip max | coverage grid/strip | target met |",
           "|---|---|---|---|---:|---:|---:|---:|---:|---|---|"]
    for r in rows:
        met = ""
        if r["method"] == "smooth":
            tr, tm = TARGETS.get(r["lens"], (np.nan, np.nan))
            met = "yes" if r["grid_rms"] <= tr and r["grid_max"] <= tm and r["strip_rms"] <= 0.05 else "NO"
        out.append(f"| {r['lens']} | {r['method']} | {r['centroid']} | {r['dots']} | {r['grid_rms']:.4f} | "
                   f"{r['grid_p99']:.4f} | {r['grid_max']:.4f} | {r['strip_rms']:.4f} | {r['strip_max']:.4f} | "
                   f"{100 * r['grid_coverage']:.1f}% / {100 * r['strip_coverage']:.1f}% | {met} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--lenses", default="paper,barrel,mustache,fisheye")
    a = ap.parse_args(argv)
    rows = bench_accuracy(a.lenses.split(","), scale=a.scale, seeds=a.seeds)
    print(format_rows(rows, a.seeds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
