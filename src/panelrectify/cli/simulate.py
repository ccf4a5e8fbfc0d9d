"""``panelrectify simulate``: render a pattern (or any panel image) as a raw capture, with the truth map.

:func:`run` raises :class:`~panelrectify.errors.PanelRectifyError` subclasses for user errors (the
CLI turns them into one line on stderr).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


from ..errors import InvalidInputError

__all__ = ["add_arguments", "run"]

_LENSES = ("paper", "barrel", "mustache", "fisheye", "fisheye-wide", "ideal")  # simulate.PRESETS
# CLI flag → Rig field
_RIG_FLAGS = {
    "k1": "k1",
    "k2": "k2",
    "k3": "k3",
    "p1": "p1",
    "p2": "p2",
    "rotation_deg": "rotation_deg",
    "shift_x": "shift_x",
    "shift_y": "shift_y",
    "tilt_deg": "tilt_deg",
    "ripple": "ripple",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``simulate`` options to ``parser``."""
    io = parser.add_argument_group("input and output")
    io.add_argument("--pattern", metavar="DIR/pattern.json",
                    help="pattern spec (JSON, or a folder holding pattern.json) to display")
    io.add_argument("--image", metavar="PANEL.png",
                    help="display this panel image instead of the pattern (e.g. a photo for PSNR "
                         "tests); it must have the rig's panel size")
    io.add_argument("-o", "--output", metavar="capture.tiff",
                    help="where to write the 16-bit capture (.tiff or .png); required unless "
                         "--measure-set")
    io.add_argument("--truth", metavar="truth.npz",
                    help="where to write the ground truth (map_x, map_y float64 and metadata)")
    io.add_argument("--seed", type=int, default=0, help="random seed (default 0)")

    ms = parser.add_argument_group("luminance measurement set")
    ms.add_argument("--measure-set", metavar="DIR",
                    help="write a whole simulated luminance measurement to DIR: pattern.json + "
                         "dots.tiff, sparse.json + sparse-S-DY-DX.tiff (or full.tiff), dark-K.tiff, "
                         "flat-K.tiff and truth.npz (luminance truth and defects)")
    ms.add_argument("--sparse", type=int, default=3, metavar="S", help="sparse step (default 3)")
    ms.add_argument("--full", action="store_true", help="one full-field capture instead of sparse")
    ms.add_argument("--darks", type=int, default=2, metavar="N", help="dark frames (default 2)")
    ms.add_argument("--flats", type=int, default=4, metavar="N", help="flat frames (default 4)")
    ms.add_argument("--levels", metavar="G1,G2,...",
                    help="measure the panel at these drive levels (ints 1..255, increasing): one dot "
                         "capture and one set of flats in DIR, per level DIR/level-GGG/ with its "
                         "sparse captures, darks and measure-set.json at its own exposure")
    ms.add_argument("--panel-seed", type=int, default=None, metavar="N",
                    help="with --levels: seed of the panel (default --seed), to measure the same panel "
                         "again with new noise")
    ms.add_argument("--drive", metavar="DIR2",
                    help="with --levels: the panel shows DIR2/level-GGG.tiff (float32 drive levels "
                         "0..255, panel-sized; or an 8/16-bit .png) at each level instead of the "
                         "uniform level: a compensated drive")
    ms.add_argument("--stuck", type=int, default=0, metavar="N",
                    help="N panel pixels stuck on: lit in every capture (default 0); listed in truth.npz "
                         "as bright defects and stuck_xy")
    ms.add_argument("--stuck-level", type=float, default=10.0, metavar="X",
                    help="a stuck pixel's light, times its neighbours' (default 10: it clips at the set's exposure)")
    ms.add_argument("--layout", metavar="L", default=None,
                    help="with --color: the panel's sub-pixel layout, a built-in name (rgb-stripe, bgr-stripe, "
                         "pentile-rgbg, diamond) or a layout JSON file; the set lights the sub-pixels of one "
                         "colour (sparse-S-DY-DX-C.tiff), the dot pattern stays white")
    ms.add_argument("--color", metavar="C", default=None,
                    help="with --layout: the colour the set's captures light, R, G or B")

    ln = parser.add_argument_group("production line (with --measure-set, sparse)")
    ln.add_argument("--drift", metavar="DX,DY[,DEG]", default=None,
                    help="the rig moved between the dot capture and the sparse frames: the panel centre's "
                         "image by DX, DY camera px, the panel turned by DEG degrees (default: none)")
    ln.add_argument("--drift-step", metavar="DX,DY[,DEG]", default=None,
                    help="and further by this per frame, a rig warming up (default: none)")
    ln.add_argument("--frame-gain-sigma", type=float, default=None, metavar="F",
                    help="the panel's light varies from frame to frame by F (1-sigma, e.g. 0.004; default 0)")
    ln.add_argument("--frame-gain-step", type=float, default=None, metavar="F",
                    help="and drifts by F per frame (default 0)")
    ln.add_argument("--reference", action="store_true",
                    help="also take frame (0, 0) again after the last: reference.tiff (measure --reference)")
    lens = parser.add_argument_group(
        "rig (geometry)", "Each option below replaces one value of the --lens preset; without it the "
        "preset's value holds (per preset in the help; lengths in camera px of the scaled rig).")
    lens.add_argument("--lens", choices=_LENSES, default="paper", help="rig preset (default paper)")
    lens.add_argument("--scale", type=float, default=1.0,
                      help="shrink camera and panel together, e.g. 0.25: a 1224x688 camera on a "
                           "960x540 panel (default 1: 4896x2752 on 3840x2160)")
    for flag in ("k1", "k2", "k3", "p1", "p2"):
        lens.add_argument(f"--{flag}", type=float, metavar="X",
                          help=f"the lens's {flag} (OpenCV model; default {_preset_values(flag)})")
    lens.add_argument("--rotation-deg", type=float, metavar="DEG",
                      help=f"rotation of the panel about the optical axis, degrees (default "
                           f"{_preset_values('rotation_deg')})")
    lens.add_argument("--shift-x", type=float, metavar="PX",
                      help=f"panel centre shift x, camera px (default {_preset_values('shift_x', True)})")
    lens.add_argument("--shift-y", type=float, metavar="PX",
                      help=f"panel centre shift y, camera px (default {_preset_values('shift_y', True)})")
    lens.add_argument("--tilt-deg", type=float, metavar="DEG",
                      help=f"panel tilt out of the fronto-parallel pose, degrees (default "
                           f"{_preset_values('tilt_deg')})")
    lens.add_argument("--ripple", type=float, metavar="PX",
                      help=f"amplitude of the lens's sinusoidal irregularity, camera px (default "
                           f"{_preset_values('ripple')})")

    d = parser.add_argument_group("defects")
    d.add_argument("--missing-dots", type=float, default=0.0, metavar="FRACTION",
                   help="fraction of dots to leave out (default 0)")
    d.add_argument("--dust", type=int, default=0, metavar="N", help="dust blobs on the sensor (default 0)")
    d.add_argument("--hot-pixels", type=int, default=0, metavar="N", help="hot pixels (default 0)")
    d.add_argument("--particles", type=int, default=0, metavar="N",
                   help="bright particles on the panel, between the dots (default 0)")
    d.add_argument("--saturated-dots", type=int, default=0, metavar="N",
                   help="dots shown much brighter (they saturate) (default 0)")

    ph = parser.add_argument_group("photometry")
    ph.add_argument("--full-well", type=float, metavar="E", help="full well, electrons (default 10000)")
    ph.add_argument("--vignetting", type=float, metavar="F",
                    help="fall-off at the frame corners, 0..0.95 (default 0.55)")
    ph.add_argument("--no-noise", action="store_true", help="no shot or read noise")


