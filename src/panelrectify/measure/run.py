"""The whole luminance measurement: files in → lum.tiff, sigma.tiff, mura.tiff, defects.json, report.

:func:`measure_files` checks every argument and every frame's header before decoding a pixel,
checks the frames themselves (:func:`~panelrectify.measure.frames.prepare`) before computing, and
computes everything before writing; each output is written atomically (temporary file, then
rename). On bad input it raises :class:`~panelrectify.errors.InvalidInputError` and nothing is
written. The report's keys are listed in ``docs/measure.md``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import InvalidInputError
from ..io import read_json
from .defects import DEFECT_KINDS, DefectThresholds, find_defects
from .mura import mura_map, mura_stats
from .result import Measurement
from .stuck import stuck_defects

__all__ = ["measure_files", "measure_arrays", "size_warnings", "REPORT_SCHEMA_VERSION"]

REPORT_SCHEMA_VERSION = 2
MODEL = ("luminance = footprint flux of the (capture - dark) / normalised flat, over |det J| (the "
         "area of the pixel's image), over the flat's level, x flat exposure / exposure "
         "(x the flat source's cd/m^2 when given)")


def _view_mask(calib: Any, camera_shape: tuple[int, int]) -> np.ndarray:
    """Camera pixels inside the image of the panel (the polygon of its mapped border)."""
    import cv2

    hp, wp = calib.compact_map().panel_shape
    n = 64
    xs = np.linspace(0, wp - 1, n)
    ys = np.linspace(0, hp - 1, n)
    border = np.concatenate([
        np.stack([xs, np.zeros(n)], 1), np.stack([np.full(n, wp - 1.0), ys], 1),
        np.stack([xs[::-1], np.full(n, hp - 1.0)], 1), np.stack([np.zeros(n), ys[::-1]], 1),
    ])
    cam = calib.compact_map().points(border)
    cam = cam[np.isfinite(cam).all(axis=1)]
    mask = np.zeros(camera_shape, np.uint8)
    if len(cam) >= 3:
        cv2.fillPoly(mask, [np.rint(cam).astype(np.int32)], 1)
    m = mask.astype(bool)
    return m if m.sum() > 0.05 * m.size else np.ones(camera_shape, bool)


# one BLAS thread: the measurement's products are small, and OpenBLAS's idle threads spin for a
# while after each call, taking a core from the numba kernels that follow (a frame's gathers ran
# 2× slower after a BLAS dot product)
@threadpool_limits.wrap(limits=1, user_api="blas")
def measure_arrays(
    calib: Any,
    captures: Sequence[np.ndarray],
    darks: Sequence[np.ndarray],
    flats: Sequence[np.ndarray],
    *,
    S: int | None = None,
    thresholds: DefectThresholds | None = None,
    names: dict[str, Sequence[str]] | None = None,
    psf: Any = None,
    log: Callable[[str], None] | None = None,
    exposures: Any = None,
    flat_darks: Sequence[np.ndarray] | None = None,
    layout: Any = None,
    color: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    register: bool = True,
    gains: bool = True,
    reference: np.ndarray | None = None,
) -> Measurement:
    """The measurement on arrays, as a :class:`~.result.Measurement` (``luminance``, ``sigma``,
    ``flux``, ``mura``, ``defects``, ``report``, ``psf``).

    ``luminance``, ``sigma``, ``mura`` float32 ``(H_panel, W_panel)``, NaN where not measured:
    the luminance relative to the flat source, or cd/m² with ``exposures.flat_luminance``
    (:mod:`.photometry`); ``flux`` the estimator's footprint flux it came from (DN of the
    flat-divided captures); ``defects`` the list of ``defects.json``; ``report`` the JSON-able
    report. ``exposures``: a :class:`~.photometry.Exposures`; ``flat_darks``: darks at the flats'
    exposure (default ``darks``). ``layout`` (a :class:`~panelrectify.layout.Layout` or its name)
    and ``color``: the captures light the sub-pixels of one colour (``pattern --color --layout``);
    each is measured at its own position, NaN where a pixel has none of that colour, and its
    defects carry ``"color"``. ``progress``: called as ``progress(done, total)`` after each step
    of the estimator (a frame, or a stripe of the full-field solve). Sparse frames are registered
    to the calibration (``register``, :mod:`.register`) and their gains divided out (``gains``,
    :mod:`.gains`; ``reference``: frame (0, 0) taken again after the last, for gains in time).
    """
    from .estimate import measure_full, measure_sparse
    from .checks import check_capture_set, check_result
    from .frames import frame_namer, prepare_frames
    from .line import gain_step
    from .photometry import Exposures, check_flat_darks, to_luminance

    th = DefectThresholds() if thresholds is None else thresholds
    ex = Exposures() if exposures is None else exposures
    check_flat_darks(ex, flat_darks is not None)
    say = log or (lambda s: None)
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    cam_shape = tuple(calib.camera_shape)
    lay, sub = _subpixels(layout, color, S, calib)
    view = _view_mask(calib, cam_shape)
    clipped: list[np.ndarray] = []
    corrected, noise, finfo = prepare_frames(captures, darks, flats, S=S, camera_shape=cam_shape, view=view,
                                             names=names, flat_darks=flat_darks, clipped_out=clipped)
    t["prepare_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    reg, line, warn = (None, {}, []) if S is None else _registration(calib, corrected, S, sub, register)
    t["register_s"] = time.perf_counter() - t1
    checks = check_capture_set(corrected, S, calib, frame_namer(names), sub,
                               warp=None if reg is None else reg.common_warp)
    say(f"frames: gain {noise.gain:.4f} DN/e-, read noise {noise.read_dn:.2f} DN, "
        f"{finfo['hot_pixels']} hot pixels")
    t1 = time.perf_counter()
    if S is None and reference is not None:
        raise InvalidInputError("--reference is a sparse frame (0, 0) taken again; it goes with --sparse S")
    if S is not None:
        res = measure_sparse(calib, corrected, S, noise, psf=psf, subpixel=sub, progress=progress,
                             registration=reg, clipped=clipped if any(len(c) for c in clipped) else None)
        est_name = "weighted least squares over footprints (measure/estimate.py measure_sparse)"
        t2 = time.perf_counter()
        ref = None if reference is None else (corrected[0], _reference(reference, darks, noise, cam_shape), view)
        res.flux, res.sigma, line["frame_gains"], w2 = gain_step(res.flux, res.sigma, S, enabled=gains,
                                                                 reference=ref)
        warn += w2
        t["frame_gains_s"] = time.perf_counter() - t2
    else:
        res = measure_full(calib, corrected[0], noise, psf=psf, subpixel=sub, progress=progress)
        est_name = ("regularised deconvolution over footprints (measure/estimate.py "
                    f"measure_full; PSF {'given' if psf is not None else 'generic guess'})")
    t["estimate_s"] = time.perf_counter() - t1 - t.get("frame_gains_s", 0.0)
    t2 = time.perf_counter()
    flux = np.asarray(res.flux, np.float32)
    area = calib.compact_map().area_map()
    if sub is not None:  # a sub-pixel's light is its drive x the camera area at its own position
        from .footprint import at_subpixels

        area = at_subpixels(area, sub)
    lum, sigma, scale = to_luminance(flux, np.where(np.isfinite(flux), res.sigma, np.nan), area,
                                     finfo["flat_mean_dn"], ex)
    t["luminance_s"] = time.perf_counter() - t2
    t2 = time.perf_counter()
    if S is None:  # each candidate solved again without the smoothness (measure/refit.py)
        from .refit import full_field_defects

        defects = full_field_defects(lum, sigma, res, th)
    else:
        defects = find_defects(lum, thresholds=th, sigma=sigma)
    defects, spoiled = stuck_defects(defects, res, lum, th)
    if lay is not None:
        defects = [{**d, "color": color.upper()} for d in defects]
    mura = mura_map(lum, defects=defects, window=th.window)
    mstats = mura_stats(lum, mura, defects=defects, window=th.window)
    check_result(lum, sigma, float(mstats.get("uniformity", float("nan"))), len(defects))
    t["defects_mura_s"] = time.perf_counter() - t2
    report, ok, in_view = _report(calib, res, flux, lum, sigma, area, scale, defects, mstats, t, S=S, ex=ex,
                                  finfo=finfo, noise=noise, checks=checks, th=th, est_name=est_name,
                                  lay=lay, color=color, cam_shape=cam_shape)
    report.update(line)
    report["warnings"] = warn + report["warnings"]
    report.update(spoiled)
    if len(spoiled["stuck"]["pixels"]):
        say(f"stuck pixels: {len(spoiled['stuck']['pixels'])} (lit in every frame), "
            f"{spoiled['stuck']['n_masked']} neighbours masked")
    if lay is not None:
        report["warnings"] += size_warnings(lay, color)
    counts = report["defects"]["counts"]
    say(f"measured {ok.sum()} of {int(in_view.sum())} panel pixels in view "
        f"({100 * report['coverage']['fraction']:.2f} %), defects {counts}, "
        f"uniformity {mstats.get('uniformity', float('nan')):.4f}")
    return Measurement(lum, mura, tuple(defects), report, sigma=sigma, flux=flux, psf=res.psf)


def _report(calib: Any, res: Any, flux: np.ndarray, lum: np.ndarray, sigma: np.ndarray, area: np.ndarray,
            scale: float, defects: list[dict[str, Any]], mstats: dict[str, Any], t: dict[str, float], *,
            S: int | None, ex: Any, finfo: dict[str, Any], noise: Any, checks: Any, th: DefectThresholds,
            est_name: str, lay: Any, color: str | None,
            cam_shape: tuple[int, ...]) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """``measure.json``'s content, with the measured-and-in-view mask and the in-view mask."""
    from .photometry import area_summary

    in_view = calib.compact_map().spans.mask()
    measured = np.isfinite(lum)
    counts = {k: sum(1 for d in defects if d["kind"] == k) for k in (*DEFECT_KINDS, *(("suspect",) if S is None else ()))}
    psf = {**res.psf.to_dict(), "centre_offset_px": _psf_centre(res.psf)}
    warnings = []
    if psf["centre_offset_px"] > MAX_PSF_OFFSET:
        warnings.append(
            f"the pixel PSF estimated from the frames is centred {psf['centre_offset_px']:.2f} camera px "
            f"from where the calibration puts the pixels (at most {MAX_PSF_OFFSET:g} expected): a colour panel "
            f"measured without --layout or with the wrong one, or a rig moved since the calibration?")
    ok = measured & in_view
    report = {
        "schema_version": REPORT_SCHEMA_VERSION,
        "mode": "sparse" if S is not None else "full",
        "S": S,
        "unit": ex.unit,
        "photometry": {
            "model": MODEL,
            **ex.to_dict(),
            "exposure_ratio_flat_over_captures": ex.ratio,
            "flat_level_dn": finfo["flat_mean_dn"],
            "scale_per_dn": scale,
            "area_px2_per_panel_px": area_summary(area, ok),
        },
        "estimator": est_name,
        "layout": None if lay is None else {"color": color.upper(), **lay.to_dict()},
        "panel_shape": list(flux.shape),
        "camera_shape": list(cam_shape),
        "noise": {"gain_dn_per_e": noise.gain, "read_dn": noise.read_dn},
        "frames": {**finfo, "checks": checks},
        "psf": psf,
        "estimator_info": res.info,
        "coverage": {
            "in_view": int(in_view.sum()),
            "measured": int(ok.sum()),
            "fraction": float(ok.sum() / max(int(in_view.sum()), 1)),
            "panel_pixels": int(flux.size),
        },
        "luminance": {
            "median": float(np.median(lum[measured])) if measured.any() else None,
            "median_rel_sigma": float(np.median(sigma[measured] / lum[measured])) if measured.any() else None,
        },
        "flux": {"median_dn": float(np.median(flux[measured])) if measured.any() else None},
        "defects": {"thresholds": th.to_dict(), "counts": counts, "total": len(defects),
                    "reference": f"median of the {th.window}x{th.window} measured neighbours"},
        "mura": {**mstats, "map": "low-frequency luminance / panel mean, Gaussian sigma 8 panel px"},
        "timings": t,
        "warnings": warnings,
    }
    return report, ok, in_view


