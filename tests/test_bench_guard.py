"""The bench guard (bench/guard.py): a ratio more than 30 % above its baseline is reported loudly."""

from __future__ import annotations

import json
import math

from helpers import bench_module


def _guard():
    return bench_module("guard")


def test_compare_flags_only_regressions_beyond_the_threshold():
    g = _guard()
    base = {"a": 0.40, "b": 1.0, "c": 2.0, "gone": 1.0}
    bad, notes = g.compare({"a": 0.52, "b": 1.31, "c": 1.2, "new": 3.0}, base)
    # a: +30 % exactly is allowed; b: +31 % is not; c is 40 % faster (a note, not a regression)
    assert bad == ["b: 1.31 vs baseline 1 (+31%)"]
    assert "new (no baseline): new = 3" in notes
    assert any(n.startswith("faster: c:") for n in notes)
    assert "gone (in the baseline only): gone" in notes
    bad, _ = g.compare({"a": math.nan}, {"a": 0.4})
    assert len(bad) == 1  # a NaN ratio (a crashed row) is a regression, not silence


def test_report_is_loud_and_save_round_trips(tmp_path):
    g = _guard()
    p = tmp_path / "baseline.json"
    assert "no baseline" in g.report({"a": 1.0}, p)
    g.save({"rectify x / cv2.remap": 0.4567891}, p)
    doc = json.loads(p.read_text())
    assert doc["ratios"] == {"rectify x / cv2.remap": 0.4568} and doc["threshold"] == 0.3
    quiet = g.report({"rectify x / cv2.remap": 0.50}, p)
    assert quiet.startswith("bench guard: 1 ratios within 30%") and "!!" not in quiet
    loud = g.report({"rectify x / cv2.remap": 0.70}, p)
    assert loud.splitlines()[0] == "!" * 78 and "SPEED REGRESSION: 1 ratio(s)" in loud
    assert "rectify x / cv2.remap: 0.7 vs baseline 0.457 (+53%)" in loud


def test_stored_baseline_is_well_formed():
    g = _guard()
    doc = g.load()
    assert doc, "bench/baseline.json is missing: run `make bench-baseline`"
    assert doc["ratios"] and all(isinstance(v, float) and v > 0 for v in doc["ratios"].values())
    assert any(k.startswith("rectify ") for k in doc["ratios"])
    assert any(k.startswith("calibrate ") for k in doc["ratios"])