def _preset_values(field: str, scaled: bool = False) -> str:
    """The presets' values of a :class:`~panelrectify.simulate.Rig` field, for the help: "the
    preset's: paper -0.0196, barrel -0.56, mustache -0.3, others 0"."""
    from collections import Counter

    from ..simulate.geometry import PRESETS, Rig

    base = getattr(Rig(), field)
    vals = {name: PRESETS[name].get(field, base) for name in _LENSES}
    common = Counter(vals.values()).most_common(1)[0][0]
    odd = [f"{name} {v:g}" for name, v in vals.items() if v != common]
    text = f"{', '.join(odd)}, others {common:g}" if odd else f"{common:g} in every preset"
    return f"the preset's: {text}" + (" (at --scale 1; times the scale)" if scaled else "")


def _load_spec(path: str):  # -> DotGridSpec
    from ..pattern import DotGridSpec

    return DotGridSpec.load(_spec_path(path))


def _spec_path(path: str) -> Path:
    p = Path(path)
    return p / "pattern.json" if p.is_dir() else p


def run(args: argparse.Namespace) -> int:
    """Run ``panelrectify simulate``; returns 0, raises PanelRectifyError on user errors."""
    from ..io import atomic_paths, check_output_paths, read_image, write_image
    from ..simulate.defects import Defects
    from ..simulate.render import Photometry, render_dot_capture, simulate_capture

    if getattr(args, "measure_set", None) is not None:
        return _run_measure_set(args)
    for flag in ("levels", "panel_seed", "drive", "drift", "drift_step", "frame_gain_sigma", "frame_gain_step"):
        if getattr(args, flag, None) is not None:
            raise InvalidInputError(f"--{flag.replace('_', '-')} applies to --measure-set DIR only")
    if getattr(args, "layout", None) is not None or getattr(args, "color", None) is not None:
        raise InvalidInputError("--layout and --color apply to --measure-set DIR only")
    if getattr(args, "reference", False):
        raise InvalidInputError("--reference applies to --measure-set DIR only")
    if args.output is None:
        raise InvalidInputError("simulate needs -o capture.tiff (or --measure-set DIR)")
    if args.pattern is None and args.image is None:
        raise InvalidInputError("simulate needs --pattern DIR/pattern.json or --image PANEL.png")
    inputs = [q for q in (args.image, args.pattern and _spec_path(args.pattern)) if q]
    outs = check_output_paths({"-o": (args.output, (".tif", ".tiff", ".png")),
                               "--truth": (args.truth, (".npz",))}, inputs=inputs)
    rig, ph_kw = _rig_and_photometry(args)
    photometry = Photometry(**ph_kw)
    defects = Defects(
        missing_dots=args.missing_dots,
        dust=args.dust,
        hot_pixels=args.hot_pixels,
        particles=args.particles,
        saturated_dots=args.saturated_dots,
    )
    spec = _load_spec(args.pattern) if args.pattern is not None else None
    if spec is not None and spec.unit == "px" and spec.panel_shape != rig.panel_shape:
        sh, sw = spec.panel_shape
        rh, rw = rig.panel_shape
        raise InvalidInputError(
            f"--pattern {args.pattern} is for a {sw}x{sh} px panel but the {args.lens!r} rig at "
            f"--scale {args.scale:g} has a {rw}x{rh} px panel; make the pattern for that size or "
            f"change --scale"
        )
    kw = dict(seed=args.seed, photometry=photometry, defects=defects, noise=not args.no_noise)
    if args.image is not None:
        if defects.needs_spec():
            raise InvalidInputError(
                "--missing-dots and --saturated-dots act on the dot pattern; they cannot be "
                "combined with --image"
            )
        panel = read_image(args.image)
        if panel.shape != rig.panel_shape:
            rh, rw = rig.panel_shape
            raise InvalidInputError(
                f"--image {args.image} is {panel.shape[1]}x{panel.shape[0]} px but the rig's panel "
                f"is {rw}x{rh} px; resize the image or change --scale"
            )
        cap = simulate_capture(panel, rig, spec=spec, **kw)
    else:
        cap = render_dot_capture(spec, rig, **kw)

    from ..simulate.truthfile import save_truth

    with atomic_paths(list(outs.values())) as staged:  # the capture and its truth, both or neither
        write_image(staged[0], cap.image)
        if args.truth is not None:
            save_truth(staged[1], cap)
    n = {k: len(v) for k, v in cap.defects_applied.items()
         if len(v) and k not in ("hot_pixel_dn", "particles_panel")}
    h, w = cap.image.shape
    print(
        f"wrote {args.output} ({w}x{h} uint16, rig {rig.name!r}, seed {args.seed}, "
        f"peak {int(cap.image.max())} DN)"
        + (f" and {args.truth}" if args.truth else "")
        + (f"; injected {', '.join(f'{v} {k}' for k, v in n.items())}" if n else "")
    )
    return 0


