"""Rectify benchmark: the compact map against ``cv2.remap``, on real full-size calibrations.

``python bench/bench_rectify.py [--repeats N] [--lenses paper,barrel,...]`` (part of ``make
bench``) prints Markdown tables:

1. speed per calibration — simulated full-size captures of the lens presets ``paper``, ``barrel``,
   ``mustache``, ``fisheye``, each calibrated by ``smooth`` and ``guided`` as a user would; every
   timed call warmed up, then interleaved round-robin and reported as the median, beside
   ``cv2.remap`` with float32 maps of the same calibration, the dense-table ``Remapper`` and the
   memory floor (a numba kernel that reads the capture and writes the output once);
2. exactness — the compact map against the model at every valid panel pixel, the kernel against
   the float64 reference;
3. a fresh process: ``Calibration.load`` + first ``rectify``, memory (tracemalloc, RSS);
4. whole CLI processes (``--help``, ``calibrate``, ``rectify``);
5. ``rectify_files`` streaming and OpenCV's measured limits (``opencv_limits``).
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

PANEL_SHAPE = (2160, 3840)
CAMERA_SHAPE = (2752, 4896)
LENSES = ("paper", "barrel", "mustache", "fisheye")
METHODS = ("smooth", "guided")


def make_bench_map(
    panel_shape: tuple[int, int] = PANEL_SHAPE, camera_shape: tuple[int, int] = CAMERA_SHAPE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth panel → camera map: homography (scale 1.18, 0.6° roll, mild tilt) + barrel term.

    Returns ``map_x, map_y`` float32 ``(H_panel, W_panel)`` and ``valid`` (all True here: the
    panel sits inside the camera's view with a margin).
    """
    hp, wp = panel_shape
    hc, wc = camera_shape
    y, x = np.mgrid[0:hp, 0:wp].astype(np.float64)
    u = (x - (wp - 1) / 2) / wp
    v = (y - (hp - 1) / 2) / wp
    s, th = 1.18 * wp, 0.01  # u, v are in panel widths; s in camera px per panel width
    H = np.array([[s * np.cos(th), -s * np.sin(th), 0.0], [s * np.sin(th), s * np.cos(th), 0.0],
                  [0.02, 0.01, 1.0]])
    w = H[2, 0] * u + H[2, 1] * v + H[2, 2]
    X = (H[0, 0] * u + H[0, 1] * v) / w
    Y = (H[1, 0] * u + H[1, 1] * v) / w
    r2 = (X**2 + Y**2) / (wc / 2) ** 2
    k = 1.0 - 0.04 * r2  # barrel
    map_x = (X * k + (wc - 1) / 2 - 0.3).astype(np.float32)
    map_y = (Y * k + (hc - 1) / 2 + 0.2).astype(np.float32)
    return map_x, map_y, np.ones(panel_shape, dtype=bool)


