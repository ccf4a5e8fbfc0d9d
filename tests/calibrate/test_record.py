"""The calibration's typed report: what from_capture records, the file round trip, older files."""

from __future__ import annotations

import math

import pytest

from panelrectify.calibrate import Calibration
from panelrectify.calibrate.record import REJECTION_LABELS, CalibrationReport, legacy_code
from panelrectify.records import REJECTION_CODES, RejectedDot
from panelrectify.simulate import Defects

from helpers import dot_capture

# the report of a calibration file written before reason codes (and before filled/systematics)
OLD = {
    "centroid": "weighted", "n_expected": 1296, "n_detected": 1290, "n_found": 1288,
    "rejected": [
        {"i": 3, "j": 5, "x": 812.4, "y": 377.0, "reason": "flux 0.41x its neighbours' (dust on the sensor?)",
         "residual": None},
        {"i": 7, "j": 1, "x": None, "y": None, "reason": "residual 0.31 camera px against the smooth map "
         "exceeds the rejection threshold 0.05 px", "residual": 0.31},
        {"i": 9, "j": 2, "x": 10.0, "y": 20.0, "reason": "saturated: its peak reaches 4095 DN", "residual": None},
        {"i": 1, "j": 1, "x": 1.0, "y": 2.0, "reason": "something new", "residual": None},
    ],
    "orientation_deg": 0.15, "in_sample_residual_cam_px": {"rms": 0.0095, "max": 0.028},
    "detection_stats": {"n_found": 1290}, "time_detect_s": 0.4, "time_fit_s": 0.2,
}


def test_an_older_report_loads_with_codes_from_its_reasons():
    r = CalibrationReport.from_dict(OLD)
    assert [d.code for d in r.rejected] == ["dust", "residual", "saturated", "unspecified"]
    assert math.isnan(r.rejected[1].x) and r.rejected[1].residual == 0.31
    assert (r.n_found, r.centroid, r.centroid_choice, r.filled, r.systematics) == (1288, "weighted", None, None, None)
    d = r.to_dict()
    # the same JSON as the file, plus each rejected dot's code
    assert [{k: v for k, v in x.items() if k != "code"} for x in d["rejected"]] == OLD["rejected"]
    assert {k: v for k, v in d.items() if k != "rejected"} == {k: v for k, v in OLD.items() if k != "rejected"}
    assert CalibrationReport.from_dict(d) == r  # and its own form round-trips
    assert r["n_found"] == 1288 and dict(r)["time_fit_s"] == 0.2  # the JSON view
    assert CalibrationReport.from_dict(None) == CalibrationReport()


def test_every_code_has_a_label_and_unknown_codes_are_unspecified():
    assert set(REJECTION_LABELS) == set(REJECTION_CODES)
    assert legacy_code("a single-pixel spike pulls the centre (hot pixel?): 364 DN") == "hot-pixel"
    assert legacy_code("flux 2.1x its neighbours'") == "flux"
    odd = dict(OLD, rejected=[dict(OLD["rejected"][0], code="no-such-code")])
    assert CalibrationReport.from_dict(odd).rejected[0].code == "unspecified"
    with pytest.raises(KeyError):
        CalibrationReport.from_dict(OLD)["no such key"]


def test_a_calibration_records_its_rejections_by_code_and_saves_them(tmp_path):
    _, spec, cap = dot_capture("barrel", 0.25, 3, defects=Defects(dust=6, hot_pixels=20, missing_dots=0.01))
    calib = Calibration.from_capture(cap.image, spec)
    rep = calib.report
    assert isinstance(rep, CalibrationReport)
    assert rep.n_expected == spec.n_dots and rep.n_found <= rep.n_detected <= rep.n_expected
    assert rep.rejected and all(isinstance(r, RejectedDot) for r in rep.rejected)
    assert all(r.code in REJECTION_CODES and r.code != "unspecified" for r in rep.rejected), \
        [(r.code, r.reason) for r in rep.rejected]
    calib.save(tmp_path / "c.npz")
    back = Calibration.load(tmp_path / "c.npz").report
    assert back.to_dict() == rep.to_dict()
    assert [r.code for r in back.rejected] == [r.code for r in rep.rejected]
