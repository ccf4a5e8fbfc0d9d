"""Does the predicted σ map bound the real map error? Lens × exposure against the simulator's truth.

For each lens preset and exposure, one capture of the dot pattern (seed 0) is calibrated with the
smooth method (``systematics="correct"``, the default) and, for comparison, without the
systematic terms (``"off"``: the σ map of before issue 16, dots uncorrected). Inside the dot grid
(the rectangle of the outer dot centres), on every ``--step``-th panel pixel:

- *real*: the map's error against the truth, panel px per axis (the camera-px error through the
  truth's inverse Jacobian), RMS over the pixels and both axes;
- *predicted*: RMS of the σ map (``map_uncertainty``, per axis, panel px);
- *ratio* = predicted / real; *blocks p10–p90*: the same ratio over 12 × 8 blocks of the grid.

Targets (issue 16): ratio in 0.7–1.4, blocks p10–p90 within 0.4–2.5. Where the noise dominates,
one capture's error field has few degrees of freedom per block (the lens fit's error is smooth
over the whole panel), so even a σ that is exactly right gives a block ratio of ``1 / sqrt(χ²_k /
k)`` with k ≈ 2–4: its p90 is ~2.2–3.1. ``--seeds N`` therefore also pools each block over N
captures (seeds 0..N-1: σ² and error² averaged before the ratio), which tests the σ map's shape.

Usage: ``nice .venv/bin/python bench/bench_uncertainty.py [--size full|small]
[--lenses ideal,paper,...,fisheye-edge] [--exposures bright,dim,vignetted]`` (``fisheye-edge``:
:data:`EXTRA_LENSES`, not in the default set).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import numpy as np

LENSES = ("ideal", "paper", "barrel", "mustache", "fisheye")
#: lenses beyond the presets: name -> (preset, rig overrides at full size; focal lengths scale
#: with the size). ``fisheye-edge``: an equidistant fisheye wider than ``fisheye-wide`` (f = 1800
#: px, 1.5 camera px per panel px at the centre, 0.55 at the panel's corners), where the dots at
#: the compressed edge are under 0.5 camera px across and not round
EXTRA_LENSES: dict[str, tuple[str, dict[str, float]]] = {
    "fisheye-edge": ("fisheye-wide", {"fx": 1800.0, "fy": 1800.0, "magnification": 1.5}),
}
#: exposure name -> Photometry overrides (bright: the simulator's default, peak ~65 % of the ADC)
EXPOSURES: dict[str, dict[str, float]] = {
    "bright": {},
    "dim": {"exposure": 0.1},
    "vignetted": {"vignetting": 0.85},
}
#: size name -> rig scale, dot pitch (panel px), evaluation step (panel px)
SIZES = {"small": (0.25, 20, 4), "full": (1.0, 40, 8)}
TARGET_RATIO = (0.7, 1.4)
TARGET_BLOCKS = (0.4, 2.5)
BLOCKS = (12, 8)  # across, down


def scene(lens: str, exposure: str, size: str, seed: int = 0) -> tuple[Any, Any]:
    """``(spec, SimCapture)`` of the dot pattern for ``lens`` at ``exposure``."""
    from panelrectify import DotGridSpec
    from panelrectify.simulate import Photometry, preset_rig, render_dot_capture

    scale, pitch, _ = SIZES[size]
    preset, over = EXTRA_LENSES.get(lens, (lens, {}))
    rig = preset_rig(preset, scale=scale, **{k: v * scale if k in ("fx", "fy") else v
                                            for k, v in over.items()})
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=pitch, dot=3)
    cap = render_dot_capture(spec, rig, seed=seed, photometry=Photometry(**EXPOSURES[exposure]))
    return spec, cap


def grid_points(spec: Any, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Panel x and y of the evaluation pixels inside the dot grid."""
    x0, y0, x1, y1 = spec.grid_bounds()
    return (np.arange(math.ceil(x0), math.floor(x1) + 1, step, dtype=np.float64),
            np.arange(math.ceil(y0), math.floor(y1) + 1, step, dtype=np.float64))


def compare(calib: Any, rig: Any, xs: np.ndarray, ys: np.ndarray,
            part: str = "total") -> dict[str, float]:
    """Predicted σ against the real error on ``xs × ys`` (see the module docstring)."""
    X, Y = np.meshgrid(xs, ys)
    p = np.stack([X.ravel(), Y.ravel()], axis=1)
    q = calib.model.eval_grid(xs, ys).reshape(-1, 2)
    Ji = np.linalg.inv(rig.jacobian(p))
    e = np.einsum("nij,nj->ni", Ji, q - rig(p))  # panel px, per axis
    s = calib.model.map_uncertainty(p, part=part)
    e2 = (0.5 * (e**2).sum(axis=1)).reshape(X.shape)
    s2 = (s**2).reshape(X.shape)
    real, pred = math.sqrt(e2.mean()), math.sqrt(s2.mean())
    nx, ny = BLOCKS
    bx = np.array_split(np.arange(len(xs)), nx)
    by = np.array_split(np.arange(len(ys)), ny)
    bs2 = np.array([s2[np.ix_(jy, ix)].mean() for jy in by for ix in bx])
    be2 = np.array([e2[np.ix_(jy, ix)].mean() for jy in by for ix in bx])
    p10, p90 = np.percentile(np.sqrt(bs2 / be2), [10, 90])
    return {"pred": pred, "real": real, "ratio": pred / real, "p10": float(p10),
            "p90": float(p90), "blocks_s2": bs2, "blocks_e2": be2}


