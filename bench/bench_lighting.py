"""Issue 15's targets: dot centres under uneven light and field-dependent blur, against the truth.

Scenes (one lens, seeded, dot pattern 3x3 panel px, pitch 40 at full size / 20 at scale 0.25):
``base`` (the simulator's defaults), ``lit`` (a glare band plus a backlight step, fixed lines
through the grid), ``coma`` (``ComaPSF(split=1.5)``: core and tail 1.5 camera px apart at the
corners), ``wide`` (symmetric blur sigma 1.8 px) and ``shadow`` (dark dots on a bright panel, a
shadow edge across it). Each is calibrated (``method="smooth"``) with each centre estimator asked
for; the dense map is compared with the truth at every panel pixel inside the dot grid (panel px,
as ``bench_accuracy.py``), and the measured dot centres with the truth (camera px).

Usage: ``.venv/bin/python bench/bench_lighting.py [--size small|full] [--lens paper]
[--centroids weighted,epsf] [--scenes base,lit,coma,wide,shadow]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_accuracy import SIZES, Scene, _stats, map_figures  # noqa: E402

SCENES = ("base", "lit", "coma", "wide", "shadow")


def scene_capture(name: str, lens: str, size: str):
    """``(SimCapture, spec)`` of scene ``name``."""
    from panelrectify import DotGridSpec
    from panelrectify.simulate import (BacklightStep, ComaPSF, GlareBand, Lighting, Photometry,
                                       Shadow, preset_rig, render_dot_capture)

    scale, pitch = SIZES[size]
    rig = preset_rig(lens, scale=scale)
    h, w = rig.panel_shape
    kw = {}
    polarity = "bright"
    if name == "lit":
        kw["lighting"] = Lighting(glare=GlareBand(level=0.25, angle_deg=35.0, offset=0.1),
                                  backlight=BacklightStep(depth=0.35, angle_deg=100.0, offset=-0.15))
    elif name == "coma":
        kw["psf"] = ComaPSF(split=1.5)
    elif name == "wide":
        kw["photometry"] = Photometry(blur_sigma=1.8)
    elif name == "shadow":
        polarity = "dark"
        kw["lighting"] = Lighting(shadow=Shadow(angle_deg=80.0, offset=0.2))
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=pitch, dot=3, polarity=polarity)
    return render_dot_capture(spec, rig, seed=0, **kw), spec


def truth_scene(cap, spec, lens: str, size: str) -> Scene:
    tx, ty = cap.rig.truth_map()
    h, w = cap.rig.panel_shape
    jac = (np.gradient(tx, axis=1), np.gradient(tx, axis=0), np.gradient(ty, axis=1),
           np.gradient(ty, axis=0))
    x0, y0, x1, y1 = spec.grid_bounds()
    in_grid = np.zeros((h, w), bool)
    in_grid[math.ceil(y0): math.floor(y1) + 1, math.ceil(x0): math.floor(x1) + 1] = True
    return Scene(lens, size, spec, cap.image, cap.image, tx, ty, jac, in_grid, None)


def run_one(cap, spec, scene: Scene, centroid: str) -> dict[str, float]:
    from panelrectify import Calibration

    t = time.perf_counter()
    calib = Calibration.from_capture(cap.image, spec, method="smooth", centroid=centroid)
    dt = time.perf_counter() - t
    d = calib.dense_map()
    f = map_figures(scene, d.map_x, d.map_y)
    truth = cap.dot_truth()
    det = calib.camera_xy.reshape(-1, 2)
    err = np.hypot(*(det - truth).T)
    ordinary = ~spec.fiducial_mask().ravel()
    drms, _, dmax = _stats(err[ordinary])
    f.update(dots=int(np.isfinite(det[:, 0]).sum()), dot_rms=drms, dot_max=dmax, seconds=dt)
    return f


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=tuple(SIZES), default="small")
    ap.add_argument("--lens", default="paper")
    ap.add_argument("--centroids", default="weighted,epsf")
    ap.add_argument("--scenes", default=",".join(SCENES))
    a = ap.parse_args(argv)
    cents = [c for c in a.centroids.split(",") if c]
    scenes = [s for s in a.scenes.split(",") if s]
    res: dict[str, dict[str, dict[str, float]]] = {}
    print(f"## bench_lighting: lens {a.lens}, size {a.size}, load {os.getloadavg()[0]:.1f}\n")
    print("| scene | centroid | dots | coverage | map RMS | map p99 | map max | dot RMS (cam px) | dot max | calib s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for s in scenes:
        cap, spec = scene_capture(s, a.lens, a.size)
        scene = truth_scene(cap, spec, a.lens, a.size)
        for c in cents:
            try:
                f = run_one(cap, spec, scene, c)
            except Exception as exc:  # noqa: BLE001 - a bench row says what failed
                print(f"| {s} | {c} | failed: {type(exc).__name__}: {exc} |")
                continue
            res.setdefault(s, {})[c] = f
            print(f"| {s} | {c} | {f['dots']} | {100 * f['map_coverage']:.2f} % | {f['map_rms']:.5f} | "
                  f"{f['map_p99']:.5f} | {f['map_max']:.5f} | {f['dot_rms']:.4f} | {f['dot_max']:.4f} | "
                  f"{f['seconds']:.1f} |", flush=True)
    print("\n### Targets of issue 15\n")
    for c in cents:
        base = res.get("base", {}).get(c)
        if base is None:
            continue
        lines = []
        lit = res.get("lit", {}).get(c)
        if lit:
            ok = lit["map_coverage"] >= 0.995 and lit["map_rms"] <= 1.2 * base["map_rms"] and lit["map_max"] <= 0.5
            lines.append(f"lit: coverage {100 * lit['map_coverage']:.2f} % (>= 99.5), RMS "
                         f"{lit['map_rms'] / base['map_rms']:.2f}x base (<= 1.2), max {lit['map_max']:.4f} px "
                         f"(<= 0.5): {'met' if ok else 'MISSED'}")
        coma = res.get("coma", {}).get(c)
        if coma:
            ok = coma["map_rms"] <= 1.5 * base["map_rms"]
            lines.append(f"coma: RMS {coma['map_rms'] / base['map_rms']:.2f}x the symmetric PSF (<= 1.5): "
                         f"{'met' if ok else 'MISSED'}")
        for line in lines:
            print(f"- {c}: {line}")
    wide = res.get("wide", {})
    if "weighted" in wide:
        for c, f in wide.items():
            print(f"- wide blur, {c}: map RMS {f['map_rms']:.5f} ({f['map_rms'] / wide['weighted']['map_rms']:.2f}x weighted)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
