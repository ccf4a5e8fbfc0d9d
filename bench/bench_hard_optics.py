"""Hard optics with the default options: the centre estimator chosen from the data, per lens.

For each scene (``bench_lighting.py``'s scenes on one lens) the capture is calibrated with the
defaults (``Calibration.from_capture(image, spec)``: smooth map, ``centroid="auto"``), and the
dense map compared with the truth inside the dot grid (panel px, as ``bench_accuracy.py``). The
table says which estimator ``auto`` chose, the asymmetry it measured (RMS over 4 x 6 blocks of
the weighted centres' offsets from the dots' light centres, camera px, and in standard errors),
and the coma scene's map error over the symmetric twin's (``base``: the same rig and seed with
the symmetric default blur). ``--process`` also times ``panelrectify calibrate`` as a whole
process (the command line a user runs, default options) on the base and coma captures, ``--repeat``
times each, interleaved.

Usage: ``nice .venv/bin/python bench/bench_hard_optics.py [--size small|full] [--lens paper]
[--scenes base,coma,wide,lit] [--process] [--repeat 3]``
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
from bench_lighting import scene_capture, truth_scene  # noqa: E402
from bench_accuracy import map_figures  # noqa: E402

#: the issue's targets for the coma lens against its symmetric twin (default options)
COMA_RATIO, COMA_MAX = 1.5, 0.005


def run_scene(name: str, lens: str, size: str) -> tuple[dict, object, object]:
    from panelrectify import Calibration

    cap, spec = scene_capture(name, lens, size)
    scene = truth_scene(cap, spec, lens, size)
    t = time.perf_counter()
    calib = Calibration.from_capture(cap.image, spec)
    dt = time.perf_counter() - t
    d = calib.dense_map()
    f = map_figures(scene, d.map_x, d.map_y)
    f["seconds"] = dt
    f["choice"] = calib.report.get("centroid_choice", {})
    f["centroid"] = calib.report["centroid"]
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
    ap.add_argument("--scenes", default="base,coma,wide,lit")
    ap.add_argument("--process", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    scenes = [s for s in a.scenes.split(",") if s]
    print(f"## Default options on lens {a.lens}, size {a.size} (load {os.getloadavg()[0]:.1f})\n")
    print("| scene | chosen | asymmetry RMS (cam px) | in SE | map RMS | map p99 | map max | "
          "coverage | calibrate s (in process) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    res, caps = {}, {}
    for s in scenes:
        f, cap, spec = run_scene(s, a.lens, a.size)
        res[s], caps[s] = f, (cap, spec)
        ch = f["choice"]
        print(f"| {s} | {f['centroid']} | {ch.get('rms_px', float('nan')):.4f} | "
              f"{ch.get('rms_px', float('nan')) / ch.get('se_rms_px', float('nan')):.1f} | "
              f"{f['map_rms']:.5f} | {f['map_p99']:.5f} | {f['map_max']:.5f} | "
              f"{100 * f['map_coverage']:.2f} % | {f['seconds']:.2f} |", flush=True)
    if "base" in res and "coma" in res:
        r = res["coma"]["map_rms"] / res["base"]["map_rms"]
        ok = r <= COMA_RATIO and res["coma"]["map_max"] <= COMA_MAX
        print(f"\ncoma against its symmetric twin: RMS {r:.2f}x (<= {COMA_RATIO}), max "
              f"{res['coma']['map_max']:.4f} px (<= {COMA_MAX}): {'met' if ok else 'NOT MET'}")
    if a.process:
        want = [s for s in ("base", "coma") if s in caps]
        t = time_process({s: caps[s][0].image for s in want}, caps[want[0]][1], a.repeat)
        print("\n| capture | estimator chosen | `panelrectify calibrate` as a process, s "
              "(min / median / max) |\n|---|---|---|")
        for s, v in t.items():
            print(f"| {s} | {res[s]['centroid']} | {min(v):.2f} / {float(np.median(v)):.2f} / "
                  f"{max(v):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
