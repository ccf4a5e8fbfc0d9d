"""The ``panelrectify`` command line. ``main`` only parses, calls the library, prints and returns a code."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from .errors import InvalidInputError, PanelRectifyError

__all__ = ["main", "build_parser"]

SYNOPSIS = """\
examples:
  panelrectify pattern --panel 3840x2160 --pitch 40 --dot 3 -o pat
  panelrectify pattern --panel 3840x2160 --sparse 3 -o lumpat
  panelrectify simulate --pattern pat/pattern.json -o capture.tiff --truth truth.npz --lens barrel
  panelrectify calibrate capture.tiff --pattern pat/pattern.json -o calib.npz
  panelrectify report calib.npz --capture capture.tiff -o report.html
  panelrectify export-map calib.npz -o map.npz
  panelrectify rectify calib.npz img1.tiff img2.tiff -o rectified/
  panelrectify batch calib.npz captures/*.tiff -o rectified/ --workers 2
  panelrectify batch --jobs jobs.json --scheduler tcp://HOST:8786
  panelrectify measure calib.npz lumpat/sparse-3-*.tiff --sparse 3 --dark dark-*.tiff \
      --flat flat-*.tiff -o lum.tiff --sigma sigma.tiff --defects defects.json --report measure.json
  panelrectify evaluate --plot out/
  panelrectify demo
"""


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 3840x2160, got {text!r}") from None


def _parse_pitch(text: str) -> int | tuple[int, int]:
    try:
        if "x" in text.lower():
            a, b = text.lower().split("x")
            return int(a), int(b)
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a pitch such as 40 or 40x40, got {text!r}") from None


# ---------------------------------------------------------------------- pattern
def _add_pattern(p: argparse.ArgumentParser) -> None:
    p.add_argument("--panel", type=_parse_size, default=(3840, 2160), metavar="WxH",
                   help="panel resolution in pixels (default 3840x2160)")
    p.add_argument("--pitch", type=_parse_pitch, default=40, metavar="P[xQ]",
                   help="dot pitch in panel pixels, one value or XxY (default 40: 96x54 = 5184 dots)")
    p.add_argument("--dot", type=int, default=3, help="dot size: an odd square block of lit pixels (default 3)")
    p.add_argument("--margin", type=int, default=None, help="distance of the outer dots from the panel edge (default pitch/2)")
    p.add_argument("--fiducial-size", type=int, default=None, help="side of the enlarged fiducial dots (default 3x dot)")
    p.add_argument("--polarity", choices=("bright", "dark"), default="bright")
    p.add_argument("--bit-depth", type=int, choices=(8, 16), default=8)
    lum = p.add_mutually_exclusive_group()
    lum.add_argument("--sparse", type=int, default=None, metavar="S",
                     help="instead of the dot grid, write the S*S interleaved luminance frames "
                          "sparse-S-DY-DX.png (pixel (x, y) lit where x %% S == DX and y %% S == DY) "
                          "and sparse.json, for `panelrectify measure --sparse S`")
    lum.add_argument("--full", action="store_true",
                     help="instead of the dot grid, write one full-field frame full.png (every pixel lit)")
    p.add_argument("--level", type=int, default=255, metavar="V",
                   help="drive value of the lit pixels of --sparse / --full, 1..255 (default 255)")
    p.add_argument("-o", "--out", required=True, type=Path, help="output folder (pattern.png, pattern.json)")


def _run_pattern(args: argparse.Namespace) -> int:
    from .io import write_image
    from .pattern import DotGridSpec, render_pattern

    w, h = args.panel
    if args.sparse is not None or args.full:
        return _run_lum_pattern(args)
    if args.level != 255:
        raise InvalidInputError("--level applies to --sparse and --full only")
    spec = DotGridSpec.for_panel(
        width=w, height=h, pitch=args.pitch, dot=args.dot, margin=args.margin,
        fiducial_size=args.fiducial_size, polarity=args.polarity, bit_depth=args.bit_depth,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    write_image(args.out / "pattern.png", render_pattern(spec))
    spec.save(args.out / "pattern.json")
    print(
        f"pattern: {spec.cols}x{spec.rows} = {spec.n_dots} dots of {spec.dot_size:g} px at pitch "
        f"{spec.pitch_x:g}x{spec.pitch_y:g} px on a {w}x{h} panel, fiducial "
        f"{len(spec.fiducials)} dots of {spec.fiducial_size:g} px -> {args.out}/pattern.png, pattern.json"
    )
    return 0


def _run_lum_pattern(args: argparse.Namespace) -> int:
    from .io import write_image
    from .pattern import SparseSpec, render_full, render_sparse

    w, h = args.panel
    if args.full:
        img = render_full(w, h, args.level)  # validates before anything is written
        args.out.mkdir(parents=True, exist_ok=True)
        write_image(args.out / "full.png", img)
        print(f"full-field frame: {w}x{h} at level {args.level} -> {args.out}/full.png")
        return 0
    sp = SparseSpec(width=w, height=h, S=args.sparse, level=args.level)
    args.out.mkdir(parents=True, exist_ok=True)
    for dy, dx in sp.frames():
        write_image(args.out / sp.frame_name(dy, dx), render_sparse(sp, dy, dx))
    sp.save(args.out / "sparse.json")
    print(
        f"sparse frames: {sp.n_frames} frames of {w}x{h} (one pixel in {sp.S}x{sp.S} lit at level "
        f"{sp.level}) -> {args.out}/sparse-{sp.S}-DY-DX.png, sparse.json"
    )
    return 0


# ---------------------------------------------------------------------- lazily wired commands
def _lazy(module: str, fn: str) -> Callable[..., object]:
    def call(*a: object) -> object:
        import importlib

        return getattr(importlib.import_module(module, __package__), fn)(*a)

    return call


COMMANDS: dict[str, tuple[str, Callable[..., object], Callable[..., object]]] = {
    "pattern": ("write the dot-grid pattern image and its JSON spec", _add_pattern, _run_pattern),
    "simulate": ("render a simulated 16-bit camera capture and its exact truth map",
                 _lazy(".simulate._cli", "add_arguments"), _lazy(".simulate._cli", "run")),
    "calibrate": ("fit the panel -> camera map from one capture of the dot pattern",
                  _lazy("._cli_calib", "add_calibrate"), _lazy("._cli_calib", "run_calibrate")),
    "export-map": ("write the dense map (OpenCV remap convention) of a calibration",
                   _lazy("._cli_calib", "add_export"), _lazy("._cli_calib", "run_export")),
    "rectify": ("resample captures onto the panel pixel grid",
                _lazy("._cli_calib", "add_rectify"), _lazy("._cli_calib", "run_rectify")),
    "batch": ("rectify many captures, many calibrations, on a Dask cluster (resumable)",
              _lazy("._cli_batch", "add_batch"), _lazy("._cli_batch", "run_batch_command")),
    "report": ("write a calibration report: one HTML file to open in a browser",
               _lazy(".report._cli", "add_arguments"), _lazy(".report._cli", "run")),
    "evaluate": ("reproduce the paper's tables on simulated captures",
                 _lazy(".evaluate", "add_arguments"), _lazy(".evaluate", "run")),
    "measure": ("measure the luminance of every panel pixel (sparse or full-field captures, darks, flats)",
                _lazy(".measure._cli", "add_arguments"), _lazy(".measure._cli", "run")),
    "demo": ("simulate the paper's rig, calibrate, rectify, evaluate, print the tables",
             _lazy(".evaluate", "add_demo_arguments"), _lazy(".evaluate", "run_demo")),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser. Only ``command``'s options are added (its module is imported only then),
    so that ``panelrectify pattern`` does not pay for importing numba; ``None`` adds all, ``""`` none."""
    parser = argparse.ArgumentParser(
        prog="panelrectify",
        description="Map a camera's image of a flat display panel onto the panel's own pixel grid.",
        epilog=SYNOPSIS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"panelrectify {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_text, add, run) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if command is None or command == name:
            add(p)
        p.set_defaults(_run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 some batch inputs failed, 2 user error)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else "")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits on --help and usage errors
        return int(exc.code or 0)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    t0 = time.perf_counter()
    try:
        code = args._run(args)
    except PanelRectifyError as exc:
        print(f"panelrectify: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("panelrectify: interrupted", file=sys.stderr)
        return 130
    if getattr(args, "verbose", False):
        print(f"({time.perf_counter() - t0:.2f} s)", file=sys.stderr)
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
