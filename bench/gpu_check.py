"""`make gpu-check`: the ``"cuda"`` backend on a real GPU, as one Markdown table.

Measures, on the paper's rig at full size (4896x2752 uint16 capture → 3840x2160 float32):

1. exactness — the GPU's output against the CPU ``"numba"`` backend (max |difference| in DN,
   differing pixels, NaN masks) for mono and colour, uint8/uint16/float32 in, float32/uint16 out;
   and the ``DFMA`` count in the machine code (SASS) of every kernel signature: 0 expected;
2. kernel time per frame — CUDA events around back-to-back launches on device-resident arrays
   (a spin kernel first fills the queue, so host launch overhead is not counted), and the
   bandwidth that implies;
3. host-to-host time per frame over ``--frames`` frames: ``rectify_many`` with 3 streams
   (copy out, and the pinned ring), 1 stream, and ``Calibration.rectify`` frame by frame — beside
   the CPU backend's time per frame, run in the same process;
4. the whole job (calibrate on the CPU + rectify one frame on the GPU) beside the CPU and the
   paper's Table II GPU rows (GTX1060 0.78 s, TITAN V 0.73 s).

Usage: ``python bench/gpu_check.py [--quick] [--frames N] [--json PATH]``; ``bench/gpu_check.sh``
(what ``make gpu-check`` runs) first finds numba-cuda and runs the ``gpu`` tests on the device.
``GPU_CHECK_SIM=1``: a dry run on numba's CUDA simulator at a tiny size (its timings are bogus).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any

SIM = os.environ.get("GPU_CHECK_SIM") == "1"
if SIM:
    os.environ["NUMBA_ENABLE_CUDASIM"] = "1"  # read once, when numba is first imported

import numpy as np  # noqa: E402

from panelrectify import DotGridSpec  # noqa: E402
from panelrectify.calibrate.calibration import Calibration  # noqa: E402
from panelrectify.evaluation.paper import PAPER_TIMES_S  # noqa: E402
from panelrectify.rectify import CompactMap, Spans, rectify_many  # noqa: E402

TARGETS = {"kernel_ms": 0.3, "host_to_host_ms": 3.0, "max_err_dn": 1e-3}


def crop_map(cm: CompactMap, rows: tuple[int, int], cols: tuple[int, int], *,
             camera_shape: tuple[int, int] | None = None,
             support: np.ndarray | None = None) -> CompactMap:
    """The panel window ``rows × cols`` (``[r0, r1) × [c0, c1)``) of ``cm`` as a map of its own
    (the patches with origins shifted), for kernels on the simulator, which runs every thread in
    Python. ``camera_shape`` (default ``cm``'s) may cut the capture to its top-left part, and
    ``support`` ``(r1 - r0, c1 - c0)`` bool replaces the window's support."""
    (r0, r1), (c0, c1) = rows, cols
    mask = cm.support.mask()[r0:r1, c0:c1] if support is None else support
    return CompactMap(cm.coef, cm.ox - c0, cm.oy - r0, cm.bx - c0, cm.by - r0,
                      Spans.from_mask(mask), (r1 - r0, c1 - c0),
                      cm.camera_shape if camera_shape is None else camera_shape,
                      source=f"{cm.source}, window rows {r0}:{r1} cols {c0}:{c1}")


def _median_s(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def device_info() -> dict[str, Any]:
    """The card, its compute capability and the software versions."""
    import numba
    from numba import cuda

    info: dict[str, Any] = {"python": platform.python_version(), "numba": numba.__version__,
                            "numba.cuda": getattr(cuda, "implementation", "?"), "simulator": SIM}
    try:
        import importlib.metadata as md

        info["numba-cuda"] = md.version("numba-cuda")
    except Exception:  # not installed: the built-in numba.cuda (or the simulator)
        info["numba-cuda"] = None
    if SIM:
        info["device"], info["compute_capability"] = "CUDA simulator (no GPU: timings are bogus)", "-"
    else:
        dev = cuda.get_current_device()
        info["device"] = dev.name.decode() if isinstance(dev.name, bytes) else str(dev.name)
        info["compute_capability"] = ".".join(str(v) for v in dev.compute_capability)
        try:
            info["driver"] = ".".join(str(v) for v in cuda.cudadrv.driver.driver.get_version())
            info["multiprocessors"] = int(dev.MULTIPROCESSOR_COUNT)
        except Exception as exc:  # informative only
            info["driver"] = f"? ({type(exc).__name__})"
    return info


def make_scene(*, tiny: bool = SIM) -> tuple[Any, DotGridSpec, np.ndarray]:
    """``(rig, spec, capture)``: the paper's rig at full size, or at 1/10 (490x275 px camera,
    384x216 px panel, pitch 16) with ``tiny`` (the default on the simulator)."""
    from panelrectify.simulate import preset_rig, render_dot_capture

    if tiny:
        rig = preset_rig("paper", scale=0.1)
        spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0], pitch=16,
                                     dot=3)
    else:
        rig = preset_rig("paper")
        spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0])
    return rig, spec, render_dot_capture(spec, rig, seed=0).image


