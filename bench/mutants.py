"""Planted bugs: does `make test` catch them? A registry, a pytest plugin, and a driver.

Run every registered mutant (one whole `make test` each, about the suite's time per mutant)::

    .venv/bin/python bench/mutants.py                     # dot-shift, rectify-bright, smooth-shift, ...
    .venv/bin/python bench/mutants.py rectify-bright      # named ones; --list shows them
    .venv/bin/python bench/mutants.py --target 'panelrectify.rectify.compact:CompactMap.apply*1.01' --name X

``--target MODULE:QUALNAME*F`` (or ``+D``) wraps any function or method so that the array it returns
(or the first array of a returned tuple) is scaled by F (or offset by D); integer arrays are
rounded and clipped to their dtype. The mutant is planted by ``bench/mutant_site/sitecustomize.py``
in every Python process the run starts (pytest, ``python -m panelrectify`` subprocesses, Dask
workers), selected by the environment variable ``PANELRECTIFY_MUTANT``; ``-p mutants`` (with
``bench`` on ``PYTHONPATH``) plants it in the pytest process only. Each run prints how many tests
failed and which; ``--json PATH`` writes them out.

PYTEST_DONT_REWRITE (sitecustomize imports this module before pytest can rewrite it)
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
ENV = "PANELRECTIFY_MUTANT"
PLANTED: list[str] = []


def _resolve(module_names: tuple[str, ...], attr: str) -> Any:
    """The object ``attr`` of the first of ``module_names`` that has it (modules move: issue #9)."""
    for name in module_names:
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        if hasattr(mod, attr):
            return getattr(mod, attr)
    raise LookupError(f"none of {', '.join(module_names)} defines {attr}")


def _perturb(value: Any, op: Callable[[np.ndarray], np.ndarray]) -> Any:
    """``op`` applied to an array result (or to the first array of a tuple), keeping its dtype."""
    if isinstance(value, tuple):
        k = next((i for i, v in enumerate(value) if isinstance(v, np.ndarray)), None)
        if k is None:
            raise TypeError("the mutated callable returned a tuple without an array")
        return value[:k] + (_perturb(value[k], op),) + value[k + 1 :]
    if not isinstance(value, np.ndarray):
        raise TypeError(f"the mutated callable returned {type(value).__name__}, not an array")
    if value.dtype.kind in "ui":
        info = np.iinfo(value.dtype)
        return np.clip(np.rint(op(value.astype(np.float64))), info.min, info.max).astype(value.dtype)
    return op(value).astype(value.dtype, copy=False)


def wrap_target(spec: str) -> str:
    """Plant ``MODULE:QUALNAME*F`` / ``MODULE:QUALNAME+D``; returns a description."""
    m = re.fullmatch(r"([\w.]+):([\w.]+)([*+])([-+0-9.eE]+)", spec)
    if not m:
        raise ValueError(f"target must look like 'module:Class.method*1.01' or '...+0.01', got {spec!r}")
    module, qual, kind, num = m.group(1), m.group(2), m.group(3), float(m.group(4))
    owner: Any = importlib.import_module(module)
    *path, name = qual.split(".")
    for p in path:
        owner = getattr(owner, p)
    orig = getattr(owner, name)
    op = (lambda a: a * num) if kind == "*" else (lambda a: a + num)

    def mutated(*args: Any, **kw: Any) -> Any:
        return _perturb(orig(*args, **kw), op)

    setattr(owner, name, mutated)
    return f"{module}:{qual} output {kind}{num:g}"


# ---------------------------------------------------------------------------------- registry
def _dot_shift() -> str:
    """Every measured dot centre 0.01 camera px to the right (both centroid estimators)."""
    mods = ("panelrectify.detect", "panelrectify.detection.centroid", "panelrectify.detection")
    for cls_name in ("ThresholdCentroid", "WeightedCentroid"):
        cls = _resolve(mods, cls_name)
        orig = cls.measure

        def measure(self: Any, stack: Any, _orig: Callable = orig) -> dict:
            r = dict(_orig(self, stack))
            r["x"] = np.asarray(r["x"]) + 0.01
            return r

        cls.measure = measure
    return "ThresholdCentroid/WeightedCentroid.measure: x + 0.01 camera px"


def _rectify_bright() -> str:
    """``Calibration.rectify`` returns an image 1 % too bright."""
    from panelrectify.calibrate.calibration import Calibration

    orig = Calibration.rectify

    def rectify(self: Any, image: Any, **kw: Any) -> np.ndarray:
        return _perturb(orig(self, image, **kw), lambda a: a * 1.01)

    Calibration.rectify = rectify
    return "Calibration.rectify: output x 1.01"


def _remap_bright() -> str:
    """``Remapper.apply`` (behind rectify, the CLI and the evaluation) 1 % too bright."""
    from panelrectify.rectify import Remapper

    orig = Remapper.apply

    def apply(self: Any, image: Any, **kw: Any) -> np.ndarray:
        out = orig(self, image, **kw)
        res = _perturb(out, lambda a: a * 1.01)
        if kw.get("out") is not None:  # the caller reads its own buffer
            kw["out"][...] = res
            return kw["out"]
        return res

    Remapper.apply = apply
    return "Remapper.apply: output x 1.01"


def _smooth_shift() -> str:
    """The smooth model maps every panel point 0.01 camera px further right (points and dense map)."""
    SmoothMap = _resolve(("panelrectify.mapping",), "SmoothMap")
    call, dense = SmoothMap.__call__, SmoothMap.dense_map

    def __call__(self: Any, points: Any) -> np.ndarray:
        out = call(self, points)
        out[:, 0] += 0.01
        return out

    def dense_map(self: Any, panel_shape: Any, **kw: Any) -> tuple:
        mx, my, valid = dense(self, panel_shape, **kw)
        return mx + mx.dtype.type(0.01), my, valid

    SmoothMap.__call__, SmoothMap.dense_map = __call__, dense_map
    return "SmoothMap.__call__ and dense_map: x + 0.01 camera px (inverse follows: Newton on __call__)"


def _batch_differs() -> str:
    """Each file a batch worker writes is rewritten 1 % brighter (``panelrectify rectify`` untouched)."""
    import tifffile

    from panelrectify.batch import worker

    orig = worker.TASK_KINDS["rectify"]

    def task(calib: Any, inputs: Any, output: str, **kw: Any) -> Any:
        written = orig(calib, inputs, output, **kw)
        img = tifffile.imread(written)
        tifffile.imwrite(written, _perturb(img, lambda a: a * 1.01))
        return written

    worker.TASK_KINDS["rectify"] = task
    return "batch worker's rectify task: written file x 1.01"


def _luminance_off() -> str:
    """The measured luminance 1 % too high over the left half of the panel (sparse and full-field
    estimators; a uniform 1 % scale would be invisible: the output is relative)."""
    import dataclasses

    from panelrectify.measure import estimate

    def wrap(fn: Callable) -> Callable:
        def mutated(*args: Any, **kw: Any) -> Any:
            res = fn(*args, **kw)
            flux = np.array(res.flux, copy=True)
            flux[:, : flux.shape[1] // 2] *= np.float32(1.01)
            return dataclasses.replace(res, flux=flux)
        return mutated

    estimate.measure_sparse = wrap(estimate.measure_sparse)
    estimate.measure_full = wrap(estimate.measure_full)
    return "measure_sparse/measure_full: flux x 1.01 on the left half of the panel"


def _area_kept() -> str:
    """``measure`` does not divide the footprint flux by |det J|: the map is the lens's image
    area times the luminance (the fault a simulator of constant per-pixel flux hid)."""
    from panelrectify.measure import photometry

    orig = photometry.to_luminance

    def to_luminance(flux: Any, sigma: Any, area: Any, *a: Any, **kw: Any) -> Any:
        return orig(flux, sigma, np.ones_like(np.asarray(area, np.float64)), *a, **kw)

    photometry.to_luminance = to_luminance
    return "measure.photometry.to_luminance: |det J| taken as 1"


def _exposure_ignored() -> str:
    """The exposure ratio is dropped from the luminance scale (maps of other exposures disagree)."""
    from panelrectify.measure.photometry import Exposures

    Exposures.ratio = property(lambda self: 1.0)  # type: ignore[assignment]
    return "measure.photometry.Exposures.ratio: always 1"


def _solve_jacobi() -> str:
    """The sparse solve as one per-source Jacobi sweep per weighting (``x += D⁻¹ (b − A x)``: four
    in all, the solver the conjugate gradients replaced): where footprints overlap, at a wide
    lens's compressed edge, it does not converge and loses light."""
    from panelrectify.measure import estimate, solve

    def jacobi(apply_A: Any, b: Any, x: Any, P: Any, n_iter: int, tol: float, *, r: Any = None) -> Any:
        return x + P * ((b - apply_A(x)) if r is None else r), 1, 0.0

    solve.pcg = estimate.pcg = jacobi
    return "measure.solve.pcg: one Jacobi sweep"


MUTANTS: dict[str, Callable[[], str]] = {
    "dot-shift": _dot_shift,
    "rectify-bright": _rectify_bright,
    "smooth-shift": _smooth_shift,
    "remap-bright": _remap_bright,
    "batch": _batch_differs,
    "luminance": _luminance_off,
    "area-kept": _area_kept,
    "exposure-ignored": _exposure_ignored,
    "solve-jacobi": _solve_jacobi,
}
DEFAULT = ("dot-shift", "rectify-bright", "smooth-shift", "remap-bright", "batch", "luminance",
           "area-kept", "exposure-ignored", "solve-jacobi")


def plant(name_or_target: str) -> str:
    """Plant a registered mutant by name, or a ``--target`` spec; once per process."""
    if PLANTED:
        return PLANTED[0]
    what = MUTANTS[name_or_target]() if name_or_target in MUTANTS else wrap_target(name_or_target)
    PLANTED.append(f"{name_or_target}: {what}")
    return PLANTED[0]


# ---------------------------------------------------------------------------------- pytest plugin
def pytest_configure(config: Any) -> None:  # noqa: ARG001 - pytest hook
    if os.environ.get(ENV):
        plant(os.environ[ENV])


def pytest_terminal_summary(terminalreporter: Any) -> None:  # pytest hook (shown under -q too)
    terminalreporter.write_line(f"panelrectify mutant planted: {PLANTED[0]}" if PLANTED
                                else "panelrectify mutant: none planted")


# ---------------------------------------------------------------------------------- driver
def run_suite(mutant: str | None, pytest_args: list[str]) -> dict[str, Any]:
    """One `make test` (``pytest -m 'not slow'``) with ``mutant`` planted in every process."""
    env = dict(os.environ)
    env.pop(ENV, None)
    if mutant:
        env[ENV] = mutant
        env["PYTHONPATH"] = os.pathsep.join([str(BENCH / "mutant_site"), str(BENCH),
                                             env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, "-m", "pytest", "-m", "not slow", "-q", "-rf", "-p", "no:cacheprovider",
           *(["-p", "mutants"] if mutant else []), *pytest_args]
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    out = r.stdout + r.stderr
    # "FAILED tests/x.py::test[an id with spaces] - message": the node id ends at " - "
    failed = sorted(set(re.findall(r"^FAILED (.+?)(?: - .*)?$", out, re.M)))
    errors = sorted(set(re.findall(r"^ERROR (.+?)(?: - .*)?$", out, re.M)))
    summary = re.findall(r"^.*\d+ (?:passed|failed).* in [\d.]+s.*$", out, re.M)  # pytest's last line
    counts = {k.rstrip("s"): int(v) for v, k in
              re.findall(r"(\d+) (passed|failed|errors?|deselected)", summary[-1] if summary else "")}
    header = re.search(r"^panelrectify mutant planted: .*$", out, re.M)
    return {"mutant": mutant, "planted": header.group(0) if header else None, "returncode": r.returncode,
            "failed": failed, "errors": errors, "counts": counts,
            "seconds": round(time.perf_counter() - t, 1),
            "tail": "" if r.returncode in (0, 1) and counts else out[-3000:]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", nargs="*", help=f"registered mutants (default: {', '.join(DEFAULT)})")
    ap.add_argument("--target", help="plant MODULE:QUALNAME*F or +D instead of a registered mutant")
    ap.add_argument("--name", default=None, help="label of the --target run")
    ap.add_argument("--control", action="store_true", help="also run the suite with nothing planted")
    ap.add_argument("--list", action="store_true", help="list the registered mutants")
    ap.add_argument("--json", type=Path, default=None, help="write every result here")
    ap.add_argument("--pytest-args", default="", help="extra pytest arguments, e.g. '-k promise'")
    a = ap.parse_args(argv)
    if a.list:
        for name, fn in MUTANTS.items():
            print(f"{name:15s} {(fn.__doc__ or '').strip()}")
        return 0
    runs: list[tuple[str, str | None]] = [("control", None)] if a.control else []
    if a.target:
        runs.append((a.name or a.target, a.target))
    runs += [(n, n) for n in (a.names or ([] if a.target else DEFAULT))]
    results = []
    for label, mutant in runs:
        res = run_suite(mutant, a.pytest_args.split())
        res["label"] = label
        results.append(res)
        c = res["counts"]
        if mutant and not res["planted"]:
            caught = "NOT PLANTED (see below)"
        elif not (c.get("passed") or c.get("failed")):
            caught = "SUITE DID NOT RUN (see below)"
        else:
            caught = "CAUGHT" if res["failed"] or res["errors"] else "NOT CAUGHT"
        print(f"## {label}: {caught}: {c.get('failed', 0)} failed, {c.get('passed', 0)} passed, "
              f"{len(res['errors'])} errors ({res['seconds']} s)\n   {res['planted'] or 'nothing planted'}")
        for name in res["failed"] + res["errors"]:
            print(f"   - {name}")
        if res["tail"]:
            print(res["tail"])
        sys.stdout.flush()
    if a.json:
        a.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
