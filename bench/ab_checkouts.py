"""Two checkouts of panelrectify in ONE process, their calls interleaved: calibrate, dense map and
rectify at full size, wall and CPU seconds per stage, and the ratio of the two.

For a refactor (issue #9) the question is "is B as fast as A": run on one shared machine, two
separate processes see different loads, so both packages are imported side by side (as ``pr_a``
and ``pr_b``) and every round runs A and B back to back (alternating which goes first). CPU time
(``time.process_time``, all threads) is less sensitive to the machine's load than wall time. The
capture is rendered once, by B's simulator. numba caches go to a temporary folder, so a read-only
checkout is never written to.

Usage: ``.venv/bin/python bench/ab_checkouts.py --a /path/to/main --b . [--rounds 7]``
(``make bench-ab REF=/path/to/main``). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

METHODS = ("guided", "smooth", "local", "global")


def _load(name: str, root: Path) -> object:
    """Import ``root/src/panelrectify`` as the package ``name`` (relative imports stay inside it)."""
    path = root / "src" / "panelrectify"
    spec = importlib.util.spec_from_file_location(name, path / "__init__.py",
                                                  submodule_search_locations=[str(path)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    for sub in ("calibration", "simulate"):
        importlib.import_module(f"{name}.{sub}")
    return mod


def _run(name: str, image: object, spec_dict: dict, method: str) -> dict[str, tuple[float, float]]:
    """One calibrate → dense map → rectify (first: builds the remapper; then warm) of package ``name``."""
    Calibration = sys.modules[f"{name}.calibration"].Calibration
    spec = sys.modules[name].DotGridSpec.from_dict(spec_dict)
    out: dict[str, tuple[float, float]] = {}

    def timed(stage: str, fn: object) -> object:
        w, c = time.perf_counter(), time.process_time()
        r = fn()
        out[stage] = (time.perf_counter() - w, time.process_time() - c)
        return r

    cal = timed("calibrate", lambda: Calibration.from_capture(image, spec, method=method))
    out["detection (report)"] = (cal.report["time_detect_s"], float("nan"))
    timed("dense map", cal.dense_map)
    timed("rectify (first, builds remapper)", lambda: cal.rectify(image))
    timed("rectify (warm)", lambda: cal.rectify(image))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", type=Path, required=True, help="reference checkout (repository root)")
    ap.add_argument("--b", type=Path, default=Path(__file__).resolve().parents[1],
                    help="checkout under test (default: this one)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--lens", default="paper")
    args = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="ab-numba-"))
    sys.dont_write_bytecode = True
    names = {"a": "pr_a", "b": "pr_b"}
    _load(names["a"], args.a.resolve())
    _load(names["b"], args.b.resolve())
    sim = sys.modules["pr_b.simulate"]
    rig = sim.preset_rig(args.lens)
    spec = sys.modules["pr_b"].DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0])
    image = sim.simulate_capture(sys.modules["pr_b"].render_pattern(spec), rig, seed=0).image
    spec_dict = spec.to_dict()
    for name in names.values():  # warm-up: imports, numba compilation
        for method in METHODS:
            _run(name, image, spec_dict, method)
    acc: dict[tuple[str, str], dict[str, list[tuple[float, float]]]] = {}
    for rnd in range(args.rounds):
        for method in METHODS:
            order = ("a", "b") if rnd % 2 == 0 else ("b", "a")
            for who in order:
                for stage, v in _run(names[who], image, spec_dict, method).items():
                    acc.setdefault((method, stage), {}).setdefault(who, []).append(v)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"A = {args.a.resolve()}, B = {args.b.resolve()}; {args.rounds} interleaved rounds in one "
          f"process, lens {args.lens}, {os.cpu_count()} CPU cores, load average {load:.1f} at the end; "
          f"medians in s\n")
    print("| method | stage | A wall | B wall | B / A wall | A CPU | B CPU | B / A CPU |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for (method, stage), d in acc.items():
        aw, bw = (statistics.median(x[0] for x in d[w]) for w in ("a", "b"))
        ac, bc = (statistics.median(x[1] for x in d[w]) for w in ("a", "b"))
        cpu = f"{ac:.3f} | {bc:.3f} | {bc / ac:.2f}" if ac == ac else " | | "
        print(f"| {method} | {stage} | {aw:.3f} | {bw:.3f} | {bw / aw:.2f} | {cpu} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
