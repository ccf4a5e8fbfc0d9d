"""Benchmark of panelrectify.rectify backends against ``cv2.remap``, measured in one process.

``bench_rectify(repeats=10)`` returns one dict per row; ``python bench/bench_rectify.py`` prints
the Markdown table (and OpenCV's measured limits). Every timed call is warmed up first, then the
calls are interleaved round-robin ``repeats`` times and each row reports the median, so that load
from other processes on the machine hits all rows alike.

The scene: a 3840×2160 panel seen by a 4896×2752 camera through a homography plus a barrel-like
radial term (map built here with numpy), and a smooth random 12-bit uint16 capture.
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


def bench_rectify(repeats: int = 10) -> list[dict[str, Any]]:
    """Time each backend on the full-size scene; the ratio is against ``cv2.remap`` float32 maps.

    Returns
    -------
    list of dict
        Keys: ``backend`` (what ran), ``ms`` (median ms per frame), ``fps``, ``ratio`` (ms over
        the ms of ``cv2.remap`` float32 maps, uint16 in/out, measured in the same loop),
        ``max_err_dn`` (max |output - float64 reference| over valid pixels), ``runs``,
        ``threads``.
    """
    import cv2
    import numba

    from panelrectify.rectify import Remapper

    map_x, map_y, valid = make_bench_map()
    image = make_bench_image()
    remapper = Remapper(map_x, map_y, valid, CAMERA_SHAPE)
    truth64 = np.empty(PANEL_SHAPE, np.float64)  # the reference's float64 values, unrounded
    _reference_f64(remapper, image, truth64)
    m1, m2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
    out_f32 = np.empty(PANEL_SHAPE, np.float32)
    out_u16 = np.empty(PANEL_SHAPE, np.uint16)
    nthr_cv, nthr_nb = cv2.getNumThreads(), numba.get_num_threads()
    flags = dict(interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    cases: list[tuple[str, Callable[[], np.ndarray], int]] = [
        ("cv2.remap float32 maps, uint16→uint16 (baseline)",
         lambda: cv2.remap(image, map_x, map_y, **flags), nthr_cv),
        ("cv2.remap fixed-point maps (convertMaps CV_16SC2), uint16→uint16",
         lambda: cv2.remap(image, m1, m2, **flags), nthr_cv),
        ("numba → float32 (exact; new output array)",
         lambda: remapper.apply(image, backend="numba"), nthr_nb),
        ("numba → float32 (exact; out= reused)",
         lambda: remapper.apply(image, backend="numba", out=out_f32), nthr_nb),
        ("numba → uint16 (rounded; out= reused)",
         lambda: remapper.apply(image, backend="numba", dtype=np.uint16, out=out_u16), nthr_nb),
        ("opencv backend → float32 (image converted to float32)",
         lambda: remapper.apply(image, backend="opencv"), nthr_cv),
    ]
    times: list[list[float]] = [[] for _ in cases]
    errs: list[float] = []
    for _, fn, _ in cases:  # warm-up (numba compile / cache load, OpenCV pools)
        res = fn()
        fn()
        errs.append(float(np.nanmax(np.abs(res.astype(np.float64) - truth64)[valid])))
    for _ in range(repeats):
        for i, (_, fn, _) in enumerate(cases):
            t0 = time.perf_counter()
            fn()
            times[i].append(time.perf_counter() - t0)
    t_ref0 = time.perf_counter()
    ref32 = remapper.apply(image, backend="reference")
    t_ref = time.perf_counter() - t_ref0
    base = _median_ms(times[0])
    rows = []
    for (name, _, nthr), ts, err in zip(cases, times, errs):
        ms = _median_ms(ts)
        rows.append(dict(backend=name, ms=ms, fps=1e3 / ms, ratio=ms / base, max_err_dn=err,
                         runs=len(ts), threads=nthr))
    rows.append(dict(backend="reference → float32 (float64 numpy; 1 run)", ms=t_ref * 1e3,
                     fps=1 / t_ref, ratio=t_ref * 1e3 / base,
                     max_err_dn=float(np.abs(ref32 - truth64)[valid].max()), runs=1, threads=1))
    return rows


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
    lines = ["| backend | ms / frame | frames/s | ratio vs cv2.remap float maps | max abs error vs "
             "float64 reference (DN) | runs | threads |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['backend']} | {r['ms']:.1f} | {r['fps']:.1f} | {r['ratio']:.2f} | "
                     f"{r['max_err_dn']:.3g} | {r['runs']} | {r['threads']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    repeats = int(args[0]) if args else 10
    rows = bench_rectify(repeats)
    print(f"### rectify: 4896x2752 uint16 → 3840x2160, median of {repeats} interleaved runs\n")
    print(format_table(rows))
    st = bench_stream()
    print(f"\nrectify_files on {st['images']} full-size uint16 TIFFs (float32 out), median of "
          f"{st['repeats']}: {st['rectify_files_s']:.2f} s; read → apply → write one after "
          f"another: {st['sequential_s']:.2f} s (disk-bound: writing 33 MB float32 TIFFs)")
    print("\n### cv2.remap limits (measured)\n")
    print("| measurement | value |\n|---|---|")
    for key, val in opencv_limits().items():
        print(f"| {key} | {val} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