def make_bench_image(camera_shape: tuple[int, int] = CAMERA_SHAPE, seed: int = 0) -> np.ndarray:
    """A smooth random 12-bit uint16 image (bicubic upsampling of 1/16-size noise), 0…4095 DN."""
    import cv2

    hc, wc = camera_shape
    rng = np.random.default_rng(seed)
    small = rng.random((hc // 16 + 2, wc // 16 + 2))
    img = cv2.resize(small, (wc, hc), interpolation=cv2.INTER_CUBIC)  # (w, h): OpenCV order
    img = (img - img.min()) / (img.max() - img.min()) * 4095
    return np.clip(np.rint(img), 0, 4095).astype(np.uint16)


def make_dot_image(camera_shape: tuple[int, int] = CAMERA_SHAPE) -> np.ndarray:
    """A simulated-like capture of a dot grid: Gaussian dots (σ 1.3 px) every 11.3 px, at
    non-integer centres, 200 DN background, 3800 DN peak, rounded to 12-bit uint16.

    Steep edges (up to ~1700 DN/px): the worst realistic case for position quantisation.
    """
    hc, wc = camera_shape

    def profile(n: int, pitch: float, phase: float) -> np.ndarray:
        t = (np.arange(n) - phase) / pitch
        d = (t - np.round(t)) * pitch  # distance to the nearest dot centre, in px
        return np.exp(-0.5 * (d / 1.3) ** 2)

    img = 200.0 + 3600.0 * profile(hc, 11.3, 0.37)[:, None] * profile(wc, 11.3, 0.71)[None, :]
    return np.rint(img).astype(np.uint16)


def _median_ms(samples: list[float]) -> float:
    return statistics.median(samples) * 1e3


def _interleave(cases: list[tuple[str, Callable[[], Any]]], repeats: int) -> dict[str, float]:
    """Median ms per case: every case warmed up twice, then run round-robin ``repeats`` times."""
    for _, fn in cases:
        fn()
        fn()
    times: dict[str, list[float]] = {name: [] for name, _ in cases}
    for _ in range(repeats):
        for name, fn in cases:
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: _median_ms(ts) for name, ts in times.items()}


def _floor_kernel():
    """A numba kernel that reads every byte of the capture once and writes every output pixel
    once, in parallel: the memory-bandwidth floor of any rectify."""
    import numba

    @numba.njit(parallel=True, nogil=True)
    def floor_copy(img, out, cols):  # pragma: no cover - compiled
        hp, wp = out.shape
        hc, wc = img.shape
        for r in numba.prange(hp):
            y0, y1 = (r * hc) // hp, ((r + 1) * hc) // hp
            s = 0  # an integer sum: vectorised, so the read runs at memory speed
            for y in range(y0 + 1, y1):
                for x in range(wc):
                    s += img[y, x]
            t = np.float32(s & 1)
            row = img[y0]
            for k in range(wp):
                out[r, k] = row[cols[k]] + t

    cols = (np.arange(PANEL_SHAPE[1]) * CAMERA_SHAPE[1]) // PANEL_SHAPE[1]
    return lambda img, out: floor_copy(img, out, cols)


def calibrations(lenses: tuple[str, ...] = LENSES, methods: tuple[str, ...] = METHODS):
    """Yield ``(lens, method, calibration, capture)`` for full-size simulated captures, each
    calibrated as a user would (``Calibration.from_capture``)."""
    from panelrectify import DotGridSpec, render_pattern
    from panelrectify.calibrate.calibration import Calibration
    from panelrectify.simulate import preset_rig, simulate_capture

    for lens in lenses:
        rig = preset_rig(lens)
        spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0])
        cap = simulate_capture(render_pattern(spec), rig, seed=0).image
        for method in methods:
            yield lens, method, Calibration.from_capture(cap, spec, method=method), cap