#: the estimated pixel PSF's centroid may lie this far (camera px) from the footprints' centres
#: before the measurement warns (right geometry: under 0.001 px on the simulator; a stripe
#: panel's red measured at the pixel centres: 0.31 px)
MAX_PSF_OFFSET = 0.1


def _registration(calib: Any, corrected: list[np.ndarray], S: int, sub: Any, enabled: bool
                  ) -> tuple[Any, dict[str, Any], list[str]]:
    """The sparse frames' registration (or None), the report's ``registration`` entry, warnings."""
    from .line import registration_step

    reg, entry, warn = registration_step(calib, corrected, S, sub, enabled)
    return reg, {"registration": entry}, warn


def _reference(reference: np.ndarray, darks: Sequence[np.ndarray], noise: Any,
               cam_shape: tuple[int, ...]) -> np.ndarray:
    """The reference capture, dark-subtracted and flat-divided like the captures."""
    from .frames import average, check_frame_set

    check_frame_set((("captures", [reference]), ("darks", list(darks))), cam_shape,
                    lambda role, k: "the --reference capture" if role == "captures" else f"dark {k}")
    return ((np.asarray(reference, np.float32) - average(darks)) / noise.flat).astype(np.float32)


def _subpixels(layout: Any, color: str | None, S: int | None, calib: Any) -> tuple[Any, Any]:
    """The layout and one colour's sub-pixel geometry (or ``(None, None)``); refuses a colour without
    a layout and the reverse, and a sparse step some of whose frames light no sub-pixel of it."""
    lay, c = _layout_and_color(layout, color, S)
    return (None, None) if lay is None else (lay, lay.geometry(c, calib.compact_map().panel_shape))


