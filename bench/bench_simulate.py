"""Benchmark of the simulator: render times and the centroid-vs-truth accuracy per preset.

Run ``.venv/bin/python bench/bench_simulate.py [--quick]``. Prints tables; times are the median of
``--repeat`` runs after one warm-up (numba kernels compiled/cached beforehand).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numba
import numpy as np

from panelrectify.pattern import DotGridSpec
from panelrectify.simulate import PRESETS, Photometry, preset_rig, render_dot_capture, simulate_capture


def _centroids(img: np.ndarray, pts: np.ndarray, r: int = 7, bg: float = 64.0) -> np.ndarray:
    out = np.empty((len(pts), 2))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    for k, (x, y) in enumerate(pts):
        ix, iy = int(round(x)), int(round(y))
        w = img[iy - r : iy + r + 1, ix - r : ix + r + 1].astype(np.float64) - bg
        s = w.sum()
        out[k] = ix + (w * xx).sum() / s, iy + (w * yy).sum() / s
    return out


def _time(fn, repeat: int) -> tuple[float, object]:
    res = fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        res = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="scale 0.25 only, no timings")
    a = ap.parse_args(argv)
    print(f"numba threads: {numba.get_num_threads()}")
    if not a.quick:
        rig = preset_rig("paper")
        spec = DotGridSpec.for_panel(width=3840, height=2160, pitch=40, dot=3)
        t_dots, cap = _time(lambda: render_dot_capture(spec, rig, seed=1), a.repeat)
        rng = np.random.default_rng(0)
        dense = rng.integers(1, 256, size=rig.panel_shape, dtype=np.uint8)
        t_dense, capd = _time(lambda: simulate_capture(dense, rig, seed=1), a.repeat)
        t_truth, _ = _time(rig.truth_map, a.repeat)
        print("\n| full size (4896x2752 camera, 3840x2160 panel), median of", a.repeat, "| s |")
        print("|---|---|")
        print(f"| dot pattern 96x54, pitch 40, dot 3 (m={cap.subsamples}) | {t_dots:.2f} |")
        print(f"| dense image, all pixels lit (m={capd.subsamples}) | {t_dense:.2f} |")
        print(f"| truth_map (8.3 M points) | {t_truth:.2f} |")

    print("\n| preset | corner displacement vs pinhole (px), TL TR BR BL | frame margin (px) |")
    print("|---|---|---|")
    for name in PRESETS:
        r = preset_rig(name)
        d = " ".join(f"{v:.1f}" for v in r.corner_displacement())
        print(f"| {name} | {d} | {r.frame_margin():.1f} |")

    configs = [(0.25, 0.0), (0.25, 0.55)] + ([] if a.quick else [(1.0, 0.0), (1.0, 0.55)])
    print("\n| preset | scale | vignetting | dots | max u16 (px) | RMS u16 | max float | RMS float |")
    print("|---|---|---|---|---|---|---|---|")
    for scale, vig in configs:
        for name in PRESETS:
            rig = preset_rig(name, scale=scale)
            h, w = rig.panel_shape
            spec = DotGridSpec.for_panel(width=w, height=h, pitch=40, dot=3)
            cap = render_dot_capture(spec, rig, noise=False, photometry=Photometry(vignetting=vig))
            t = cap.dot_truth()[~spec.fiducial_mask().ravel()]
            e = np.hypot(*(_centroids(cap.image, t) - t).T)
            ef = np.hypot(*(_centroids(cap.expected, t) - t).T)
            print(
                f"| {name} | {scale:g} | {vig:g} | {len(e)} | {e.max():.5f} | "
                f"{np.sqrt((e**2).mean()):.5f} | {ef.max():.5f} | {np.sqrt((ef**2).mean()):.5f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
