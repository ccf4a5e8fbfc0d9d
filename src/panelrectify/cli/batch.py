"""CLI command ``batch`` (parsing and printing only; the work is :func:`panelrectify.batch.run_batch`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .calibrate import add_output_options
from .measure import add_scale_options
from ..errors import InvalidInputError

__all__ = ["add_batch", "run_batch_command"]

_MAX_FAILURES_SHOWN = 10


EPILOG = """\
outputs are named and made exactly as by `panelrectify rectify` (OUTDIR/STEM.tiff), each written
atomically; OUTDIR/manifest.jsonl gets one line per finished image, and a rerun skips what is done.
--measure: each job is one luminance measurement, as `panelrectify measure` makes it: its images
are the S^2 sparse captures in sparse.json order (--sparse S) or one full-field capture, and it
writes OUTDIR/lum.tiff, sigma.tiff, mura.tiff, defects.json and measure.json; in a jobs file each
entry then also has "dark": [paths], "flat": [paths] and optionally "sparse": S, "flat_dark":
[paths], "exposure", "flat_exposure" and "flat_luminance" (numbers, as `measure` takes them).
exit codes: 0 every image done, 1 some images failed (the manifest says which and why),
2 usage or user error (bad calibration, bad jobs file, unreachable scheduler): nothing was run.
"""


def add_batch(p: argparse.ArgumentParser) -> None:
    p.epilog = EPILOG
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("calibration", nargs="?", type=Path, help="calibration file (.npz), unless --jobs")
    p.add_argument("images", nargs="*", type=Path, help="captures to rectify, unless --jobs")
    p.add_argument("-o", "--out", type=Path, help="output folder (created if needed), unless --jobs")
    p.add_argument("--jobs", type=Path, metavar="JOBS.json",
                   help='many calibrations: a JSON list of {"calibration": path, "images": [paths], '
                        '"out": dir}; relative paths are relative to the jobs file')
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster)")
    p.add_argument("--workers", type=int, default=None,
                   help="workers of the local cluster (default: one per core, at most 8)")
    m = p.add_argument_group("luminance measurement (--measure)")
    m.add_argument("--measure", action="store_true",
                   help="each job is one measurement of its captures (see below), not rectification")
    m.add_argument("--sparse", type=int, metavar="S", default=None,
                   help="the captures are the S^2 sparse frames (CALIB IMAGE... form)")
    m.add_argument("--dark", type=Path, nargs="+", default=None, metavar="D",
                   help="dark frames (CALIB IMAGE... form)")
    m.add_argument("--flat", type=Path, nargs="+", default=None, metavar="F",
                   help="flat frames, at least 2 (CALIB IMAGE... form)")
    m.add_argument("--flat-dark", type=Path, nargs="+", default=None, metavar="D",
                   help="darks at the flats' exposure (default: the --dark frames)")
    add_scale_options(m)
    add_output_options(p)


def run_batch_command(args: argparse.Namespace) -> int:
    import logging

    import distributed  # noqa: F401 - configures its loggers on import; quiet them after

    from ..batch import MANIFEST_NAME, Job, MeasureSet, load_jobs, run_batch

    logging.getLogger("distributed").setLevel(logging.ERROR)  # Dask's own info and warning lines

    frame_flags = [f for f, v in (("--sparse", args.sparse), ("--dark", args.dark), ("--flat", args.flat),
                                  ("--flat-dark", args.flat_dark), ("--exposure", args.exposure),
                                  ("--flat-exposure", args.flat_exposure),
                                  ("--flat-luminance", args.flat_luminance)) if v is not None]
    if frame_flags and not args.measure:
        raise InvalidInputError(f"{', '.join(frame_flags)} belong to a luminance batch: add --measure")
    if args.jobs is not None:
        if args.calibration is not None or args.images or args.out is not None:
            raise InvalidInputError("give either --jobs JOBS.json or CALIB IMAGE... -o OUTDIR, not both")
        if frame_flags:
            raise InvalidInputError(f"with --jobs each entry holds its own frames and exposures; drop "
                                    f"{', '.join(frame_flags)}")
        jobs = load_jobs(args.jobs, measure=args.measure)
    else:
        if args.calibration is None or not args.images or args.out is None:
            raise InvalidInputError(
                "batch needs CALIB IMAGE... -o OUTDIR (or --jobs JOBS.json); see panelrectify batch --help"
            )
        mset = None
        if args.measure:
            if not args.dark or not args.flat:
                raise InvalidInputError("batch --measure needs --dark D... and --flat F... (or --jobs)")
            mset = MeasureSet(args.dark, args.flat, args.sparse, flat_darks=args.flat_dark or (),
                              exposure=args.exposure, flat_exposure=args.flat_exposure,
                              flat_luminance=args.flat_luminance)
        jobs = [Job(args.calibration, args.images, args.out, mset)]
    res = run_batch(jobs, scheduler=args.scheduler, workers=args.workers, dtype=args.dtype,
                    fill=args.fill, progress=args.progress)
    for w in res.warnings:
        print(f"panelrectify: warning: {w}", file=sys.stderr)
    failed = res.failed
    for rec in failed[:_MAX_FAILURES_SHOWN]:
        print(f"panelrectify: failed: {rec['input']}: {rec['error']}", file=sys.stderr)
    if len(failed) > _MAX_FAILURES_SHOWN:
        print(f"panelrectify: … and {len(failed) - _MAX_FAILURES_SHOWN} more failed",
              file=sys.stderr)
    ok = len(res.records) - len(failed)
    folders = sorted({str(j.out / MANIFEST_NAME) for j in jobs})
    where = folders[0] if len(folders) == 1 else f"{len(folders)} manifests"
    on = f" on {len(res.workers)} worker(s)" if res.workers else ""
    print(f"batch: {ok} done, {len(failed)} failed, {res.skipped} already done, in "
          f"{res.seconds:.2f} s{on} -> {where}")
    return res.exit_code