def _check_step(lay: Any, c: str, S: int | None) -> None:
    """Refuse a sparse step one of whose frames lights no sub-pixel of ``c`` (nothing to measure
    there, and nothing to estimate that colour's PSF from), naming the steps that work."""
    from .patterns import working_steps

    empty = [] if S is None else lay.phases_without(c, S)
    if empty:
        frames = ", ".join(f"({dy}, {dx})" for dy, dx in empty)
        raise InvalidInputError(
            f"--sparse {S} with {c} of layout {lay.name!r}: frames (DY, DX) = {frames} light no {c} "
            f"sub-pixel; steps that work for {c}: {', '.join(map(str, working_steps(lay, c))) or 'none'}")


def size_warnings(lay: Any, color: str) -> list[str]:
    """A warning where one colour's sub-pixels come in several emitting sizes: the estimator fits one
    PSF per colour (its sub-pixel's size folded in), which then fits none of them exactly."""
    sizes = sorted({(s.w, s.h) for s in lay.of(color).values()})
    if len(sizes) < 2:
        return []
    return [f"the {color.upper()} sub-pixels of layout {lay.name!r} come in {len(sizes)} emitting sizes "
            f"({', '.join(f'{w:g}x{h:g}' for w, h in sizes)} pitches); measure estimates one PSF per colour, "
            f"so each size's luminance is biased (a 0.9x0.4 and a 0.3x0.3 blue: 2.2x the noise floor "
            f"instead of 1.07x with one size)"]