def _rig_and_photometry(args: argparse.Namespace) -> tuple[Any, dict[str, float]]:
    """The rig of ``--lens``/``--scale`` and the geometry overrides, and the photometry options
    given (``--full-well``, ``--vignetting``) as keywords."""
    from ..simulate.geometry import preset_rig

    overrides = {
        field: getattr(args, flag) for flag, field in _RIG_FLAGS.items()
        if getattr(args, flag, None) is not None
    }
    rig = preset_rig(args.lens, scale=args.scale, **overrides)
    ph_kw = {name: getattr(args, name) for name in ("full_well", "vignetting")
             if getattr(args, name) is not None}
    return rig, ph_kw


def _run_measure_set(args: argparse.Namespace) -> int:
    from ..simulate.frames import (check_set_outputs, measurement_photometry, measurement_set_paths,
                                   simulate_measurement_set, write_measurement_set)

    if args.pattern is not None or args.image is not None or args.output is not None:
        raise InvalidInputError("--measure-set writes its own files; leave out --pattern, --image and -o")
    line = [f for f in ("drift", "drift_step", "frame_gain_sigma", "frame_gain_step", "reference")
            if getattr(args, f, None) not in (None, False)]
    if line and getattr(args, "levels", None) is not None:
        raise InvalidInputError(f"--{line[0].replace('_', '-')} applies to a sparse set at one level; "
                                f"leave out --levels")
    if getattr(args, "reference", False) and (getattr(args, "layout", None) is not None
                                              or getattr(args, "color", None) is not None):
        raise InvalidInputError("--reference applies to a mono sparse set; leave out --layout and --color "
                                "(--drift and the frame gains take them)")
    if getattr(args, "stuck", 0) and (getattr(args, "levels", None) is not None
                                      or getattr(args, "layout", None) is not None):
        raise InvalidInputError("--stuck applies to a mono set at one level; leave out --levels and --layout")
    if getattr(args, "layout", None) is not None or getattr(args, "color", None) is not None:
        return _run_color_set(args)
    if getattr(args, "levels", None) is not None:
        return _run_level_sets(args)
    for flag, v in (("--panel-seed", getattr(args, "panel_seed", None)), ("--drive", getattr(args, "drive", None))):
        if v is not None:
            raise InvalidInputError(f"{flag} applies to a set at several drive levels only; add --levels")
    S = None if args.full else args.sparse
    # every output checked before the set is rendered (the flat darks: as many as the darks, the
    # usual case; the writer checks again with the counts rendered)
    _check_set_flags(args)
    check_set_outputs(args.measure_set, measurement_set_paths(args.measure_set, S=S, n_dark=args.darks,
                                                              n_flat=args.flats, n_flat_dark=args.darks,
                                                              truth=args.truth,
                                                              reference=bool(getattr(args, "reference", False))))
    rig, ph_kw = _rig_and_photometry(args)
    ph = measurement_photometry(rig, **ph_kw)
    ms = simulate_measurement_set(rig, S=S, n_dark=args.darks, n_flat=args.flats, seed=args.seed, photometry=ph,
                                  conditions=_line_conditions(args), stuck=args.stuck,
                                  stuck_level=args.stuck_level)
    paths = write_measurement_set(args.measure_set, ms, truth=args.truth)
    h, w = rig.camera_shape
    what = "1 full-field capture" if args.full else f"{len(paths['captures'])} sparse captures (S={args.sparse})"
    fd = f", {len(paths['flat_darks'])} flat darks" if paths["flat_darks"] else ""
    print(
        f"wrote {args.measure_set}: dots.tiff + pattern.json, {what}, {args.darks} darks, "
        f"{args.flats} flats{fd} ({w}x{h} uint16, rig {rig.name!r}, peak {ms.info['peak_dn']} DN), "
        f"measure-set.json (captures {ms.info['exposure_ms']:.4g} ms, flats {ms.info['flat_exposure_ms']:.4g} ms "
        f"of a {ms.info['flat_luminance_cd_m2']:g} cd/m^2 source) and {args.truth or 'truth.npz'} "
        f"({len(ms.truth.defect_xy)} defects{f', {args.stuck} of them stuck on' if args.stuck else ''}, full drive {ms.info['panel_luminance_cd_m2']:g} cd/m^2)"
        + (f"; line conditions in measure-set.json{', reference.tiff' if ms.reference is not None else ''}"
           if "conditions" in ms.info else "")
    )
    return 0


