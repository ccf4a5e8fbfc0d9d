"""Full-field `panelrectify measure` on the simulator: accuracy against the truth, defects, time.

Per lens (seeded): one panel truth, a calibration from its dot capture, one full-field capture
(2 darks, 4 flats), measured by ``measure.run.measure_arrays`` and scored against the truth:
per-pixel relative error RMS over non-defect pixels, the LF error (RMS of the 31×31 mean of the
relative error; also in the outermost ring of camera radius, as ``bench_measure.py`` rings it),
defects found / right kind / true, suspect, false, dead found, the estimator's conjugate-gradient
iterations and its stages' times. ``--psf sparse`` measures an S = 3 set of the same rig first and gives its PSF
to the full-field run (what ``--psf measure.json`` does on the command line); the default is the
generic PSF (``panelrectify measure`` without ``--psf``). Then the wall time of
``panelrectify measure`` on the first lens's full-field set as a process, all outputs, with the
machine's load.

Usage: ``nice .venv/bin/python bench/bench_full_field.py [--scale 1] [--lenses paper,fisheye-wide]
[--psf generic|sparse] [--seed 0] [--repeat 2] [--no-process] [--cache DIR] [--json out.json]``.
``--cache DIR`` keeps the simulated sets and calibrations (pickles) for the next run. Target
(full size): the process ≤ 10 s with the accuracy and defects of the smooth solve's refit.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TARGETS = {"process_s": 10.0, "false": 5}


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _cached(cache: Path | None, name: str, make: Any) -> Any:
    if cache is None:
        return make()
    p = cache / f"{name}.pkl"
    if p.exists():
        with open(p, "rb") as f:
            return pickle.load(f)
    obj = make()
    cache.mkdir(parents=True, exist_ok=True)
    with open(p, "wb") as f:
        pickle.dump(obj, f, protocol=5)
    return obj


def _ex(ms: Any) -> Any:
    from panelrectify.measure.photometry import Exposures

    return Exposures(exposure=ms.info["exposure_ms"], flat_exposure=ms.info["flat_exposure_ms"],
                     flat_luminance=ms.info["flat_luminance_cd_m2"])


def _measure(calib: Any, ms: Any, S: int | None, psf: Any = None) -> Any:
    from panelrectify.measure.run import measure_arrays

    return measure_arrays(calib, [c.image for c in ms.captures], [d.image for d in ms.darks],
                          [f.image for f in ms.flats], S=S, psf=psf, exposures=_ex(ms),
                          flat_darks=[d.image for d in ms.flat_darks] or None)


def _setup(lens: str, scale: float, seed: int, psf_mode: str, cache: Path | None) -> tuple[Any, ...]:
    from panelrectify.calibrate.calibration import Calibration
    from panelrectify.simulate import preset_rig
    from panelrectify.simulate.frames import simulate_measurement_set
    from panelrectify.simulate.panel import make_panel_truth

    key = f"{lens}-{scale:g}-{seed}"
    rig = preset_rig(lens, scale=scale)

    def make_full() -> tuple[Any, Any]:
        truth = make_panel_truth(rig.panel_shape, seed=seed)
        ms = simulate_measurement_set(rig, S=None, seed=seed, truth=truth)
        return ms, Calibration.from_capture(ms.dots.image, ms.spec)

    ms, calib = _cached(cache, f"{key}-full", make_full)
    psf = None
    if psf_mode == "sparse":
        def make_psf() -> dict[str, Any]:
            ms3 = simulate_measurement_set(rig, S=3, seed=seed, truth=ms.truth)
            return _measure(calib, ms3, 3)["psf"].to_dict()

        from panelrectify.measure.psf import PixelPSF

        psf = PixelPSF.from_dict(_cached(cache, f"{key}-psf3", make_psf))
    return ms, calib, psf


RINGS = ((0.0, 0.3), (0.3, 0.5), (0.5, 0.6), (0.6, 0.7), (0.7, 0.8), (0.8, 1.0))


def _absolute(ms: Any, lum: np.ndarray) -> float:
    """Median measured / true cd/m² over the non-defect measured pixels (as ``bench_measure.py``)."""
    r = lum / ms.luminance_cd_m2()
    r[ms.truth.defect_xy[:, 1], ms.truth.defect_xy[:, 0]] = np.nan
    return float(np.nanmedian(r))


def _outer_ring(ms: Any, calib: Any, rel: np.ndarray, lf: np.ndarray) -> tuple[list[float], float]:
    """The outermost ring of camera radius (fraction of the half-diagonal, the truth map's, rings
    of ``bench_measure.py``) holding 1000 measured pixels, and the LF RMS there."""
    H, W = calib.camera_shape
    mx, my = ms.rig.truth_map()
    rad = np.hypot(mx - (W - 1) / 2, my - (H - 1) / 2) / np.hypot(W / 2, H / 2)
    for lo, hi in reversed(RINGS):
        sel = np.isfinite(rel) & (rad >= lo) & (rad < hi)
        if sel.sum() >= 1000:
            return [lo, hi], float(np.sqrt(np.nanmean(lf[sel] ** 2)))
    return [0.0, 1.0], float(np.sqrt(np.nanmean(lf ** 2)))


def run_lens(lens: str, scale: float, seed: int, psf_mode: str, cache: Path | None, log: Any) -> dict[str, Any]:
    from panelrectify.evaluation.truth import low_frequency, relative_error

    ms, calib, psf = _setup(lens, scale, seed, psf_mode, cache)
    truth = ms.truth
    t0 = time.perf_counter()
    out = _measure(calib, ms, None, psf)
    t = time.perf_counter() - t0
    rel = relative_error(out["luminance"], truth.luminance)
    rel[truth.defect_xy[:, 1], truth.defect_xy[:, 0]] = np.nan
    lf = low_frequency(rel)
    ring, lf_ring = _outer_ring(ms, calib, rel, lf)
    want = {(d["x"], d["y"]): d["kind"] for d in truth.defects()}
    got = {(d["x"], d["y"]): d["kind"] for d in out["defects"]}
    info = out["report"]["estimator_info"]
    row = {
        "lens": lens, "psf": psf_mode, "rel_rms": float(np.sqrt(np.nanmean(rel ** 2))),
        "lf_rms": float(np.sqrt(np.nanmean(lf ** 2))),
        "outer_ring": ring, "lf_rms_outer": lf_ring,
        "coverage": out["report"]["coverage"]["fraction"], "absolute": _absolute(ms, out["luminance"]),
        "true": len(want), "found": len(set(got) & set(want)),
        "right_kind": sum(got.get(k) == v for k, v in want.items()),
        "suspect": sum(v == "suspect" for v in got.values()), "false": len(set(got) - set(want)),
        "dead_found": sum(k in got for k, v in want.items() if v == "dead"),
        "dead": sum(v == "dead" for v in want.values()),
        "cg_iterations": int(np.sum(info.get("cg_iterations", []))),
        "sigma_inflation": info.get("sigma_inflation"),
        "t_measure_s": t, "stages_s": out["report"]["timings"],
        "estimator_s": info.get("timings_s", {}), "load": _load(),
    }
    log(f"  {lens}: {json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()})}")
    return row


def process_timing(lens: str, scale: float, seed: int, repeat: int, cache: Path | None, log: Any) -> dict[str, Any]:
    from panelrectify.simulate.frames import write_measurement_set

    ms, calib, _ = _setup(lens, scale, seed, "generic", cache)
    with tempfile.TemporaryDirectory(prefix="bench_full_") as d:
        calib.save(Path(d) / "calib.npz")
        paths = write_measurement_set(Path(d) / "set", ms)
        exe = str(Path(sys.executable).with_name("panelrectify"))
        argv = [exe, "measure", str(Path(d) / "calib.npz"), *paths["captures"],
                "--dark", *paths["darks"], "--flat", *paths["flats"], "--flat-dark", *paths["flat_darks"],
                "--exposure", str(paths["exposure_ms"]), "--flat-exposure", str(paths["flat_exposure_ms"]),
                "--flat-luminance", str(paths["flat_luminance_cd_m2"]), "-o", str(Path(d) / "lum.tiff"),
                "--sigma", str(Path(d) / "sigma.tiff"), "--mura", str(Path(d) / "mura.tiff"),
                "--defects", str(Path(d) / "defects.json"), "--json", str(Path(d) / "measure.json"), "-q"]
        runs = []
        for _ in range(repeat):
            load = _load()
            t0 = time.perf_counter()
            r0 = os.times()
            subprocess.run(argv, check=True, capture_output=True)
            r1 = os.times()
            cpu = (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system)
            runs.append((round(time.perf_counter() - t0, 2), round(cpu, 2), load))
            log(f"  process: {runs[-1][0]:.1f} s wall, {runs[-1][1]:.1f} s CPU (load {load})")
        rep = json.loads((Path(d) / "measure.json").read_text())
    return {"runs": runs, "best_s": min(t for t, _, _ in runs), "stages_s": rep["timings"],
            "estimator_s": rep["estimator_info"].get("timings_s", {})}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--lenses", default="paper,fisheye-wide")
    ap.add_argument("--psf", choices=("generic", "sparse"), default="generic")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-process", action="store_true")
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    def log(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    lenses = [s for s in a.lenses.split(",") if s]
    log(f"bench_full_field: scale {a.scale:g}, lenses {lenses}, PSF {a.psf} (load {_load()})")
    rows = [run_lens(lens, a.scale, a.seed, a.psf, a.cache, log) for lens in lenses]
    res: dict[str, Any] = {"scale": a.scale, "psf": a.psf, "rows": rows, "targets": TARGETS}
    print(f"\nFull field, scale {a.scale:g}, seed {a.seed}, PSF {a.psf}")
    print("| lens | rel RMS % | LF RMS % | LF outer ring % | found/right/true | suspect | false | dead found "
          "| cd/m² measured / true | CG its | σ infl. | measure s | estimate s | defects s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        lfo = f"{100 * r['lf_rms_outer']:.4f} ({r['outer_ring'][0]:g}–{r['outer_ring'][1]:g})"
        print(f"| {r['lens']} | {100 * r['rel_rms']:.3f} | {100 * r['lf_rms']:.4f} | {lfo} | "
              f"{r['found']}/{r['right_kind']}/{r['true']} | {r['suspect']} | {r['false']} | "
              f"{r['dead_found']}/{r['dead']} | {r['absolute']:.4f} | {r['cg_iterations']} | {r['sigma_inflation']} | "
              f"{r['t_measure_s']:.2f} | {r['stages_s'].get('estimate_s', float('nan')):.2f} | "
              f"{r['stages_s'].get('defects_mura_s', float('nan')):.2f} |")
    if not a.no_process:
        p = process_timing(lenses[0], a.scale, a.seed, a.repeat, a.cache, log)
        res["process"] = p
        print(f"\n`panelrectify measure` full field ({lenses[0]}, all outputs) as a process: best "
              f"{p['best_s']:.1f} s of " + ", ".join(f"{t:.1f} s wall / {c:.1f} s CPU (load {ld})"
                                                  for t, c, ld in p["runs"])
              + "; stages " + ", ".join(f"{k} {v:.2f}" for k, v in p["stages_s"].items())
              + "; estimator " + ", ".join(f"{k} {v:.2f}" for k, v in p["estimator_s"].items()))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