def _psf_centre(psf: Any) -> float:
    """The largest distance (camera px) of the estimated pixel PSF's centroid from its footprint's
    centre over the field: about 0 where every footprint sits where its light is."""
    try:
        m = np.asarray(psf.moments(psf.node_xy()))
        return float(np.max(np.hypot(m[:, 0], m[:, 1])))
    except Exception:  # noqa: BLE001 - a PSF without moments: no figure
        return float("nan")


def _layout_and_color(layout: Any, color: str | None, S: int | None) -> tuple[Any, str | None]:
    """The layout (loaded) and the colour (checked), or ``(None, None)``; a step that lights no
    sub-pixel of the colour refused."""
    if layout is None and color is None:
        return None, None
    from ..layout import Layout, check_color, load_layout

    if layout is None or color is None:
        raise InvalidInputError("--layout and --color go together: the captures light one colour's "
                                "sub-pixels of a layout (pattern --sparse S --color C --layout L)")
    layout = layout if isinstance(layout, Layout) else load_layout(layout)
    color = check_color(color)
    _check_step(layout, color, S)
    return layout, color


def _check_outputs(outputs: dict[str, str | os.PathLike[str] | None], inputs: Sequence[str]) -> None:
    """Every output checked before any frame is read (:func:`~panelrectify.io.check_output_paths`):
    its suffix, an existing folder, not a folder itself, not an input (by any name or link), no
    two the same."""
    from ..io import check_output_paths

    tiff, js = (".tif", ".tiff"), (".json",)
    flag = {"output": ("-o", tiff), "sigma": ("--sigma", tiff), "mura": ("--mura", tiff),
            "defects": ("--defects", js), "report": ("--json", js)}
    check_output_paths({flag[k][0]: (p, flag[k][1]) for k, p in outputs.items()}, inputs=inputs)