def _line_conditions(args: argparse.Namespace) -> Any:
    """The :class:`~panelrectify.simulate.line.LineConditions` of ``--drift`` … ``--reference``, or None."""
    from ..simulate.line import LineConditions, parse_drift

    given = {k: getattr(args, k, None) for k in ("drift", "drift_step", "frame_gain_sigma", "frame_gain_step")}
    ref = bool(getattr(args, "reference", False))
    if all(v is None for v in given.values()) and not ref:
        return None
    if args.full:
        raise InvalidInputError("--drift, --drift-step, --frame-gain-sigma, --frame-gain-step and --reference "
                                "act on sparse frames; leave out --full")
    return LineConditions(
        drift=parse_drift(given["drift"], "--drift") if given["drift"] else (0.0, 0.0, 0.0),
        drift_step=parse_drift(given["drift_step"], "--drift-step") if given["drift_step"] else (0.0, 0.0, 0.0),
        gain_sigma=given["frame_gain_sigma"] or 0.0, gain_step=given["frame_gain_step"] or 0.0,
        reference=ref, seed=int(args.seed))


def _run_level_sets(args: argparse.Namespace) -> int:
    from ..measure.patterns import parse_levels
    from ..simulate.frames import measurement_photometry
    from ..simulate.levels import read_drive_images, write_level_sets

    levels = parse_levels(args.levels)
    if args.full:
        raise InvalidInputError("--levels measures each level with sparse captures; leave out --full")
    _check_set_flags(args)
    rig, ph_kw = _rig_and_photometry(args)
    drive = None if args.drive is None else read_drive_images(args.drive, levels, rig.panel_shape)
    paths = write_level_sets(args.measure_set, rig, levels, S=args.sparse, seed=args.seed,
                             panel_seed=args.panel_seed, drive=drive, n_dark=args.darks, n_flat=args.flats,
                             photometry=measurement_photometry(rig, **ph_kw), truth=args.truth)
    h, w = rig.camera_shape
    per = ", ".join(f"{p['level']}: {p['exposure_ms']:.5g} ms" for p in paths["levels"])
    shown = f"the drive images of {args.drive}" if drive is not None else "uniform levels"
    print(
        f"wrote {args.measure_set}: dots.tiff + pattern.json, {args.flats} flats + {args.darks} flat darks "
        f"({paths['flat_exposure_ms']:.4g} ms), {len(levels)} levels level-GGG/ of {args.sparse ** 2} sparse "
        f"captures (S={args.sparse}) + {args.darks} darks each, showing {shown}, exposures {per} "
        f"({w}x{h} uint16, rig {rig.name!r}, peak {max(p['peak_dn'] for p in paths['levels'])} DN), "
        f"measure-set.json and {paths['truth']} (panel response, seed "
        f"{args.seed if args.panel_seed is None else args.panel_seed})"
    )
    return 0


