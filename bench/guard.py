"""The bench guard: `make bench`'s speed ratios against the stored baseline, loud when one regressed.

Every guarded figure is a ratio against a reference run in the same process (a time over
``cv2.remap``'s on the same frame), so the machine's own speed cancels, mostly. A ratio more than
``THRESHOLD`` (30 %) above its baseline prints a block of ``!`` lines; the bench still exits 0 (a
busy machine can do that too), so read the block. Refresh the baseline deliberately, on a quiet
machine: ``make bench-baseline`` (``bench/run_bench.py --update-baseline``), and commit
``bench/baseline.json`` saying why.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

BASELINE_PATH = Path(__file__).resolve().parent / "baseline.json"
THRESHOLD = 0.30


def compare(current: dict[str, float], baseline: dict[str, float], *,
            threshold: float = THRESHOLD) -> tuple[list[str], list[str]]:
    """``(regressions, notes)``: one line per ratio above ``(1 + threshold) x`` its baseline, and one
    per ratio that is new, gone, or faster by more than ``threshold`` (a baseline worth refreshing)."""
    bad, notes = [], []
    for name, now in current.items():
        was = baseline.get(name)
        if was is None:
            notes.append(f"new (no baseline): {name} = {now:.3g}")
        elif not now <= (1 + threshold) * was:  # NaN counts as a regression
            bad.append(f"{name}: {now:.3g} vs baseline {was:.3g} ({now / was - 1:+.0%})")
        elif now < (1 - threshold) * was:
            notes.append(f"faster: {name}: {now:.3g} vs baseline {was:.3g} ({now / was - 1:+.0%})")
    notes += [f"gone (in the baseline only): {name}" for name in baseline if name not in current]
    return bad, notes


def load(path: Path = BASELINE_PATH) -> dict:
    """The stored baseline ``{"recorded": ..., "machine": ..., "ratios": {name: ratio}}`` ({} if none)."""
    p = Path(path)
    return json.loads(p.read_text()) if p.exists() else {}


def save(current: dict[str, float], path: Path = BASELINE_PATH) -> None:
    """Write ``current`` as the baseline, with the date, cores and load average it was taken at."""
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    doc = {"recorded": time.strftime("%Y-%m-%d %H:%M"),
           "machine": f"{os.cpu_count()} CPU cores, load average {load1:.2f} at the end",
           "threshold": THRESHOLD,
           "ratios": {k: float(f"{v:.4g}") for k, v in current.items()}}
    Path(path).write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")


def report(current: dict[str, float], path: Path = BASELINE_PATH, *,
           threshold: float = THRESHOLD) -> str:
    """The text `make bench` prints: a loud block for regressions, one line when all is well."""
    base = load(path)
    if not base:
        return (f"bench guard: no baseline at {path}; record one on a quiet machine with "
                f"`make bench-baseline`")
    bad, notes = compare(current, base["ratios"], threshold=threshold)
    head = f"(baseline of {base.get('recorded', '?')}, {base.get('machine', '?')})"
    lines = []
    if bad:
        bar = "!" * 78
        lines += [bar, f"!! SPEED REGRESSION: {len(bad)} ratio(s) more than {threshold:.0%} above "
                  f"bench/baseline.json {head}", *(f"!!   {b}" for b in bad),
                  "!! (ratios against cv2.remap in the same process; re-run on a quiet machine "
                  "before believing it)", bar]
    else:
        lines.append(f"bench guard: {len(current)} ratios within {threshold:.0%} of the baseline {head}")
    lines += [f"   note: {n}" for n in notes]
    return "\n".join(lines)