def pooled_blocks(runs: list[dict[str, Any]]) -> tuple[float, float]:
    """p10, p90 over the blocks of sqrt(mean over seeds of σ² / mean over seeds of error²)."""
    s2 = np.mean([r["blocks_s2"] for r in runs], axis=0)
    e2 = np.mean([r["blocks_e2"] for r in runs], axis=0)
    p10, p90 = np.percentile(np.sqrt(s2 / e2), [10, 90])
    return float(p10), float(p90)


def run_one(lens: str, exposure: str, size: str, seed: int = 0,
            before: bool = True) -> dict[str, Any]:
    from panelrectify import Calibration

    spec, cap = scene(lens, exposure, size, seed)
    xs, ys = grid_points(spec, SIZES[size][2])
    out: dict[str, Any] = {}
    t = time.perf_counter()
    c = Calibration.from_capture(cap.image, spec)
    out["time_s"] = time.perf_counter() - t
    out["new"] = compare(c, cap.rig, xs, ys)
    out["noise"] = compare(c, cap.rig, xs, ys, part="noise")["pred"]
    out["systematic"] = compare(c, cap.rig, xs, ys, part="systematic")["pred"]
    out["model"] = compare(c, cap.rig, xs, ys, part="model")["pred"]
    out["report"] = c.report.get("systematics", {})
    if before:
        c0 = Calibration.from_capture(cap.image, spec, systematics="off")
        out["old"] = compare(c0, cap.rig, xs, ys)
    return out


def met(f: dict[str, float]) -> bool:
    return (TARGET_RATIO[0] <= f["ratio"] <= TARGET_RATIO[1]
            and f["p10"] >= TARGET_BLOCKS[0] and f["p90"] <= TARGET_BLOCKS[1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=tuple(SIZES), default="full")
    ap.add_argument("--lenses", default=",".join(LENSES))
    ap.add_argument("--exposures", default=",".join(EXPOSURES))
    ap.add_argument("--seeds", type=int, default=1,
                    help="also pool the blocks over seeds 0..N-1 (the last column)")
    a = ap.parse_args(argv)
    lenses = [x for x in a.lenses.split(",") if x]
    exposures = [x for x in a.exposures.split(",") if x]
    scale, pitch, step = SIZES[a.size]
    print(f"## Predicted σ against the real map error ({a.size}: scale {scale:g}, pitch {pitch} "
          f"panel px, seed 0, every {step}th panel px inside the dot grid; panel px per axis)\n")
    print("| lens | exposure | predicted σ | (noise, systematic, model) | real error | ratio | "
          "blocks p10–p90 | target | before: real | before: ratio | before: blocks p10–p90 | "
          f"{a.seeds} seeds: ratio, pooled blocks p10–p90 |")
    print("|---|---|---:|---|---:|---:|---|---|---:|---:|---|---|")
    n_bad = 0
    for lens in lenses:
        for ex in exposures:
            r = run_one(lens, ex, a.size)
            more = [r["new"]] + [run_one(lens, ex, a.size, s, before=False)["new"]
                                 for s in range(1, a.seeds)]
            q10, q90 = pooled_blocks(more)
            qr = math.sqrt(np.mean([m["pred"] ** 2 for m in more])
                           / np.mean([m["real"] ** 2 for m in more]))
            f, o = r["new"], r["old"]
            ok = met(f)
            n_bad += not ok
            print(f"| {lens} | {ex} | {f['pred']:.5f} | ({r['noise']:.5f}, {r['systematic']:.5f}, "
                  f"{r['model']:.5f}) | {f['real']:.5f} | {f['ratio']:.2f} | {f['p10']:.2f}–"
                  f"{f['p90']:.2f} | {'met' if ok else 'NOT MET'} | {o['real']:.5f} | "
                  f"{o['ratio']:.2f} | {o['p10']:.2f}–{o['p90']:.2f} | {qr:.2f}, {q10:.2f}–{q90:.2f} |",
                  flush=True)
            g = r["report"].get("gradient", {})
            print(f"<!-- {lens} {ex}: calibrate {r['time_s']:.1f} s; beta {g.get('beta_px2')} "
                  f"correction RMS {g.get('correction_rms_px')} px; notes: "
                  f"{'; '.join(r['report'].get('notes', []))} -->", file=sys.stderr, flush=True)
    print(f"\n{n_bad} of {len(lenses) * len(exposures)} cases miss a target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