def _check_set_flags(args: argparse.Namespace) -> None:
    """``--measure-set DIR`` a folder (or none yet), ``--truth`` a ``.npz`` in an existing folder."""
    from ..io import check_output_folder, check_output_path

    check_output_folder(args.measure_set, what="--measure-set")
    if args.truth is not None:
        t = Path(args.truth)
        if t.parent.resolve() != Path(args.measure_set).resolve():  # DIR itself may not exist yet
            check_output_path(t, what="--truth", suffixes=(".npz",))
        elif t.suffix.lower() != ".npz":
            raise InvalidInputError(f"--truth {str(t)!r}: expected a .npz file name")


def _run_color_set(args: argparse.Namespace) -> int:
    """``--measure-set DIR --layout L --color C``: the set of one colour of a sub-pixel layout."""
    from ..layout import check_color, load_layout
    from ..simulate.frames import (check_set_outputs, measurement_photometry, measurement_set_paths,
                                   simulate_measurement_set, write_measurement_set)

    if args.layout is None:
        raise InvalidInputError(f"--color {args.color} needs --layout (a built-in name or a layout JSON file)")
    if args.color is None:
        raise InvalidInputError("--layout needs --color R, G or B: the colour the set's captures light")
    for flag, v in (("--levels", args.levels), ("--panel-seed", args.panel_seed), ("--drive", args.drive)):
        if v is not None:
            raise InvalidInputError(f"{flag} makes a mono set at several drive levels; it does not take "
                                    f"--layout and --color (a colour's set is simulated at full drive: leave "
                                    f"out {flag})")
    layout, color = load_layout(args.layout), check_color(args.color)
    S = None if args.full else args.sparse
    _check_set_flags(args)
    check_set_outputs(args.measure_set, measurement_set_paths(args.measure_set, S=S, n_dark=args.darks,
                                                              n_flat=args.flats, n_flat_dark=args.darks,
                                                              truth=args.truth, color=color))
    rig, ph_kw = _rig_and_photometry(args)
    ph = measurement_photometry(rig, **ph_kw)
    ms = simulate_measurement_set(rig, S=S, n_dark=args.darks, n_flat=args.flats, seed=args.seed, photometry=ph,
                                  layout=layout, color=color, conditions=_line_conditions(args))
    paths = write_measurement_set(args.measure_set, ms, truth=args.truth)
    h, w = rig.camera_shape
    what = (f"1 full-field capture full-{color}.tiff" if args.full else
            f"{len(paths['captures'])} sparse captures sparse-{args.sparse}-DY-DX-{color}.tiff")
    print(
        f"wrote {args.measure_set}: {color} of {layout.name}: dots.tiff + pattern.json (white), {what}, "
        f"{args.darks} darks, {args.flats} flats ({w}x{h} uint16, rig {rig.name!r}, peak {ms.info['peak_dn']} DN), "
        f"measure-set.json (captures {ms.info['exposure_ms']:.4g} ms, flats {ms.info['flat_exposure_ms']:.4g} ms "
        f"of a {ms.info['flat_luminance_cd_m2']:g} cd/m^2 source) and {args.truth or 'truth.npz'} ({color} "
        f"luminance, NaN where a pixel has no {color} sub-pixel; {len(ms.truth.defect_xy)} defects)"
        + ("; line conditions in measure-set.json" if "conditions" in ms.info else "")
    )
    return 0