def input_images(capture: np.ndarray) -> dict[str, np.ndarray]:
    """The capture (uint16 mono) and smooth random images of the other input kinds."""
    rng = np.random.default_rng(3)
    h, w = capture.shape
    small = rng.random((h // 16 + 2, w // 16 + 2, 3))
    import cv2

    rgb = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    rgb = (rgb - rgb.min()) / (rgb.max() - rgb.min())
    return {"uint16 mono": capture, "float32 mono": (capture.astype(np.float32) * 0.731),
            "uint8 RGB": np.rint(rgb * 255).astype(np.uint8)}


def exactness(cm: CompactMap, images: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """GPU against the CPU backend, per input kind and output dtype."""
    rows = []
    for kind, img in images.items():
        for od in (np.float32, np.uint16):
            got = cm.apply(img, dtype=od, backend="cuda")
            ref = cm.apply(img, dtype=od, backend="numba")
            nan_same = bool(np.array_equal(np.isnan(got), np.isnan(ref))) if od == np.float32 else True
            d = np.abs(got.astype(np.float64) - ref.astype(np.float64))
            rows.append({"case": f"{kind} -> {np.dtype(od).name}",
                         "max_err_dn": float(np.nanmax(d)) if np.isfinite(d).any() else 0.0,
                         "differing": int(np.count_nonzero(~np.isnan(d) & (d > 0))),
                         "nan_masks_equal": nan_same, "pixels": int(got.size)})
    return rows


def machine_code() -> dict[str, Any]:
    """``DFMA`` (fused float64 multiply-add) and ``DMUL`` counts in the SASS of every kernel
    signature compiled so far (needs nvdisasm on PATH; None where it cannot be read)."""
    if SIM:
        return {"dfma": None, "dmul": None, "signatures": 0, "note": "simulator: no machine code"}
    from panelrectify.rectify import _cuda_kernels as k

    try:
        sass = k.rectify.inspect_sass()
    except Exception as exc:  # nvdisasm missing, or an older numba-cuda
        return {"dfma": None, "dmul": None, "signatures": 0, "note": f"{type(exc).__name__}: {exc}"}
    text = "\n".join(sass.values())
    return {"dfma": text.count("DFMA"), "dmul": text.count("DMUL"), "signatures": len(sass), "note": ""}


def kernel_time(cm: CompactMap, capture: np.ndarray, repeats: int) -> dict[str, float]:
    """GPU time per kernel: the mean of ``repeats`` launches back to back between two events,
    queued behind a ~20 ms spin kernel so that the host's launch overhead leaves no gaps."""
    from numba import cuda

    from panelrectify.rectify import get_backend

    be = get_backend("cuda")
    d_img = cuda.to_device(capture)
    d_out = cuda.device_array(cm.panel_shape, dtype=np.float32)
    for _ in range(3):
        be.launch(cm, d_img, d_out, float("nan"))
    cuda.synchronize()
    if not SIM:
        _spin[1, 1](20)
    start, end = cuda.event(), cuda.event()
    start.record()
    for _ in range(repeats):
        be.launch(cm, d_img, d_out, float("nan"))
    end.record()
    end.synchronize()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the simulator's "timings are bogus"
        ms = start.elapsed_time(end) / repeats
    moved = capture.nbytes + int(np.prod(cm.panel_shape)) * 4 + cm.nbytes
    return {"kernel_ms": ms, "bytes": moved, "gb_per_s": moved / (ms * 1e6) if ms > 0 else 0.0}


if not SIM:
    from numba import cuda as _cuda

    @_cuda.jit
    def _spin(ms):  # type: ignore[no-untyped-def]
        for _ in range(ms):
            _cuda.nanosleep(1_000_000)  # at most 1 ms per call


def host_to_host(cm: CompactMap, capture: np.ndarray, frames: int,
                 rounds: int) -> dict[str, Any]:
    """Seconds per frame over ``frames`` frames, each way, interleaved over ``rounds`` rounds."""
    rng = np.random.default_rng(5)
    base = [np.clip(capture.astype(np.int32) + rng.integers(-2, 3, capture.shape), 0, 4095)
            .astype(np.uint16) for _ in range(4)]
    seq = [base[k % 4] for k in range(frames)]
    ways = {
        "rectify_many, 3 streams, results copied out": lambda: list(rectify_many(cm, seq)),
        "rectify_many, 3 streams, pinned ring (copy=False)":
            lambda: [None for _ in rectify_many(cm, seq, copy=False)],
        "rectify_many, 1 stream (no overlap)": lambda: list(rectify_many(cm, seq, streams=1)),
        "apply(backend='cuda') frame by frame (pageable, no overlap)":
            lambda: [cm.apply(f, backend="cuda") for f in seq],
    }
    cpu_frames = base[:2] if not SIM else base[:1]
    ways["CPU numba per frame (reference)"] = lambda: [cm.apply(f, backend="numba") for f in cpu_frames]
    for fn in ways.values():  # warm: compile, allocate
        fn()
    times: dict[str, list[float]] = {k: [] for k in ways}
    for _ in range(rounds):
        for name, fn in ways.items():
            n = len(cpu_frames) if name.startswith("CPU") else frames
            t = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t) / n)
    out = list(rectify_many(cm, seq[:5], streams=3))  # ordering on real streams
    ordered = max(float(np.nanmax(np.abs(o - cm.apply(f, backend="numba")))) for o, f in zip(out, seq))
    return {"per_frame_s": {k: statistics.median(v) for k, v in times.items()},
            "max_err_dn_in_order": ordered, "frames": frames}


def whole_job(capture: np.ndarray, spec: DotGridSpec, rounds: int,
              window: tuple[tuple[int, int], tuple[int, int]] | None) -> dict[str, float]:
    """Calibrate (CPU, ``smooth``) + rectify one frame (``Calibration.rectify``'s path: the
    compact map, ``window`` of it on the simulator), on the GPU and on the CPU, interleaved."""
    def job(backend: str) -> None:
        m = Calibration.from_capture(capture, spec, method="smooth").compact_map()
        (m if window is None else crop_map(m, *window)).apply(capture, backend=backend)

    job("cuda"), job("numba")  # warm
    gpu, cpu = [], []
    for _ in range(rounds):
        for backend, acc in (("cuda", gpu), ("numba", cpu)):
            t = time.perf_counter()
            job(backend)
            acc.append(time.perf_counter() - t)
    return {"gpu_s": statistics.median(gpu), "cpu_s": statistics.median(cpu)}


def table(res: dict[str, Any]) -> str:
    """The Markdown table of ``res``."""
    info, k, h2h, job = res["device"], res["kernel"], res["host_to_host"], res["whole_job"]
    worst = max(r["max_err_dn"] for r in res["exactness"])
    ok = lambda v, t: "yes" if v <= t else "**no**"  # noqa: E731
    lines = [f"# gpu-check on {info['device']} (compute capability {info['compute_capability']}; "
             f"numba {info['numba']}, numba-cuda {info['numba-cuda']}"
             + (f", driver {info['driver']}" if "driver" in info else "") + ")",
             f"\nframe: {res['frame']}; {os.cpu_count()} CPU cores\n",
             "| what | measured | target | met |", "|---|---:|---:|---|"]
    for r in res["exactness"]:
        lines.append(f"| max error vs CPU numba, {r['case']} (DN; {r['differing']} of {r['pixels']} "
                     f"px differ; NaN masks equal: {r['nan_masks_equal']}) | {r['max_err_dn']:.3g} | "
                     f"≤ {TARGETS['max_err_dn']:g} | {ok(r['max_err_dn'], TARGETS['max_err_dn'])} |")
    mc = res["machine_code"]
    lines.append(f"| DFMA (fused multiply-adds) in the SASS of {mc['signatures']} kernel signatures "
                 f"({mc['dmul']} DMUL) {mc['note']} | {mc['dfma']} | 0 | "
                 f"{'' if mc['dfma'] is None else ok(mc['dfma'], 0)} |")
    lines.append(f"| kernel per frame (ms, CUDA events, {res['kernel_repeats']} launches) | "
                 f"{k['kernel_ms']:.4f} | ≤ {TARGETS['kernel_ms']} | {ok(k['kernel_ms'], TARGETS['kernel_ms'])} |")
    lines.append(f"| kernel bandwidth (GB/s: capture + output + map, {k['bytes'] / 1e6:.1f} MB) | "
                 f"{k['gb_per_s']:.0f} | | |")
    cpu = h2h["per_frame_s"]["CPU numba per frame (reference)"]
    for name, s in h2h["per_frame_s"].items():
        target = TARGETS["host_to_host_ms"] if "3 streams" in name else None
        met = ok(s * 1e3, target) if target else ""
        lines.append(f"| host to host per frame, {name} (ms; CPU / this = {cpu / s:.1f}) | {s * 1e3:.2f} | "
                     f"{'≤ ' + str(target) if target else ''} | {met} |")
    lines.append(f"| results of 5 frames on 3 streams, in order: max error vs CPU (DN) | "
                 f"{h2h['max_err_dn_in_order']:.3g} | ≤ {TARGETS['max_err_dn']:g} | "
                 f"{ok(h2h['max_err_dn_in_order'], TARGETS['max_err_dn'])} |")
    lines.append(f"| whole job, calibrate (CPU) + rectify on the GPU (s) | {job['gpu_s']:.3f} | | |")
    lines.append(f"| whole job, calibrate + rectify on the CPU, same process (s) | {job['cpu_s']:.3f} | | |")
    for where, s in PAPER_TIMES_S.items():
        if "paper" in where and not where.startswith("i5"):
            lines.append(f"| whole job, {where} (s; {s / job['gpu_s']:.1f}x this) | {s:.2f} | | |")
    lines.append(f"\nworst error vs CPU: {worst:.3g} DN")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer frames (8) and repeats")
    ap.add_argument("--frames", type=int, default=None, help="frames for host to host (default 32, quick 8)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    frames = args.frames or (4 if SIM else 8 if args.quick else 32)
    repeats, rounds = (2, 1) if SIM else (10, 1) if args.quick else (50, 3)
    t0 = time.perf_counter()
    res: dict[str, Any] = {"device": device_info(), "kernel_repeats": repeats}
    print(f"gpu-check: {res['device']}", flush=True)
    _, spec, capture = make_scene()
    cm = Calibration.from_capture(capture, spec, method="smooth").compact_map()
    window = ((100, 124), (150, 190)) if SIM else None  # the simulator runs each thread in Python
    if window is not None:
        cm = crop_map(cm, *window)
    hp, wp = cm.panel_shape
    res["frame"] = (f"{capture.shape[1]}x{capture.shape[0]} {capture.dtype} -> {wp}x{hp} float32, "
                    f"{cm.n_valid / (hp * wp):.1%} valid")
    print(f"scene ready in {time.perf_counter() - t0:.1f} s: {res['frame']}", flush=True)
    res["exactness"] = exactness(cm, input_images(capture))
    print(f"exactness done ({time.perf_counter() - t0:.1f} s)", flush=True)
    res["machine_code"] = machine_code()  # every signature the exactness check compiled
    res["kernel"] = kernel_time(cm, capture, repeats)
    res["host_to_host"] = host_to_host(cm, capture, frames, rounds)
    print(f"host to host done ({time.perf_counter() - t0:.1f} s)", flush=True)
    res["whole_job"] = whole_job(capture, spec, 1 if (SIM or args.quick) else 3, window)
    res["seconds"] = time.perf_counter() - t0
    print()
    print(table(res))
    print(f"\ngpu-check took {res['seconds']:.0f} s")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
