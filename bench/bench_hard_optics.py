"""Hard optics with the default options: the centre estimator chosen from the data, per lens.

For each scene (``bench_lighting.py``'s scenes on one lens) the capture is calibrated with the
defaults (``Calibration.from_capture(image, spec)``: smooth map, ``centroid="auto"``), and the
dense map compared with the truth inside the dot grid (panel px, as ``bench_accuracy.py``). The
table says which estimator ``auto`` chose, the asymmetry it measured (RMS over 4 x 6 blocks of
the weighted centres' offsets from the dots' light centres, camera px, and in standard errors),
and the coma scene's map error over the symmetric twin's (``base``: the same rig and seed with
the symmetric default blur). A second table: the clipped dots (the ``saturate`` scene's glare
band) and how many were measured on their unclipped wings (with the map weight the calibration
gave them), the dots still missing and filled by the model, the coverage of the grid without the
fill and with it, and the map error and σ inside the cells that clipped or filled dots touch. ``--process`` also times ``panelrectify calibrate`` as a whole
process (the command line a user runs, default options) on the base and coma captures, ``--repeat``
times each, interleaved.

``--seeds 0,1,2`` repeats the scenes with other noise draws (``base``, ``coma``, ``wide`` and
``saturate``; the coma ratio is judged per seed).

Usage: ``nice .venv/bin/python bench/bench_hard_optics.py [--size small|full] [--lens paper]
[--scenes base,coma,wide,lit,saturate] [--seeds 0] [--process] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_lighting import SIZES, scene_capture, truth_scene  # noqa: E402
from bench_accuracy import map_figures  # noqa: E402

#: the issue's targets for the coma lens against its symmetric twin (default options)
COMA_RATIO, COMA_MAX = 1.5, 0.005


def capture(name: str, lens: str, size: str, seed: int = 0):
    """``(SimCapture, spec)``: ``bench_lighting.py``'s scenes, and ``saturate`` (the simulator's
    ``LIGHTING_PRESETS["saturating-glare"]``: a glare band that clips the dots along it); seeds
    other than 0 for ``base``, ``coma``, ``wide`` and ``saturate`` (the same lens and optics, another
    noise draw)."""
    from panelrectify import DotGridSpec
    from panelrectify.simulate import (LIGHTING_PRESETS, ComaPSF, Photometry, preset_rig,
                                       render_dot_capture)

    if name != "saturate" and seed == 0:
        return scene_capture(name, lens, size)
    kw = {"saturate": {"lighting": LIGHTING_PRESETS["saturating-glare"]}, "base": {},
          "coma": {"psf": ComaPSF(split=1.5)}, "wide": {"photometry": Photometry(blur_sigma=1.8)}}
    if name not in kw:
        raise SystemExit(f"scene {name!r} has seed 0 only; other seeds: {', '.join(kw)}")
    scale, pitch = SIZES[size]
    rig = preset_rig(lens, scale=scale)
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=pitch, dot=3)
    return render_dot_capture(spec, rig, seed=seed, **kw[name]), spec


def fill_figures(calib, scene) -> dict:
    """The filled dots: how many, the coverage without them (fill limit 0), and inside the cells
    with a filled corner the map error (Euclidean RMS, max) and σ over the real error per axis."""
    from panelrectify.mapping import SmoothMap
    from panelrectify.mapping import grid as _grid

    m, spec = calib.model, calib.spec
    fil = m.filled()
    sat = calib.report["detection_stats"].get("saturated") or {}
    clip = np.zeros_like(fil)
    if sat.get("index"):
        ij = np.asarray(sat["index"])
        clip[ij[:, 1], ij[:, 0]] = True
    hole = SmoothMap.from_arrays(m.to_arrays(), {**m.params(), "fill_limit": 0.0}, spec)
    mx, my, valid = hole.dense_map(spec.panel_shape)
    out = {"filled": int(fil.sum()), "missing": int((~m.measured).sum()),
           "coverage_unfilled": map_figures(scene, np.where(valid, mx, np.nan),
                                            np.where(valid, my, np.nan))["map_coverage"]}
    out.update(clipped=int(sat.get("clipped", 0)), rescued=int(sat.get("rescued", 0)),
               weight=float(sat.get("weight", float("nan"))))
    touched = fil | clip
    cell = touched[:-1, :-1] | touched[:-1, 1:] | touched[1:, :-1] | touched[1:, 1:]
    d = calib.dense_map(with_uncertainty=True)
    pix = _grid.pixel_valid(spec, cell, spec.panel_shape) & scene.in_grid & d.valid
    if pix.any():
        a, b, c, dd = scene.jac
        dx, dy = d.map_x - scene.truth_x, d.map_y - scene.truth_y
        det = a * dd - b * c
        ex, ey = (dd * dx - b * dy) / det, (-c * dx + a * dy) / det
        e2 = (ex**2 + ey**2)[pix]
        out.update(fill_rms=float(np.sqrt(e2.mean())), fill_max=float(np.sqrt(e2.max())),
                   fill_sigma_ratio=float(np.sqrt(np.mean(d.uncertainty[pix] ** 2))
                                          / np.sqrt(0.5 * e2.mean())))
    return out


def run_scene(name: str, lens: str, size: str, seed: int = 0) -> tuple[dict, object, object]:
    from panelrectify import Calibration

    cap, spec = capture(name, lens, size, seed)
    scene = truth_scene(cap, spec, lens, size)
    t = time.perf_counter()
    calib = Calibration.from_capture(cap.image, spec)
    dt = time.perf_counter() - t
    d = calib.dense_map()
    f = map_figures(scene, d.map_x, d.map_y)
    f["seconds"] = dt
    f["choice"] = calib.report.get("centroid_choice", {})
    f["centroid"] = calib.report["centroid"]
    f.update(fill_figures(calib, scene))
    return f, cap, spec


def time_process(images: dict[str, np.ndarray], spec, repeat: int) -> dict[str, list[float]]:
    """Wall time of ``panelrectify calibrate CAPTURE --pattern P -o calib.npz`` per image."""
    from panelrectify.io import write_image

    exe = Path(sys.executable).with_name("panelrectify")
    out: dict[str, list[float]] = {k: [] for k in images}
    with tempfile.TemporaryDirectory() as tmp:
        pat = Path(tmp) / "pattern.json"
        spec.save(pat)
        for k, img in images.items():
            write_image(Path(tmp) / f"{k}.tiff", img)
        for _ in range(repeat):
            for k in images:
                t = time.perf_counter()
                subprocess.run([str(exe), "calibrate", str(Path(tmp) / f"{k}.tiff"), "--pattern",
                                str(pat), "-o", str(Path(tmp) / f"{k}.npz")], check=True,
                               stdout=subprocess.DEVNULL)
                out[k].append(time.perf_counter() - t)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=("small", "full"), default="small")
    ap.add_argument("--lens", default="paper")
    ap.add_argument("--scenes", default="base,coma,wide,lit,saturate")
    ap.add_argument("--seeds", default="0", help="comma-separated capture seeds (default 0)")
    ap.add_argument("--process", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    scenes = [s for s in a.scenes.split(",") if s]
    seeds = [int(x) for x in a.seeds.split(",") if x]
    print(f"## Default options on lens {a.lens}, size {a.size} (load {os.getloadavg()[0]:.1f})\n")
    print("| seed | scene | chosen | asymmetry RMS (cam px) | in SE | map RMS | map p99 | map max | "
          "coverage | calibrate s (in process) |")
    print("|---:|---|---|---:|---:|---:|---:|---:|---:|---:|")
    res, caps = {}, {}
    for seed in seeds:
        for s in scenes:
            f, cap, spec = run_scene(s, a.lens, a.size, seed)
            res[seed, s] = f
            if seed == seeds[0]:
                caps[s] = (cap, spec)
            ch = f["choice"]
            print(f"| {seed} | {s} | {f['centroid']} | {ch.get('rms_px', float('nan')):.4f} | "
                  f"{ch.get('rms_px', float('nan')) / ch.get('se_rms_px', float('nan')):.1f} | "
                  f"{f['map_rms']:.5f} | {f['map_p99']:.5f} | {f['map_max']:.5f} | "
                  f"{100 * f['map_coverage']:.2f} % | {f['seconds']:.2f} |", flush=True)
    print("\n| seed | scene | clipped dots | measured on their wings (map weight) | missing | "
          "filled by the model | coverage unfilled → filled | clipped or filled region: map RMS "
          "/ max | σ / real error there |\n|---:|---|---:|---:|---:|---:|---|---|---:|")
    for (seed, s), f in res.items():
        fr = (f"{f['fill_rms']:.5f} / {f['fill_max']:.5f} | {f['fill_sigma_ratio']:.2f}"
              if "fill_rms" in f else "– | –")
        print(f"| {seed} | {s} | {f['clipped']} | {f['rescued']} ({f['weight']:.2f}) | "
              f"{f['missing']} | {f['filled']} | {100 * f['coverage_unfilled']:.2f} % → "
              f"{100 * f['map_coverage']:.2f} % | {fr} |")
    for seed in seeds:
        if (seed, "base") in res and (seed, "coma") in res:
            base, coma = res[seed, "base"], res[seed, "coma"]
            r = coma["map_rms"] / base["map_rms"]
            ok = r <= COMA_RATIO and coma["map_max"] <= COMA_MAX
            print(f"seed {seed}: coma against its symmetric twin: RMS {r:.2f}x (<= {COMA_RATIO}), "
                  f"max {coma['map_max']:.4f} px (<= {COMA_MAX}): {'met' if ok else 'NOT MET'}")
    if a.process:
        want = [s for s in ("base", "coma") if s in caps]
        t = time_process({s: caps[s][0].image for s in want}, caps[want[0]][1], a.repeat)
        print("\n| capture | estimator chosen | `panelrectify calibrate` as a process, s "
              "(min / median / max) |\n|---|---|---|")
        for s, v in t.items():
            print(f"| {s} | {res[seeds[0], s]['centroid']} | {min(v):.2f} / "
                  f"{float(np.median(v)):.2f} / {max(v):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
