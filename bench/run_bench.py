"""`make bench`: calibrate and rectify timings at full size, each beside a reference run in the same process.

Prints Markdown tables:
1. calibrate, per stage (detection, fit, dense map) and in all, per method, against the issue's
   budgets (calibrate ≤ 1.0 s, detection ≤ 0.2 s, dense map ≤ 0.3 s) and the paper's i5-6500 time;
2. rectify per frame (the compact map, the dense Remapper, the memory floor) as a ratio against
   `cv2.remap` with float32 maps of the same calibration, run in the same process
   (bench/bench_rectify.py has every lens and method);
3. the whole job (calibrate + rectify one image) against the paper's Table II.

Usage: ``.venv/bin/python bench/run_bench.py [--repeats N] [--lens paper|barrel|...]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from panelrectify import DotGridSpec, render_pattern  # noqa: E402
from panelrectify.calibration import Calibration  # noqa: E402
from panelrectify.evaluate import PAPER_TIMES_S  # noqa: E402


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def bench_calibrate(lens: str, repeats: int) -> list[dict]:
    from panelrectify.simulate import preset_rig, simulate_capture

    rig = preset_rig(lens)
    spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0])
    t = time.perf_counter()
    cap = simulate_capture(render_pattern(spec), rig, seed=0)
    t_sim = time.perf_counter() - t
    rows = [{"what": f"simulate one full-size capture ({lens})", "s": t_sim, "budget": 10.0}]
    for method in ("guided", "smooth", "local", "global"):
        Calibration.from_capture(cap.image, spec, method=method)  # warm-up (numba compile)
        det, fit, dense, total = [], [], [], []
        for _ in range(repeats):
            t = time.perf_counter()
            c = Calibration.from_capture(cap.image, spec, method=method)
            t_mid = time.perf_counter()
            c.dense_map()
            t_end = time.perf_counter()
            det.append(c.report["time_detect_s"])
            fit.append(c.report["time_fit_s"])
            dense.append(t_end - t_mid)
            total.append(t_end - t)
        rows += [
            {"what": f"{method}: detection", "s": statistics.median(det), "budget": 0.2},
            {"what": f"{method}: fit", "s": statistics.median(fit), "budget": None},
            {"what": f"{method}: dense map", "s": statistics.median(dense), "budget": 0.3},
            {"what": f"{method}: calibrate in all", "s": statistics.median(total), "budget": 1.0},
        ]
    return rows, cap, spec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--lens", default="paper")
    args = ap.parse_args(argv)
    print(f"# panelrectify benchmark ({os.cpu_count()} CPU cores, numpy {np.__version__})\n")

    rows, cap, spec = bench_calibrate(args.lens, args.repeats)
    print("## Calibrate (full size: 4896x2752 uint16 capture, 3840x2160 panel, 96x54 dots)\n")
    print("| stage | median s | budget s | ratio to budget | vs paper i5-6500 22.37 s |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        b = r["budget"]
        ratio = f"{r['s'] / b:.2f}" if b else ""
        paper = f"{22.37 / r['s']:.0f}x faster" if "in all" in r["what"] else ""
        print(f"| {r['what']} | {r['s']:.3f} | {b if b else ''} | {ratio} | {paper} |")

    from bench_rectify import bench_rectify, format_table

    print("\n## Rectify one 4896x2752 uint16 frame to 3840x2160 (same process; every lens and "
          "method: bench/bench_rectify.py)\n")
    print(format_table(bench_rectify(max(10, args.repeats), (args.lens,), ("smooth",))))

    print("\n## Whole job: calibrate + rectify one image (paper's Table II)\n")
    calib = Calibration.from_capture(cap.image, spec, method="smooth")
    calib.rectify(cap.image)  # warm
    def job():
        c = Calibration.from_capture(cap.image, spec, method="smooth")
        c.rectify(cap.image)
    t_job = _median_time(job, args.repeats)
    print("| where | seconds | ratio (paper / this) |")
    print("|---|---:|---:|")
    print(f"| this CPU, method smooth | {t_job:.3f} | 1 |")
    for where, s in PAPER_TIMES_S.items():
        print(f"| {where} | {s:.2f} | {s / t_job:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