def bench_rectify(repeats: int = 10, lenses: tuple[str, ...] = LENSES,
                  methods: tuple[str, ...] = METHODS) -> list[dict[str, Any]]:
    """Per full-size calibration, interleaved in one process: ``Calibration.rectify`` (the compact
    map) against ``cv2.remap`` with float32 maps of the same calibration, the dense-table
    :class:`Remapper` and the memory floor. Ratios are against ``cv2.remap`` uint16→uint16.

    Returns one dict per calibration: ``lens``, ``method``, ``source`` (what the compact map
    holds), ``mb`` (its size), ``ms`` (dict of median ms per case), ``ratio`` (same over the
    baseline), ``floor_ratio`` (rectify float32 over the floor).
    """
    import cv2

    image = make_bench_image()
    image_f32 = image.astype(np.float32)
    floor = _floor_kernel()
    flags = dict(interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    rows = []
    for lens, method, calib, _ in calibrations(lenses, methods):
        cm = calib.compact_map()
        d = calib.dense_map()
        mx = np.where(d.valid, d.map_x, -16).astype(np.float32)
        my = np.where(d.valid, d.map_y, -16).astype(np.float32)
        rem = _remapper_of(d)
        del d
        out32 = np.empty(PANEL_SHAPE, np.float32)
        out16 = np.empty(PANEL_SHAPE, np.uint16)
        cases = [
            ("cv2.remap float32 maps, uint16→uint16 (baseline)", lambda: cv2.remap(image, mx, my, **flags)),
            ("cv2.remap float32 maps, float32→float32", lambda: cv2.remap(image_f32, mx, my, **flags)),
            ("Calibration.rectify uint16→float32 (new output)", lambda: calib.rectify(image)),
            ("compact map uint16→float32, out= reused", lambda: cm.apply(image, out=out32)),
            ("compact map uint16→uint16, out= reused", lambda: cm.apply(image, out=out16, dtype=np.uint16)),
            ("dense-table Remapper uint16→float32, out= reused", lambda: rem.apply(image, out=out32)),
            ("memory floor: read the capture, write the output (numba)", lambda: floor(image, out32)),
        ]
        ms = _interleave(cases, repeats)
        base = ms[cases[0][0]]
        rows.append(dict(lens=lens, method=method, source=cm.source, mb=cm.nbytes / 1e6, ms=ms,
                         ratio={k: v / base for k, v in ms.items()},
                         floor_ratio=ms[cases[3][0]] / ms[cases[-1][0]]))
        del rem, mx, my
    return rows


def _remapper_of(d: Any) -> Any:
    from panelrectify.rectify import Remapper

    return Remapper(d.map_x, d.map_y, d.valid, d.camera_shape)


def exactness(lenses: tuple[str, ...] = LENSES, methods: tuple[str, ...] = METHODS,
              row_step: int = 1) -> list[dict[str, Any]]:
    """Per calibration: the compact map against the model at every valid panel pixel (every
    ``row_step``-th row; max and p99, camera px), and the kernel against the float64 reference
    (``backend="reference"``: the same positions, float64 bilinear) on the dot capture and on the
    smooth random image (max DN over valid pixels)."""
    rows = []
    smooth_img = make_bench_image()
    for lens, method, calib, cap in calibrations(lenses, methods):
        cm = calib.compact_map()
        t0 = time.perf_counter()
        mask = cm.support.mask()[::row_step]
        yy, xx = np.nonzero(mask)
        P = np.stack([xx, yy * row_step], axis=1).astype(np.float64)
        err = np.empty(len(P))
        for s in range(0, len(P), 1 << 19):
            q = P[s : s + (1 << 19)]
            err[s : s + len(q)] = np.hypot(*(cm.points(q) - calib.model(q)).T)
        t_pos = time.perf_counter() - t0
        dn = {}
        for label, img in (("dots", cap), ("smooth", smooth_img)):
            ref = cm.apply(img, backend="reference")
            res = cm.apply(img)
            ok = np.isfinite(ref)
            dn[label] = float(np.abs(res[ok].astype(np.float64) - ref[ok]).max())
            assert np.array_equal(ok, np.isfinite(res))
        rows.append(dict(lens=lens, method=method, n=int(len(P)), pos_max=float(err.max()),
                         pos_p99=float(np.percentile(err, 99)), dn=dn, valid=cm.n_valid,
                         t_pos=t_pos))
    return rows


_FIRST_CALL = """
import json, sys, time, tracemalloc
import numpy as np
from panelrectify.calibration import Calibration
import panelrectify.rectify
img = np.load(sys.argv[2])
if sys.argv[3] == "numba-initialised":  # numba's one-time process set-up done by anything else
    import numba
    numba.njit(lambda x: x + 1)(1)
def status(key):
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(key))
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # reset the peak RSS (VmHWM) to the current RSS
rss0 = status("VmRSS")
trace = sys.argv[4] == "trace"  # tracemalloc slows Python code (numba's set-up) 2-3x: not timed
if trace:
    tracemalloc.start()
t0 = time.perf_counter()
cal = Calibration.load(sys.argv[1])
t1 = time.perf_counter()
out = cal.rectify(img)
t2 = time.perf_counter()
cur, peak = tracemalloc.get_traced_memory() if trace else (0, 0)
rss_peak = status("VmHWM")
t3 = time.perf_counter(); cal.rectify(img); t4 = time.perf_counter()
print(json.dumps(dict(load_s=t1 - t0, first_rectify_s=t2 - t1, second_rectify_s=t4 - t3,
                      held_mb=(cur - out.nbytes) / 1e6, peak_mb=peak / 1e6, out_mb=out.nbytes / 1e6,
                      rss_peak_growth_mb=(rss_peak - rss0) / 1e3)))
"""


def first_call(lens: str = "barrel", method: str = "smooth", runs: int = 3) -> dict[str, Any]:
    """In fresh processes (median of ``runs``), cold (the first numba call of the process pays
    numba's one-time set-up) and with numba already initialised: ``Calibration.load`` then the first
    and second ``rectify`` (timed without tracemalloc), tracemalloc's peak and what the calibration
    holds after it beyond the output (in as many more processes under tracemalloc), and the growth
    of the peak RSS (``VmHWM``) over the RSS before the load."""
    import json
    import subprocess
    import tempfile
    from pathlib import Path

    _, _, calib, cap = next(calibrations((lens,), (method,)))
    res: dict[str, Any] = {"lens": lens, "method": method}
    with tempfile.TemporaryDirectory() as tmp:
        cal_path, img_path = Path(tmp) / "cal.npz", Path(tmp) / "img.npy"
        calib.save(cal_path)
        np.save(img_path, cap)
        for mode in ("cold", "numba-initialised"):
            def one(what: str) -> dict[str, float]:
                return json.loads(subprocess.run(
                    [sys.executable, "-c", _FIRST_CALL, str(cal_path), str(img_path), mode, what],
                    check=True, capture_output=True, text=True).stdout)

            timed = [one("time") for _ in range(runs)]
            traced = [one("trace") for _ in range(runs)]
            res[mode] = {k: statistics.median(r[k] for r in timed) for k in timed[0]}
            for k in ("held_mb", "peak_mb"):  # memory from the runs under tracemalloc
                res[mode][k] = statistics.median(r[k] for r in traced)
    return res


def cli_times(runs: int = 5) -> dict[str, float]:
    """Whole-process wall times (median of ``runs``, after one warm-up run each) of
    ``panelrectify --help``, ``calibrate`` and ``rectify`` on a full-size capture, and of a
    process that only imports numpy and cv2 and calls ``cv2.remap`` on the same data."""
    import subprocess
    import tempfile
    from pathlib import Path

    from panelrectify import DotGridSpec, render_pattern
    from panelrectify.io import write_image
    from panelrectify.simulate import preset_rig, simulate_capture

    exe = str(Path(sys.executable).with_name("panelrectify"))
    rig = preset_rig("barrel")
    spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0])
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        spec.save(t / "pattern.json")
        write_image(t / "cap.tiff", simulate_capture(render_pattern(spec), rig, seed=0).image)
        cmds = {
            "panelrectify --help": [exe, "--help"],
            "panelrectify calibrate (full size, smooth)": [exe, "calibrate", str(t / "cap.tiff"),
                                                           "--pattern", str(t / "pattern.json"),
                                                           "-o", str(t / "cal.npz")],
            "panelrectify rectify (1 full-size capture, float32 TIFF out)": [
                exe, "rectify", str(t / "cal.npz"), str(t / "cap.tiff"), "-o", str(t / "r")],
        }
        for name, cmd in cmds.items():
            subprocess.run(cmd, check=True, capture_output=True)
            ts = []
            for _ in range(runs):
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True)
                ts.append(time.perf_counter() - t0)
            out[name] = statistics.median(ts)
    return out


