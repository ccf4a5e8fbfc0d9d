"""Accuracy and speed of the dot-grid map models at full size, against the simulator's truth.

Run ``.venv/bin/python bench/bench_mapping.py [--lenses paper,barrel,...] [--step 5] [--seeds 1]``.
Prints, per lens and model, the map error in panel px (RMS and max inside the dot grid, RMS and
max in the border strip) for exact dots and for dots with 0.02 camera px Gaussian noise, and the
fit and ``dense_map`` wall times (median of ``--repeat`` runs, same process).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from panelrectify.mapping import CellBilinearMap, ParametricMap, SmoothMap
from panelrectify.pattern import DotGridSpec

MODELS = {"CellBilinearMap": CellBilinearMap, "ParametricMap": ParametricMap,
          "SmoothMap": SmoothMap}


def _points(spec: DotGridSpec, step: int) -> tuple[np.ndarray, np.ndarray]:
    h, w = spec.panel_shape
    X, Y = np.meshgrid(np.arange(0, w, step, dtype=float), np.arange(0, h, step, dtype=float))
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    x0, y0, x1, y1 = spec.grid_bounds()
    inside = (P[:, 0] >= x0) & (P[:, 0] <= x1) & (P[:, 1] >= y0) & (P[:, 1] <= y1)
    return P, inside


def main(argv: list[str] | None = None) -> int:
    from panelrectify.simulate import preset_rig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lenses", default="paper,barrel,mustache,fisheye")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--step", type=int, default=5, help="evaluate every STEP-th panel pixel")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    spec = DotGridSpec.for_panel(width=3840, height=2160, pitch=40, dot=3)
    P, inside = _points(spec, args.step)
    print(f"panel 3840x2160, {spec.cols}x{spec.rows} dots, pitch 40; errors in panel px at every "
          f"{args.step}th pixel ({inside.sum()} inside the grid, {(~inside).sum()} in the strip)")
    print(f"{'lens':9s} {'noise':>5s} {'model':16s} {'grid RMS':>9s} {'grid max':>9s} "
          f"{'strip RMS':>9s} {'strip max':>9s}  notes")
    for lens in args.lenses.split(","):
        rig = preset_rig(lens)
        truth = rig(P)
        mag = np.sqrt(np.abs(np.linalg.det(rig.jacobian(P))))
        exact = rig(spec.dot_centers())
        for noise in (0.0, args.noise):
            for name in args.models.split(","):
                res = []
                for seed in range(1, args.seeds + 1 if noise else 2):
                    rng = np.random.default_rng(seed)
                    cam = (exact + rng.normal(0.0, noise, exact.shape)).reshape(
                        spec.rows, spec.cols, 2)
                    m = MODELS[name].from_estimate(spec, cam)
                    e = np.sqrt(((m(P) - truth) ** 2).sum(axis=1)) / mag
                    res.append((np.sqrt(np.mean(e[inside] ** 2)), e[inside].max(),
                                np.sqrt(np.mean(e[~inside] ** 2)), e[~inside].max()))
                r = np.array(res)
                note = ""
                if name == "SmoothMap":
                    note = f"order {m.order}, lambda {m.lam:.3g}, lens {m.lens.radial}"
                if len(r) > 1:
                    note += f" (mean of {len(r)} seeds; max column is the worst seed)"
                    row = (r[:, 0].mean(), r[:, 1].max(), r[:, 2].mean(), r[:, 3].max())
                else:
                    row = tuple(r[0])
                print(f"{lens:9s} {noise:5.2f} {name:16s} {row[0]:9.4f} {row[1]:9.4f} "
                      f"{row[2]:9.4f} {row[3]:9.4f}  {note}", flush=True)
    print("\ntimings at full size (median of %d, this process)" % args.repeat)
    rig = preset_rig("mustache")
    exact = rig(spec.dot_centers())
    cam = (exact + np.random.default_rng(1).normal(0, args.noise, exact.shape)).reshape(
        spec.rows, spec.cols, 2)
    for name in args.models.split(","):
        M = MODELS[name]
        m = M.from_estimate(spec, cam)
        m.dense_map(spec.panel_shape)  # warm-up (numba cache load)
        tf, td = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            m = M.from_estimate(spec, cam)
            t1 = time.perf_counter()
            m.dense_map(spec.panel_shape)
            t2 = time.perf_counter()
            tf.append(t1 - t0)
            td.append(t2 - t1)
        print(f"  {name:16s} fit {np.median(tf):6.3f} s   dense_map(2160, 3840) float32 "
              f"{np.median(td):6.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
