"""Compile every numba kernel into the on-disk cache on tiny inputs (``make install`` runs this).

numba compiles on first use and caches the machine code beside the source (``__pycache__``,
``cache=True``); a cache entry is per argument type signature, so this runs the public API with
every dtype and layout that the CLI, the demo and the tests use: simulation, detection and every
calibration method, the models' dense maps, the compact and dense rectify kernels for uint8,
uint16 and float32 images, mono and colour, float32 and uint16 out, the de-Mura apply kernels
(per pixel and per block, uint8, uint16 and float32 drives), the evaluation and the measurement
(sparse frames with a drift and stuck pixels, one colour of a layout, the full field with the
generic PSF and with a sparse one). The parts run in three processes (numba compiles on one core). ``NUMBA_DEBUG_CACHE=1`` on a later run shows
the cache being loaded and nothing saved.

Usage: ``python -m panelrectify._warm [--part detect|rectify|measure]``.
"""

from __future__ import annotations

import subprocess
import sys
import time

PARTS = ("detect", "rectify", "measure")


def _small():
    from .pattern import DotGridSpec
    from .simulate import preset_rig

    return DotGridSpec.for_panel(width=960, height=540, pitch=40, dot=3), preset_rig("paper", scale=0.25)


def warm_detect() -> None:
    """Simulation, detection (uint8, uint16, float32, float64 captures), every method, the demo."""
    import numpy as np

    from .calibrate.calibration import METHODS, Calibration
    from .evaluation.paper import evaluate
    from .pattern import render_pattern
    from .simulate import simulate_capture

    spec, rig = _small()
    cap = simulate_capture(render_pattern(spec), rig, seed=0)
    _warm_subpixels(rig)
    rig.inverse(rig(spec.dot_centers()[:3]))
    img = cap.image
    for method in METHODS:
        Calibration.from_capture(img, spec, method=method)
    Calibration.from_capture(img, spec, method="guided", centroid="weighted")
    for other in (img.astype(np.float32), img.astype(np.float64), (img >> 4).astype(np.uint8)):
        Calibration.from_capture(other, spec, method="guided")
    evaluate(lens="barrel", scale=0.5)  # the demo (full size) and tests/evaluation/test_paper.py


def _warm_subpixels(rig) -> None:
    """The sub-pixel splat of colour sets (``simulate --layout L --color C``)."""
    import numpy as np

    from .layout import BUILTIN_LAYOUTS
    from .simulate import simulate_capture

    one = np.zeros(rig.panel_shape)
    one[100, 200] = 1.0
    simulate_capture(one, rig, seed=0, layout=BUILTIN_LAYOUTS["rgb-stripe"], color="R")


def warm_rectify() -> None:
    """Compact and dense rectify kernels for every image dtype, mono and colour, both outputs;
    the dense maps of the models (float32 and float64); the de-Mura apply kernels."""
    import numpy as np

    from .mapping import CellBilinearMap, SmoothMap
    from .rectify import Remapper, compact_map

    spec, rig = _small()
    cam = rig(spec.dot_centers()).reshape(spec.rows, spec.cols, 2)
    rng = np.random.default_rng(0)
    images = []
    for channels in (0, 3):
        shape = rig.camera_shape + ((channels,) if channels else ())
        base = rng.random(shape) * 4095
        images += [base.astype(np.uint16), (base / 16).astype(np.uint8), base.astype(np.float32)]
    for model in (SmoothMap.from_estimate(spec, cam), CellBilinearMap.from_estimate(spec, cam)):
        for dt in (np.float32, np.float64):
            model.dense_map(spec.panel_shape, dtype=dt)
        cm = compact_map(model, spec, rig.camera_shape)
        for dt in (np.float32, np.float64):
            cm.dense_map(dtype=dt)
        mx, my, valid = cm.dense_map()
        rem = Remapper(mx, my, valid, rig.camera_shape)
        for img in images:
            for out in (np.float32, np.uint16):
                cm.apply(img, dtype=out)
                rem.apply(img, dtype=out)
    warm_demura()
    warm_register()


def warm_register() -> None:
    """The sparse frames' registration kernel (one anchor of a tiny frame)."""
    import numpy as np

    from .measure.register import anchor_offsets

    frame = np.ones((12, 12), np.float32)
    pos = np.full((1, 9, 2), 6.0)
    out = np.empty((1, 6))
    anchor_offsets(frame, pos, np.ones((1, 9), np.bool_), np.zeros((1, 2)), 2, 2, out)


def warm_demura() -> None:
    """De-Mura apply: the per-pixel and the block kernel for uint8, uint16 and float32 drives."""
    import numpy as np

    from .demura.apply import Compensator

    planes = np.zeros((2, 4, 6), np.float32)
    for block in (1, 2):
        comp = Compensator([64.0, 192.0], planes, block=block)
        shape = (4 * block, 6 * block)
        for drive, in_max in ((np.zeros(shape, np.uint8), None), (np.zeros(shape, np.uint16), None),
                              (np.zeros(shape, np.float32), 1.0)):
            comp(drive, in_max=in_max)


def warm_measure() -> None:
    """``measure`` on small simulated sets of uint16 frames: sparse (S = 3, the rig moved, two
    pixels stuck on), one colour of a layout, the full field with the generic PSF and a sparse one."""
    from .calibrate.calibration import Calibration
    from .layout import load_layout
    from .measure.run import measure_arrays
    from .simulate import preset_rig
    from .simulate.frames import simulate_measurement_set
    from .simulate.line import LineConditions

    rig = preset_rig("paper", scale=0.2)
    psf = None
    for S, kw in ((3, dict(conditions=LineConditions(drift=(0.3, -0.2, 0.01)), stuck=2)),
                  (3, dict(layout=load_layout("pentile-rgbg"), color="R")), (None, {}), (None, {"psf": 1})):
        sim = {k: v for k, v in kw.items() if k != "psf"}
        ms = simulate_measurement_set(rig, S=S, n_dark=2, n_flat=2, seed=0, **sim)
        calib = Calibration.from_capture(ms.dots.image, ms.spec)
        out = measure_arrays(calib, [c.image for c in ms.captures], [d.image for d in ms.darks],
                             [f.image for f in ms.flats], S=S, psf=psf if "psf" in kw else None,
                             flat_darks=[d.image for d in ms.flat_darks] or None,
                             layout=kw.get("layout"), color=kw.get("color"))
        if S is not None and "layout" not in kw:
            psf = out.psf


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["--part"] and len(args) == 2 and args[1] in PARTS:
        {"detect": warm_detect, "rectify": warm_rectify, "measure": warm_measure}[args[1]]()
        return 0
    if args:
        print(f"usage: python -m panelrectify._warm [--part {'|'.join(PARTS)}], got {args}",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "panelrectify._warm", "--part", p])
             for p in PARTS]
    codes = [p.wait() for p in procs]
    print(f"numba kernels compiled into the cache in {time.perf_counter() - t0:.0f} s")
    return max(codes)


if __name__ == "__main__":
    raise SystemExit(main())