def bench_stream(n_images: int = 6, repeats: int = 3) -> dict[str, Any]:
    """Time :func:`rectify_files` on ``n_images`` full-size uint16 TIFFs against doing the same
    steps one after the other (read, apply, write), in a temporary folder."""
    import tempfile
    from pathlib import Path

    from panelrectify.io import read_image, write_image
    from panelrectify.rectify import Remapper, rectify_files

    map_x, map_y, valid = make_bench_map()
    remapper = Remapper(map_x, map_y, valid, CAMERA_SHAPE)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        inputs = []
        for i in range(n_images):
            p = folder / f"cap{i}.tif"
            write_image(p, make_bench_image(seed=i))
            inputs.append(p)
        remapper.apply(read_image(inputs[0]))  # warm-up
        t_seq, t_stream = [], []
        for rep in range(repeats):  # alternate, so disk write-back hits both alike
            seq = folder / f"seq{rep}"
            seq.mkdir()
            t0 = time.perf_counter()
            for p in inputs:
                write_image(seq / (p.stem + ".tiff"), remapper.apply(read_image(p)))
            t_seq.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            rectify_files(remapper, inputs, folder / f"out{rep}", progress=False)
            t_stream.append(time.perf_counter() - t0)
    return dict(images=n_images, repeats=repeats, sequential_s=statistics.median(t_seq),
                rectify_files_s=statistics.median(t_stream))