def _load_psf(path: str | os.PathLike[str]) -> Any:
    from .psf import PixelPSF

    p = Path(path)
    d = read_json(p, "--psf")
    if isinstance(d, dict) and isinstance(d.get("psf"), dict):
        d = d["psf"]
    try:
        return PixelPSF.from_dict(d)
    except InvalidInputError as exc:
        raise InvalidInputError(
            f"--psf {str(p)!r}: {exc}; give the --report of a sparse measurement of this rig"
        ) from None


def measure_files(
    calib_path: str | os.PathLike[str],
    captures: Sequence[str | os.PathLike[str]],
    *,
    darks: Sequence[str | os.PathLike[str]],
    flats: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    S: int | None = None,
    sigma: str | os.PathLike[str] | None = None,
    mura: str | os.PathLike[str] | None = None,
    defects: str | os.PathLike[str] | None = None,
    report: str | os.PathLike[str] | None = None,
    thresholds: DefectThresholds | None = None,
    psf: str | os.PathLike[str] | None = None,
    log: Callable[[str], None] | None = None,
    loaded: Any = None,
    exposures: Any = None,
    flat_darks: Sequence[str | os.PathLike[str]] | None = None,
    layout: Any = None,
    color: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    register: bool = True,
    gains: bool = True,
    reference: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """``panelrectify measure``: read, check, measure, write. Returns the report.

    ``output`` gets the luminance (:mod:`.photometry`; ``exposures`` an
    :class:`~.photometry.Exposures`: the captures' and flats' exposure, the flat source's cd/m²);
    ``flat_darks``: dark frames at the flats' exposure (default ``darks``); ``progress``: as
    :func:`measure_arrays` takes it.

    ``psf``: a JSON file holding a pixel PSF — the report of an earlier (sparse) measurement of
    this rig, or a ``PixelPSF.to_dict()`` — used instead of estimating one (the full-field mode
    has no isolated pixel to estimate it from). ``loaded``: ``calib_path`` already loaded (a
    :class:`~panelrectify.calibration.Calibration`, e.g. a batch worker's cached one), not loaded
    again. ``layout``, ``color``: one colour's sub-pixels; ``register``, ``gains``: the
    registration and frame gains of sparse frames; ``reference``: the file of frame (0, 0) taken
    again after the last (:func:`measure_arrays`).

    Raises
    ------
    InvalidInputError, CalibrationFileError
        Before anything is written: bad paths or outputs, frames of another size or camera, the
        wrong number of captures for ``S``, NaN pixels, a flat with zeros or saturation, darks
        brighter than the captures.
    """
    from ..calibrate.calibration import Calibration
    from ..io import atomic_paths, write_image
    from .frames import check_counts, load_frames

    t0 = time.perf_counter()
    captures, darks, flats = [str(p) for p in captures], [str(p) for p in darks], [str(p) for p in flats]
    fdarks = None if flat_darks is None else [str(p) for p in flat_darks]
    check_counts(S, len(captures), len(darks))
    if fdarks is not None and not fdarks:
        raise InvalidInputError("--flat-dark was given without files; give the darks taken at the "
                                "flats' exposure, or leave it out to use --dark")
    if exposures is not None:  # before any frame is read
        from .photometry import check_flat_darks

        check_flat_darks(exposures, fdarks is not None)
    if len(flats) < 2:
        raise InvalidInputError(
            f"measure needs at least 2 flat frames (--flat; the gain comes from their difference), "
            f"got {len(flats)}"
        )
    _check_outputs({"output": output, "sigma": sigma, "mura": mura, "defects": defects, "report": report},
                   [*captures, *darks, *flats, *(fdarks or []), str(calib_path),
                    *([str(psf)] if psf else []), *([str(reference)] if reference else []),
                    *([str(layout)] if isinstance(layout, (str, os.PathLike)) and Path(layout).is_file() else [])])
    if reference is not None and S is None:
        raise InvalidInputError("--reference is a sparse frame (0, 0) taken again; it goes with --sparse S")
    psf_obj = _load_psf(psf) if psf is not None else None
    layout, color = _layout_and_color(layout, color, S)  # checked before any frame is read
    calib = loaded if isinstance(loaded, Calibration) else Calibration.load(calib_path)
    if calib.spec.unit != "px":
        raise InvalidInputError(
            f"{calib_path} is a calibration of a printed target; luminance is measured on a display"
        )
    cam = tuple(calib.camera_shape)
    cap_a = load_frames(captures, camera_shape=cam, what="capture")
    dark_a = load_frames(darks, camera_shape=cam, what="dark")
    flat_a = load_frames(flats, camera_shape=cam, what="flat")
    fdark_a = None if fdarks is None else load_frames(fdarks, camera_shape=cam, what="flat dark")
    ref_a = None if reference is None else load_frames([reference], camera_shape=cam, what="reference")[0]
    t_read = time.perf_counter() - t0
    out = measure_arrays(calib, cap_a, dark_a, flat_a, S=S, thresholds=thresholds,
                         names={"captures": captures, "darks": darks, "flats": flats,
                                "flat_darks": fdarks or []}, psf=psf_obj,
                         log=log, exposures=exposures, flat_darks=fdark_a, layout=layout, color=color,
                         progress=progress, register=register, gains=gains, reference=ref_a)
    rep = out.report
    rep["inputs"] = {"calibration": str(calib_path), "captures": captures, "darks": darks, "flats": flats,
                     "flat_darks": fdarks, "reference": None if reference is None else str(reference)}
    rep["outputs"] = {k: (str(v) if v is not None else None) for k, v in
                      dict(lum=output, sigma=sigma, mura=mura, defects=defects, report=report).items()}
    t1 = time.perf_counter()
    targets = {k: v for k, v in dict(lum=output, sigma=sigma, mura=mura, defects=defects, report=report).items()
               if v is not None}
    with atomic_paths(list(targets.values())) as staged:  # all outputs or none, never a mixed set
        tmp = dict(zip(targets, staged))
        for key, arr in (("lum", out.luminance), ("sigma", out.sigma), ("mura", out.mura)):
            if key in tmp:
                write_image(tmp[key], arr)
        if "defects" in tmp:
            tmp["defects"].write_bytes((json.dumps(list(out.defects), indent=1) + "\n").encode())
        rep["timings"]["read_s"] = t_read
        rep["timings"]["write_s"] = time.perf_counter() - t1
        rep["timings"]["total_s"] = time.perf_counter() - t0
        if "report" in tmp:
            tmp["report"].write_bytes((json.dumps(rep, indent=2, allow_nan=True) + "\n").encode())
    return rep
