"""Dump what detection and calibration produce on fixed captures, and diff two dumps bit for bit.

For a change that must leave detection unchanged (a refactor, a speed-up): dump with the old
checkout's interpreter, dump with the new one, diff. Captures: full-size "paper", "barrel",
"fisheye" (weighted and thresholded centroids; "paper" also ``method="local"`` and dark dots), a
dirty full-size "barrel" capture (the robustness suite's dirt, seed 3), the UCL and BoofCV
photographs of ``../shared/realdata``. Works with the layout before issue #9 (``grid``, ``printed``)
and after it (``detection``).

Usage::

    OLD/.venv/bin/python bench/detection_outputs.py dump old.npz
    .venv/bin/python bench/detection_outputs.py dump new.npz
    .venv/bin/python bench/detection_outputs.py diff old.npz new.npz
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("command", choices=("dump", "diff"))
ap.add_argument("a", type=Path, help="dump: the file to write; diff: the first dump")
ap.add_argument("b", type=Path, nargs="?", help="diff: the second dump")
ap.add_argument("--realdata", type=Path,
                default=Path(__file__).resolve().parents[1].parent / "shared" / "realdata")
args = ap.parse_args()


def log(*a, **k):
    print(*a, **k, file=sys.stderr)


if args.command == "diff":
    a, b = np.load(args.a), np.load(args.b)
    ka, kb = set(a.files) - {"meta"}, set(b.files) - {"meta"}
    print("only in the first:", sorted(ka - kb))
    print("only in the second:", sorted(kb - ka))
    nd = 0
    for k in sorted(ka & kb):
        x, y = a[k], b[k]
        same = (x.shape == y.shape and x.dtype == y.dtype
                and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"))
        if not same:
            nd += 1
            print("DIFF", k, x.shape, y.shape, x.dtype, y.dtype,
                  np.nanmax(np.abs(x - y)) if x.shape == y.shape and x.dtype.kind in "fiu" else "")
    print(f"{len(ka & kb) - nd} of {len(ka & kb)} common arrays bit-identical")
    ma, mb = json.loads(str(a["meta"])), json.loads(str(b["meta"]))
    for k in sorted(ma):
        if ma[k] != mb.get(k):
            ra, rb = ma[k].get("rejected"), mb[k].get("rejected")
            if ra is not None and rb is not None and ra != rb:
                print("META rejected differ", k, len(ra), len(rb))
                sa, sb = {tuple(r) for r in ra}, {tuple(r) for r in rb}
                for r in sorted(sa - sb)[:5]:
                    print("   first only", r)
                for r in sorted(sb - sa)[:5]:
                    print("   second only", r)
            for f in ma[k]:
                if f != "rejected" and ma[k][f] != mb[k].get(f):
                    print("META", k, f, ma[k][f], mb[k].get(f))
        else:
            print("meta same", k, "rejected:", len(ma[k].get("rejected", [])))
    sys.exit(0)

OUT, REALDATA = args.a, args.realdata
from panelrectify import DotGridSpec, render_pattern  # noqa: E402
from panelrectify.calibrate.calibration import Calibration  # noqa: E402
from panelrectify.io import read_image  # noqa: E402
from panelrectify.simulate import Defects, Photometry, preset_rig, simulate_capture  # noqa: E402

try:  # the layout of issue #9
    from panelrectify.detection import (boofcv_circle_regular_spec, detect_grid,
                                        detect_printed_grid, ucl_photographed_spec)
    NEW = True
except ImportError:  # the layout before it
    from panelrectify.grid import detect_grid
    from panelrectify.printed import (boofcv_circle_regular_spec, detect_printed_grid,
                                      ucl_photographed_spec)
    NEW = False

def det_grid(img, spec, **kw):
    c = kw.pop("centroid", None)
    if c is not None:
        kw["centroid" if NEW else "centroider"] = c
    return detect_grid(img, spec, **kw)

def rej_list(rs):
    out = []
    for r in rs:
        if isinstance(r, tuple):
            out.append((int(r[0]), int(r[1]), str(r[2])))
        else:
            out.append((int(r.i), int(r.j), str(r.reason)))
    return out

out = {}
meta = {}
def put(key, det):
    out[key + "/camera_xy"] = det.camera_xy
    out[key + "/found"] = det.found
    m = getattr(det, "measurement", None)
    if m is not None:
        for f in ("xy", "flux", "area", "peak", "background", "ok", "code"):
            out[key + "/m_" + f] = getattr(m, f)
    H = getattr(det, "H_cam_panel", None)
    if H is not None and hasattr(H, "matrix") and hasattr(det, "stats") and det.stats.get("method"):
        out[key + "/H"] = H.matrix
    meta[key] = {"rejected": rej_list(getattr(det, "rejected", []) or []),
                 "orientation": float(getattr(det, "orientation_deg", getattr(det, "rotation_deg", np.nan)))}

def full(lens, dirt=False, seed=0):
    rig = preset_rig(lens, scale=1.0)
    h, w = rig.panel_shape
    spec = DotGridSpec.for_panel(width=w, height=h, pitch=40, dot=3)
    kw = dict(photometry=Photometry(full_well=1500, vignetting=0.8),
              defects=Defects(missing_dots=0.05, dust=40, hot_pixels=500, particles=50, saturated_dots=20)) if dirt else {}
    cap = simulate_capture(render_pattern(spec), rig, seed=seed, spec=spec, **kw)
    return spec, cap

t0 = time.time()
for lens in ("paper", "barrel", "fisheye"):
    spec, cap = full(lens)
    put(f"{lens}/weighted", det_grid(cap.image, spec, centroid="weighted"))
    put(f"{lens}/threshold", det_grid(cap.image, spec, centroid="threshold"))
    if lens == "paper":
        put(f"{lens}/local", det_grid(cap.image, spec, method="local"))
        dark = (4095 - cap.image).astype(np.uint16)
        put(f"{lens}/dark", det_grid(dark, spec, polarity="dark", centroid="weighted"))
    c = Calibration.from_capture(cap.image, spec)
    out[f"{lens}/calib_camera_xy"] = c.camera_xy
    for k, v in c.model.to_arrays().items():
        out[f"{lens}/model/{k}"] = v
    meta[f"{lens}/calib"] = {"rejected": [(r["i"], r["j"], r["reason"]) for r in c.report["rejected"]],
                             "n_found": c.report["n_found"], "orientation": c.report["orientation_deg"],
                             "res": c.report["in_sample_residual_cam_px"]}
    log(lens, "done", round(time.time() - t0, 1), flush=True)

spec, cap = full("barrel", dirt=True, seed=3)
put("dirty/weighted", det_grid(cap.image, spec, centroid="weighted"))
for method in ("smooth", "guided"):
    c = Calibration.from_capture(cap.image, spec, method=method)
    out[f"dirty/{method}/calib_camera_xy"] = c.camera_xy
    for k, v in c.model.to_arrays().items():
        out[f"dirty/{method}/model/{k}"] = v
    meta[f"dirty/{method}"] = {"rejected": [(r["i"], r["j"], r["reason"]) for r in c.report["rejected"]],
                               "n_found": c.report["n_found"], "res": c.report["in_sample_residual_cam_px"]}
log("dirty done", round(time.time() - t0, 1), flush=True)

R = str(REALDATA) + "/"
for n in (0, 2, 5, 7):
    img = read_image(R + f"ucl_laparoscope_dotgrid/calib.left.images.{n}.png", mono=False)
    put(f"ucl{n}", detect_printed_grid(img, ucl_photographed_spec()))
for n in range(6):
    img = read_image(R + f"boofcv_circle_regular/image0000{n}.jpg", mono=False)
    put(f"boof{n}", detect_printed_grid(img, boofcv_circle_regular_spec()))
import cv2
img = read_image(R + "ucl_laparoscope_dotgrid/calib.left.images.0.png", mono=False)
grey = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
c = Calibration.from_capture(grey, ucl_photographed_spec())
out["ucl0/calib_camera_xy"] = c.camera_xy
out["ucl0/H"] = c.H_cam_panel.matrix
meta["ucl0/calib"] = {"n_found": c.report["n_found"], "res": c.report["in_sample_residual_cam_px"],
                      "orientation": c.report["orientation_deg"]}
log("printed done", round(time.time() - t0, 1), flush=True)
out["meta"] = np.array(json.dumps(meta))
np.savez(OUT, **out)