def _reference_f64(remapper: Any, image: np.ndarray, out: np.ndarray) -> None:
    """The reference backend's float64 values, before rounding to an output dtype."""
    from panelrectify.rectify.backends import ReferenceBackend

    ReferenceBackend().remap(remapper, None, image, out)


def opencv_limits() -> dict[str, Any]:
    """Measure what ``cv2.remap`` does to sample positions and values (see docs/backends.md)."""
    import cv2

    out: dict[str, Any] = {"opencv": cv2.__version__, "threads": cv2.getNumThreads()}
    k = np.arange(1025, dtype=np.float32)
    mx = np.repeat((10 + k / 1024)[None, :], 2, axis=0).astype(np.float32)
    my = np.ones_like(mx)
    flags = dict(interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    fx1, fx2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    for dt, scale in ((np.uint8, 4.0), (np.uint16, 1000.0), (np.int16, 500.0), (np.float32, 1.0),
                      (np.float64, 1.0)):
        ramp = np.tile(np.arange(64, dtype=np.float64) * scale, (4, 1)).astype(dt)
        exact = mx[0].astype(np.float64) * scale
        for kind, (a, b) in (("float maps", (mx, my)), ("fixed-point maps", (fx1, fx2))):
            res = cv2.remap(ramp, a, b, **flags)[0].astype(np.float64)
            out[f"{np.dtype(dt).name} {kind}: distinct outputs over 1 px (of 1025)"] = len(
                np.unique(res))
            out[f"{np.dtype(dt).name} {kind}: max error in px"] = float(
                np.abs(res - exact).max() / scale)
    for side in (32766, 32767):
        try:
            cv2.remap(np.zeros((2, side), np.uint16), np.zeros((1, 4), np.float32),
                      np.zeros((1, 4), np.float32), **flags)
            out[f"image width {side}"] = "ok"
        except cv2.error:
            out[f"image width {side}"] = "cv2.error (SHRT_MAX assertion)"
        try:
            cv2.remap(np.zeros((2, 4), np.uint16), np.zeros((1, side), np.float32),
                      np.zeros((1, side), np.float32), **flags)
            out[f"map width {side}"] = "ok"
        except cv2.error:
            out[f"map width {side}"] = "cv2.error (SHRT_MAX assertion)"
    # errors on realistic full-size images, against the float64 reference
    from panelrectify.rectify import Remapper

    map_x, map_y, valid = make_bench_map()
    remapper = Remapper(map_x, map_y, valid, CAMERA_SHAPE)
    fx1, fx2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
    images = (("smooth random 12-bit", make_bench_image()), ("dot grid", make_dot_image()))
    for label, image in images:
        ref = np.empty(PANEL_SHAPE, np.float64)
        _reference_f64(remapper, image, ref)
        f32 = image.astype(np.float32)
        for kind, fn in (
            ("float maps, uint16 in/out", lambda: cv2.remap(image, map_x, map_y, **flags)),
            ("float maps, float32 in/out", lambda: cv2.remap(f32, map_x, map_y, **flags)),
            ("fixed-point maps, uint16 in/out", lambda: cv2.remap(image, fx1, fx2, **flags)),
            ("fixed-point maps, float32 in/out", lambda: cv2.remap(f32, fx1, fx2, **flags)),
            ("numba backend, float32 out", lambda: remapper.apply(image, backend="numba")),
        ):
            err = np.abs(fn().astype(np.float64) - ref)[valid]
            out[f"{label} image, {kind}: max / p99 error (DN)"] = (
                f"{err.max():.4g} / {np.percentile(err, 99):.3g}")
    return out


def format_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one row per calibration, one column per case (ms and ratio to the baseline)."""
    names = list(rows[0]["ms"])
    short = ["cv2 u16→u16", "cv2 f32→f32", "rectify u16→f32", "compact u16→f32 out=",
             "compact u16→u16 out=", "Remapper u16→f32 out=", "floor"]
    lines = ["| lens | method | compact map | " + " | ".join(short) + " | rectify / floor |",
             "|---|---|---|" + "---:|" * (len(short) + 1)]
    for r in rows:
        cells = [f"{r['ms'][n]:.1f} ms ({r['ratio'][n]:.2f})" for n in names]
        lines.append(f"| {r['lens']} | {r['method']} | {r['mb']:.1f} MB | " + " | ".join(cells)
                     + f" | {r['floor_ratio']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import argparse
    import os

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--lenses", default=",".join(LENSES))
    ap.add_argument("--row-step", type=int, default=1,
                    help="exactness: compare the model at every ROW_STEP-th row (1: every pixel)")
    ap.add_argument("--skip", default="", help="comma-separated sections to skip: "
                    "speed,exact,first,cli,stream,limits")
    args = ap.parse_args(argv)
    lenses = tuple(args.lenses.split(","))
    skip = set(args.skip.split(","))
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start "
          f"(timings are medians of interleaved runs in one process; compare ratios)\n")
    if "speed" not in skip:
        print(f"### rectify one 4896x2752 uint16 capture to 3840x2160, median of {args.repeats} "
              f"interleaved runs (ratio to cv2.remap uint16→uint16 with float32 maps)\n")
        rows = bench_rectify(args.repeats, lenses)
        print(format_table(rows))
        print("\ncompact maps: " + "; ".join(f"{r['lens']}/{r['method']}: {r['source']}" for r in rows))
    if "exact" not in skip:
        print("\n### exactness\n")
        print("| lens | method | pixels compared | compact vs model: max / p99 (camera px) | kernel vs "
              "float64 reference, dot capture / smooth image: max (DN) |\n|---|---|---:|---|---|")
        for r in exactness(lenses, row_step=args.row_step):
            print(f"| {r['lens']} | {r['method']} | {r['n']} | {r['pos_max']:.2e} / {r['pos_p99']:.2e} | "
                  f"{r['dn']['dots']:.3g} / {r['dn']['smooth']:.3g} |")
    if "first" not in skip:
        f = first_call()
        print(f"\n### fresh process, {f['lens']}/{f['method']} (median of 3)\n")
        print("| process | Calibration.load (s) | first rectify (s) | second (ms) | tracemalloc peak "
              "(MB) | held beyond the output (MB) | peak RSS growth (MB) |\n|---|---:|---:|---:|---:|---:|---:|")
        for mode in ("cold", "numba-initialised"):
            g = f[mode]
            print(f"| {mode} | {g['load_s']:.3f} | {g['first_rectify_s']:.3f} | "
                  f"{g['second_rectify_s'] * 1e3:.1f} | {g['peak_mb']:.0f} (output {g['out_mb']:.0f}) | "
                  f"{g['held_mb']:.1f} | {g['rss_peak_growth_mb']:.0f} |")
    if "cli" not in skip:
        print("\n### whole processes (median of 5, warm numba cache)\n")
        for name, sec in cli_times().items():
            print(f"- {name}: {sec:.2f} s")
    if "stream" not in skip:
        st = bench_stream()
        print(f"\nrectify_files (dense Remapper) on {st['images']} full-size uint16 TIFFs (float32 out), "
              f"median of {st['repeats']}: {st['rectify_files_s']:.2f} s; one after another: "
              f"{st['sequential_s']:.2f} s")
    if "limits" not in skip:
        print("\n### cv2.remap limits (measured)\n")
        print("| measurement | value |\n|---|---|")
        for key, val in opencv_limits().items():
            print(f"| {key} | {val} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
