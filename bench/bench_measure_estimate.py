"""Benchmark of the luminance estimator (issue #10): sparse frames on a simulated rig, per lens × S.

Run ``.venv/bin/python bench/bench_measure_estimate.py [--scale 1.0] [--lens paper barrel] [--S 3 4]
[--cache DIR]``. For each lens and S it renders a dot capture (calibrated with
``Calibration.from_capture``) and the S² sparse frames of a panel truth (per-pixel scatter, a soft
blob, a band), corrects them with the exact flat, and prints the estimator's per-pixel relative
error RMS, the floor (:func:`panelrectify.measure.floor.noise_floor`: Cramér–Rao bound with the
simulator's exact footprints, RMS over the panel pixels with x % 12 == y % 12 == 0), their ratio,
the low-frequency error (31×31 mean of the relative error, RMS where the window is fully measured),
RMS(error/σ), the coverage of the panel pixels in view (truth) and the estimator's wall and CPU
seconds (all threads; about twice the wall time an idle 2-core machine would take).
``--full`` adds a row "F" per lens: one full-field capture of the same truth through
``measure_full`` with the PSF estimated at the first S (its ratio is to the sparse floor).
Timings are inflated on a loaded machine: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numba
import numpy as np
from scipy.ndimage import uniform_filter

from panelrectify.calibrate.calibration import Calibration
from panelrectify.measure.estimate import measure_full, measure_sparse
from panelrectify.evaluation.footprints import exact_footprints
from panelrectify.measure.floor import noise_floor
from panelrectify.measure.noise import NoiseModel
from panelrectify.pattern import DotGridSpec
from panelrectify.simulate import Photometry, preset_rig, render_dot_capture, simulate_capture, vignetting_map

FLOOR_STEP = 12  # floor sample: panel pixels lit in frame (0, 0) for S = 3 and 4, 15 camera px apart


def panel_truth(shape: tuple[int, int], seed: int = 5) -> np.ndarray:
    """Relative luminance: 3 % RMS per-pixel scatter × a soft 3 % blob × a 1 % vertical band."""
    H, W = shape
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    t = 1.0 + 0.03 * rng.standard_normal((H, W))
    t *= 1 + 0.03 * np.exp(-(((xx - 0.3 * W) / (0.1 * W)) ** 2 + ((yy - 0.6 * H) / (0.1 * H)) ** 2))
    t *= 1 - 0.01 * np.exp(-(((xx - 0.7 * W) / (0.02 * W)) ** 2))
    return np.clip(t, 0.5, 1.5) * 0.95


def make_set(lens: str, S: int, scale: float, seed: int = 0, coma: float = 0.0) -> dict:
    rig = preset_rig(lens, scale=scale)
    kw = {}
    if coma:
        from panelrectify.simulate.optics import ComaPSF  # the simulator's coma-like lens PSF

        kw = {"psf": ComaPSF(split=coma)}
    H, W = rig.panel_shape
    pitch = 40 if scale >= 0.5 else 20
    spec = DotGridSpec.for_panel(width=W, height=H, pitch=pitch, dot=3)
    dot = render_dot_capture(spec, rig, seed=seed + 1, **kw)
    calib = Calibration.from_capture(dot.image, spec)
    ph = Photometry()
    V = vignetting_map(rig, ph)
    flat = (V / V.mean()).astype(np.float32)
    truth = panel_truth((H, W))
    yy, xx = np.mgrid[0:H, 0:W]
    frames = []
    for k in range(S * S):
        DY, DX = divmod(k, S)
        drive = np.where((xx % S == DX) & (yy % S == DY), truth, 0.0)
        cap = simulate_capture(drive, rig, seed=seed + 100 + k, photometry=ph, **kw)
        frames.append(((cap.image.astype(np.float32) - ph.black_level) / flat).astype(np.float32))
        if k == 0:
            expected0 = ((cap.expected - ph.black_level) / flat).astype(np.float32)
            m = cap.subsamples
    nm = NoiseModel(ph.gain, ph.read_noise, flat)
    fy, fx = np.nonzero((yy % FLOOR_STEP == 0) & (xx % FLOOR_STEP == 0))
    F, org = exact_footprints(rig, ph, fx, fy, truth[fy, fx], subsamples=m, flat=flat,
                              lens_psf=kw.get("psf"))
    floor = noise_floor(F, org, nm.variance(expected0))
    mx, my = rig.truth_map()
    Hc, Wc = rig.camera_shape
    in_view = (mx >= -0.5) & (mx <= Wc - 0.5) & (my >= -0.5) & (my <= Hc - 0.5)
    inside = (org[:, 0] >= 0) & (org[:, 1] >= 0) & (org[:, 0] + 9 <= Wc) & (org[:, 1] + 9 <= Hc)
    return dict(calib=calib, frames=frames, nm=nm, truth=truth, floor=floor[inside],
                in_view=in_view, S=S, sim_kw=kw)


def evaluate(res, truth: np.ndarray, in_view: np.ndarray) -> dict:
    ratio = res.flux / truth
    m = np.isfinite(ratio)
    med = float(np.median(ratio[m]))
    rel = np.where(m, ratio / med - 1.0, 0.0)
    cnt = uniform_filter(m.astype(np.float64), 31, mode="constant")
    lf = uniform_filter(rel, 31, mode="constant") / np.maximum(cnt, 1e-12)
    full = cnt > 1 - 1e-9
    sig = res.sigma / (med * truth)
    return {
        "rms": float(np.sqrt(np.mean(rel[m] ** 2))),
        "p99": float(np.percentile(np.abs(rel[m]), 99)),
        "lf": float(np.sqrt(np.mean(lf[full] ** 2))),
        "pull": float(np.sqrt(np.mean((rel[m] / sig[m]) ** 2))),
        "coverage": float((m & in_view).sum() / in_view.sum()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--lens", nargs="+", default=["paper", "barrel"])
    ap.add_argument("--S", nargs="+", type=int, default=[3, 4])
    ap.add_argument("--coma", type=float, default=0.0,
                    help="render with the simulator's coma-like lens PSF of this split (px; needs simulate.optics)")
    ap.add_argument("--full", action="store_true", help="also the full-field mode (with the S = first PSF)")
    ap.add_argument("--iterations", type=int, default=None, help="Jacobi sweeps (default: the estimator's)")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs (the first one also warms numba)")
    a = ap.parse_args(argv)
    print(f"numba threads: {numba.get_num_threads()}, scale {a.scale}, coma split {a.coma}")
    hdr = f"{'lens':8} {'S':>2} {'rms %':>7} {'floor %':>8} {'ratio':>6} {'LF %':>7} {'pull':>6} {'cover %':>8} {'p99 %':>6} {'s':>6} {'cpu s':>6}  load"
    rows = []
    for lens in a.lens:
        for S in a.S:
            t = time.perf_counter()
            d = make_set(lens, S, a.scale, coma=a.coma)
            t_gen = time.perf_counter() - t
            ts, cpus = [], []
            for _ in range(max(a.repeat, 1)):
                t = time.perf_counter()
                c0 = time.process_time()
                kw = {} if a.iterations is None else {"iterations": a.iterations}
                res = measure_sparse(d["calib"], d["frames"], S, d["nm"], **kw)
                ts.append(time.perf_counter() - t)
                cpus.append(time.process_time() - c0)
            e = evaluate(res, d["truth"], d["in_view"])
            fl = float(np.sqrt(np.mean(d["floor"] ** 2)))
            load = os.getloadavg()[0]
            rows.append(
                f"{lens:8} {S:2d} {100 * e['rms']:7.4f} {100 * fl:8.4f} {e['rms'] / fl:6.3f} "
                f"{100 * e['lf']:7.4f} {e['pull']:6.3f} {100 * e['coverage']:8.3f} {100 * e['p99']:6.3f} "
                f"{min(ts):6.2f} {min(cpus):6.2f}  {load:.2f}"
            )
            print(f"# {lens} S={S}: set made in {t_gen:.1f} s; timings {res.info['timings_s']}; "
                  f"chi2/dof {res.info['chi2_dof']}; psf {res.psf!r} light outside 7x7 {res.psf.info.get('light_outside')} "
                  f"widths {res.psf.info.get('node_rms_width_px', [])[:2]}",
                  flush=True)
            if a.full and S == a.S[0]:
                rig = preset_rig(lens, scale=a.scale)
                ph = Photometry()
                cap = simulate_capture(d["truth"], rig, seed=999, photometry=ph, **d["sim_kw"])
                fr = ((cap.image.astype(np.float32) - ph.black_level) / d["nm"].flat).astype(np.float32)
                t = time.perf_counter()
                c1 = time.process_time()
                rf = measure_full(d["calib"], fr, d["nm"], psf=res.psf)
                tf = time.perf_counter() - t
                cf = time.process_time() - c1
                ef = evaluate(rf, d["truth"], d["in_view"])
                rows.append(
                    f"{lens:8} {'F':>2} {100 * ef['rms']:7.4f} {100 * fl:8.4f} {ef['rms'] / fl:6.3f} "
                    f"{100 * ef['lf']:7.4f} {ef['pull']:6.3f} {100 * ef['coverage']:8.3f} {100 * ef['p99']:6.3f} "
                    f"{tf:6.2f} {cf:6.2f}  {os.getloadavg()[0]:.2f}"
                )
                print(f"# {lens} full field: CG iterations {rf.info['cg_iterations'][:6]}..., sigma "
                      f"inflation {rf.info['sigma_inflation']}", flush=True)
            print(hdr)
            print("\n".join(rows), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
