"""The calibration file: pickle-free round trip, and refusal of corrupt or tampered files."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from panelrectify import DotGridSpec
from panelrectify.calibrate.calibration import Calibration
from panelrectify.cli import main
from panelrectify.errors import CalibrationFileError
from panelrectify.mapping import Homography

SPEC = DotGridSpec.for_panel(width=320, height=240, pitch=20, dot=3)
H = Homography(np.array([[1.27, 0.01, 12.3], [-0.008, 1.26, 7.9], [1e-6, -2e-6, 1.0]]))


def _calibration() -> Calibration:
    cam = H(SPEC.dot_centers()).reshape(SPEC.rows, SPEC.cols, 2)
    return Calibration(spec=SPEC, method="global", camera_shape=(320, 430), model=H, H_cam_panel=H,
                       camera_xy=cam, report={"n_found": SPEC.n_dots, "n_expected": SPEC.n_dots})


def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_round_trip_without_pickle(tmp_path):
    c = _calibration()
    c.save(tmp_path / "c.npz")
    back = Calibration.load(tmp_path / "c.npz")
    assert back.spec == SPEC and back.method == "global" and back.camera_shape == (320, 430)
    assert np.array_equal(back.camera_xy, c.camera_xy)
    pts = np.array([[10.25, 200.5], [300.0, 3.75]])
    assert np.allclose(back.to_camera(pts), H(pts), atol=1e-12)
    # the dense map of a homography is the homography at every panel pixel centre
    d = back.dense_map()
    assert d.map_x.shape == (240, 320) and d.map_x.dtype == np.float32
    yx = np.array([[17, 250], [0, 0], [239, 319]])
    ref = H(yx[:, ::-1].astype(float))
    assert np.allclose(d.map_x[yx[:, 0], yx[:, 1]], ref[:, 0], atol=2e-4)
    assert np.allclose(back.to_panel(back.to_camera(pts)), pts, atol=1e-9)
    with zipfile.ZipFile(tmp_path / "c.npz") as z:
        assert all(n.endswith(".npy") for n in z.namelist())


def _tamper(tmp_path, change):
    _calibration().save(tmp_path / "c.npz")
    arrays = _arrays(tmp_path / "c.npz")
    change(arrays)
    np.savez(tmp_path / "bad.npz", **arrays)
    return tmp_path / "bad.npz"


def _meta(update):
    def change(a):
        m = json.loads(str(a["metadata"]))
        update(m)
        a["metadata"] = np.array(json.dumps(m))
    return change


@pytest.mark.parametrize(
    "change, match",
    [
        (_meta(lambda m: m.update(schema_version=99)), "schema_version is 99"),
        (_meta(lambda m: m.update(kind="something")), "does not describe a panelrectify calibration"),
        (_meta(lambda m: m.update(method="magic")), "unknown method 'magic'"),
        (_meta(lambda m: m.pop("pattern")), "metadata is incomplete"),
        (_meta(lambda m: m.update(model_class="Evil")), "unknown model class 'Evil'"),
        (_meta(lambda m: m["pattern"].update(pitch_x=2)), "under 3x the dot size"),
        (lambda a: a.pop("camera_xy"), "array 'camera_xy' is missing"),
        (lambda a: a.update(camera_xy=a["camera_xy"][:3]), r"'camera_xy' has shape \(3, 16, 2\)"),
        (lambda a: a.update({"model/matrix": np.eye(4)}), "model arrays are missing or malformed"),
        (lambda a: a.pop("metadata"), "no 'metadata' entry"),
        (lambda a: a.update(metadata=np.array("{not json")), "not valid JSON"),
    ],
)
def test_tampered_files_are_refused(tmp_path, change, match):
    bad = _tamper(tmp_path, change)
    with pytest.raises(CalibrationFileError, match=match):
        Calibration.load(bad)


def test_pickled_and_corrupt_files_are_refused(tmp_path):
    np.savez(tmp_path / "p.npz", metadata=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(CalibrationFileError, match="pickled Python objects"):
        Calibration.load(tmp_path / "p.npz")
    _calibration().save(tmp_path / "c.npz")
    data = (tmp_path / "c.npz").read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(CalibrationFileError, match="truncated|not a"):
        Calibration.load(tmp_path / "t.npz")
    (tmp_path / "e.npz").write_bytes(b"")
    with pytest.raises(CalibrationFileError):
        Calibration.load(tmp_path / "e.npz")
    with pytest.raises(CalibrationFileError, match="does not exist"):
        Calibration.load(tmp_path / "missing.npz")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(min_size=0, max_size=400), cut=st.integers(0, 100000))
def test_loader_never_crashes_on_garbage(tmp_path, data, cut):
    """Any byte string, or a real file cut anywhere, fails with one CalibrationFileError line that
    names the file and says what to do; only the whole, uncut file loads, and as itself."""
    c = _calibration()
    c.save(tmp_path / "c.npz")
    real = (tmp_path / "c.npz").read_bytes()
    for blob in (data, real[: cut % (len(real) + 1)], real[:200] + data):
        (tmp_path / "g.npz").write_bytes(blob)
        try:
            back = Calibration.load(tmp_path / "g.npz")
        except CalibrationFileError as exc:
            msg = str(exc)
            assert "g.npz" in msg and "calibrat" in msg and "\n" not in msg, msg
            continue
        assert blob == real, f"{len(blob)} bytes that are not the saved file loaded as a calibration"
        assert np.array_equal(back.camera_xy, c.camera_xy) and back.method == c.method


def test_cli_export_map_and_bad_file(tmp_path, capsys):
    _calibration().save(tmp_path / "c.npz")
    assert main(["export-map", str(tmp_path / "c.npz"), "-o", str(tmp_path / "m.npz")]) == 0
    m = _arrays(tmp_path / "m.npz")
    assert m["map_x"].dtype == np.float32 and m["map_x"].shape == (240, 320)
    assert m["valid"].dtype == bool and m["valid"].all()
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    assert main(["export-map", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "m2.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("panelrectify: error:") and "Traceback" not in err
    assert not (tmp_path / "m2.npz").exists()
