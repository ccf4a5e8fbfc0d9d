"""`make bench`: the calibration report's build time and size at full size (issue 14: <= 5 s, <= 10 MB).

A full-size capture (4896x2752 uint16, 3840x2160 panel, 96x54 dots) with production dirt
(missing, saturated and dusty dots, hot pixels) is simulated and calibrated (smooth). Then:

1. in this process, interleaved: ``Calibration.from_capture`` on the capture (the reference: what
   the report describes) and ``write_report`` from a freshly loaded calibration file with the
   capture; median times, their ratio and the report's own per-step timings;
2. ``panelrectify report CALIB --capture CAPTURE -o report.html`` as a process (imports, reading
   the files and writing the report included), with and without ``OPENBLAS_NUM_THREADS=1``;
3. the file's size, and the size of the report without the capture.

Usage: ``.venv/bin/python bench/bench_report.py [--repeats N] [--lens barrel] [--keep DIR]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from panelrectify import DotGridSpec, render_pattern
from panelrectify.calibrate.calibration import Calibration
from panelrectify.io import read_image, write_image
from panelrectify.report import write_report
from panelrectify.simulate import Defects, preset_rig, simulate_capture

TARGET_S = 5.0
TARGET_MB = 10.0
DIRT = Defects(missing_dots=0.01, dust=8, hot_pixels=100, saturated_dots=5)


def _load() -> str:
    try:
        return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()) + f" on {os.cpu_count()} cores"
    except OSError:
        return "load average unknown"


def _prepare(folder: Path, lens: str) -> tuple[Path, Path, Calibration, object, DotGridSpec]:
    rig = preset_rig(lens)
    spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0])
    cap = simulate_capture(render_pattern(spec), rig, seed=1, spec=spec, defects=DIRT)
    calib = Calibration.from_capture(cap.image, spec)
    cpath, ipath = folder / "calib.npz", folder / "capture.tiff"
    calib.save(cpath)
    write_image(ipath, cap.image)
    return cpath, ipath, calib, cap.image, spec


def _process(cpath: Path, ipath: Path, out: Path, env: dict[str, str]) -> float:
    exe = Path(sys.executable).with_name("panelrectify")
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "panelrectify"]),
           "report", str(cpath), "--capture", str(ipath), "-o", str(out)]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lens", default="barrel")
    ap.add_argument("--keep", type=Path, default=None, help="keep the files (calib, capture, report) here")
    args = ap.parse_args(argv)
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench-report-"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"## Calibration report, full size ({args.lens} lens, dirt), {_load()}\n")
    cpath, ipath, calib, image, spec = _prepare(folder, args.lens)
    out = folder / "report.html"
    capture = read_image(ipath)
    write_report(out, Calibration.load(cpath), capture=capture)  # warm-up (imports, numba, fonts)
    t_cal, t_rep, steps, sizes = [], [], [], []
    for _ in range(args.repeats):
        t = time.perf_counter()
        Calibration.from_capture(image, spec)
        t_cal.append(time.perf_counter() - t)
        tm: dict[str, float] = {}
        t = time.perf_counter()
        sizes.append(write_report(out, Calibration.load(cpath), capture=capture, timings=tm))
        t_rep.append(time.perf_counter() - t)
        steps.append(tm)
    cal, rep = statistics.median(t_cal), statistics.median(t_rep)
    print("| what | median s | ratio to calibrate | target |")
    print("|---|---|---|---|")
    print(f"| calibrate (reference, same process) | {cal:.2f} | 1.00 | |")
    print(f"| write_report (load + build + write) | {rep:.2f} | {rep / cal:.2f} | <= {TARGET_S:.0f} s |")
    for k in steps[0]:
        print(f"| - {k} | {statistics.median(s[k] for s in steps):.2f} | | |")
    env = dict(os.environ)
    cold = [_process(cpath, ipath, out, env) for _ in range(args.repeats)]
    env1 = dict(env, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cold1 = [_process(cpath, ipath, out, env1) for _ in range(args.repeats)]
    print(f"| `panelrectify report` as a process | {statistics.median(cold):.2f} | "
          f"{statistics.median(cold) / cal:.2f} | <= {TARGET_S:.0f} s |")
    print(f"| the same with OPENBLAS_NUM_THREADS=1 | {statistics.median(cold1):.2f} | "
          f"{statistics.median(cold1) / cal:.2f} | |")
    n_bare = write_report(folder / "report-no-capture.html", Calibration.load(cpath))
    print(f"\nsize: {sizes[-1] / 1e6:.2f} MB with the capture, {n_bare / 1e6:.2f} MB without "
          f"(target <= {TARGET_MB:.0f} MB); {len(calib.report['rejected'])} rejected dots; {_load()}")
    print(f"files in {folder}" if args.keep else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
