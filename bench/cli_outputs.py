"""Run every command of the command line on small simulated scenes and fingerprint what it writes,
so that a refactor can show its outputs are bit-identical.

Each command runs in its own process (``python -m panelrectify ...``), in one scratch folder. The
fingerprint of a run is, per output file, a SHA-256 of its content: the pixels of TIFF/PNG images
(not their metadata), each array of an ``.npz``, the JSON with its timing fields removed, and the
text of HTML reports and of stdout with durations masked. ``diff`` lists what differs.

Usage::

    .venv/bin/python bench/cli_outputs.py dump before.json
    .venv/bin/python bench/cli_outputs.py dump after.json
    .venv/bin/python bench/cli_outputs.py diff before.json after.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

# durations and dates in printed text: "(1.23 s)", "12.3 ms", "2026-12-22 06:40"
_TIMING = re.compile(r"\d+(\.\d+)?\s?(s|ms|µs|us|min)\b|\d{4}-\d\d-\d\d[ T]\d\d:\d\d(:\d\d(\.\d+)?)?(Z|[+-]\d\d:?\d\d)?"
                     r"|\bt_[a-z_]+=\S+|\d+(\.\d+)? ?(Mpx|MB|GB)?/s")
_TIMING_KEYS = re.compile(r"(^|_)(time|times|seconds|elapsed|wall|cpu|started|finished|date|created|host|"
                          r"duration|timings|s_per|per_s|version|python|platform|worker)(_|$)|_s$|_ms$")


_ROOT = Path("/nonexistent")  # the scratch folder, masked in file contents


def _scrub(obj):
    if isinstance(obj, dict):
        return {k: _scrub(v) for k, v in sorted(obj.items()) if not _TIMING_KEYS.search(str(k))}
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    if isinstance(obj, str):
        return _TIMING.sub("T", obj)
    return obj


def _h(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def fingerprint(path: Path) -> dict[str, str] | str:
    suf = path.suffix.lower()
    if suf in (".tif", ".tiff"):
        import tifffile

        a = tifffile.imread(path)
        return f"{a.dtype}{a.shape}:{_h(np.ascontiguousarray(a).tobytes())}"
    if suf == ".png":
        import cv2

        a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        return f"{a.dtype}{a.shape}:{_h(a.tobytes())}"
    if suf == ".npz":
        with np.load(path, allow_pickle=False) as z:
            out = {}
            for k in sorted(z.files):
                a = z[k]
                if a.dtype.kind == "U" and a.ndim == 0:
                    try:
                        out[k] = _h(json.dumps(_scrub(json.loads(str(a))), sort_keys=True).encode())
                        continue
                    except ValueError:
                        pass
                if _TIMING_KEYS.search(k):
                    continue
                out[k] = f"{a.dtype}{a.shape}:{_h(np.ascontiguousarray(a).tobytes())}"
            return out
    if suf == ".json":  # the scrubbed document itself, so that a diff shows the key
        return json.dumps(_scrub(json.loads(path.read_text().replace(str(_ROOT), "D"))), sort_keys=True)
    if suf == ".html":  # masked text, each embedded image replaced by its hash
        text = _TIMING.sub("T", path.read_text(errors="replace").replace(str(_ROOT), "D"))
        text = re.sub(r'data-key="[^"]*(timings|_s)"[^>]*>[^<]*<', "T<", text)
        return re.sub(r"base64,([A-Za-z0-9+/=]+)", lambda m: "b64:" + _h(m.group(1).encode()), text)
    if suf == ".jsonl":
        return [json.dumps(_scrub(json.loads(line.replace(str(_ROOT), "D"))), sort_keys=True)
                for line in path.read_text().splitlines() if line.strip()]
    if suf in (".txt", ".md", ".csv"):
        return _h(_TIMING.sub("T", path.read_text(errors="replace")).encode())
    return _h(path.read_bytes())


def commands(d: Path) -> list[tuple[str, list[str]]]:
    ms = d / "set"
    return [
        ("pattern", ["pattern", "--panel", "960x540", "--pitch", "20", "--dot", "3", "-o", f"{d}/pat"]),
        ("pattern-sparse", ["pattern", "--panel", "960x540", "--sparse", "3", "-o", f"{d}/lumpat"]),
        ("pattern-full", ["pattern", "--panel", "480x270", "--full", "--level", "200", "-o", f"{d}/fullpat"]),
        ("simulate", ["simulate", "--lens", "barrel", "--scale", "0.25", "--pattern", f"{d}/pat",
                      "-o", f"{d}/cap.tiff", "--truth", f"{d}/truth.npz", "--dust", "3", "--seed", "4"]),
        ("measure-set", ["simulate", "--lens", "barrel", "--scale", "0.2", "--measure-set", str(ms),
                         "--sparse", "3", "--seed", "2"]),
        ("calibrate", ["calibrate", f"{d}/cap.tiff", "--pattern", f"{d}/pat/pattern.json", "-o", f"{d}/cal.npz"]),
        ("calibrate-set", ["calibrate", f"{ms}/dots.tiff", "--pattern", f"{ms}/pattern.json",
                           "-o", f"{d}/calset.npz"]),
        ("export-map", ["export-map", f"{d}/cal.npz", "-o", f"{d}/map.npz"]),
        ("rectify", ["rectify", f"{d}/cal.npz", f"{d}/cap.tiff", "-o", f"{d}/rect"]),
        ("rectify-u16", ["rectify", f"{d}/cal.npz", f"{d}/cap.tiff", "-o", f"{d}/rect16", "--dtype", "uint16"]),
        ("measure", ["measure", f"{d}/calset.npz", *[str(p) for p in sorted(ms.glob("sparse-3-*.tiff"))],
                     "--sparse", "3", "--dark", *[str(p) for p in sorted(ms.glob("dark-*.tiff"))],
                     "--flat", *[str(p) for p in sorted(ms.glob("flat-*.tiff")) if "dark" not in p.name],
                     "--flat-dark", *[str(p) for p in sorted(ms.glob("flat-dark-*.tiff"))],
                     "--exposure", "MSEXP", "--flat-exposure", "MSFEXP", "--flat-luminance", "1000",
                     "-o", f"{d}/lum.tiff", "--sigma", f"{d}/sig.tiff", "--mura", f"{d}/mura.tiff",
                     "--defects", f"{d}/defects.json", "--report", f"{d}/measure.json"]),
        ("report", ["report", f"{d}/cal.npz", "--capture", f"{d}/cap.tiff", "-o", f"{d}/report.html"]),
        ("report-measure", ["report", f"{d}/calset.npz", "--capture", f"{ms}/dots.tiff", "-o",
                            f"{d}/report-m.html", "--luminance", f"{d}/lum.tiff", "--mura", f"{d}/mura.tiff",
                            "--defects", f"{d}/defects.json", "--measurement-json", f"{d}/measure.json"]),
        ("batch", ["batch", f"{d}/cal.npz", f"{d}/cap.tiff", "-o", f"{d}/batch", "--workers", "1",
                   "--no-progress"]),
        ("evaluate", ["evaluate", "--lens", "barrel", "--scale", "0.25", "--no-psnr", "--json", f"{d}/eval.json"]),
        ("bad-pattern", ["calibrate", f"{d}/cap.tiff", "--pattern", f"{d}/cap.tiff", "-o", f"{d}/x.npz"]),
        ("bad-size", ["measure", f"{d}/calset.npz", f"{d}/cap.tiff", "--sparse", "3", "--flat",
                      f"{d}/cap.tiff", f"{d}/cap.tiff", "-o", f"{d}/x.tiff"]),
    ]


def dump(out: Path) -> None:
    result: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        global _ROOT
        _ROOT = d
        for name in [n for n, _ in commands(d)]:
            argv = dict(commands(d))[name]  # rebuilt now: its globs see what earlier commands wrote
            if name == "measure":
                meta = json.loads((d / "set" / "measure-set.json").read_text())
                argv = [str(meta.get("exposure_ms")) if a == "MSEXP" else
                        str(meta.get("flat_exposure_ms")) if a == "MSFEXP" else a for a in argv]
            before = {p for p in d.rglob("*") if p.is_file()}
            proc = subprocess.run([sys.executable, "-m", "panelrectify", *argv], capture_output=True, text=True)
            after = {p for p in d.rglob("*") if p.is_file()}
            files = {str(p.relative_to(d)): fingerprint(p) for p in sorted(after - before)}
            stdout = proc.stdout.split("### Table II")[0]  # the evaluation's timing table is not compared
            result[name] = {"rc": proc.returncode, "stdout": _TIMING.sub("T", stdout.replace(tmp, "D")),
                            "stderr": _TIMING.sub("T", proc.stderr.replace(tmp, "D")), "files": files}
            print(f"{name}: rc {proc.returncode}, {len(files)} files", file=sys.stderr)
            if proc.returncode not in (0, 2) or (proc.returncode == 2 and not name.startswith("bad")):
                print(proc.stderr[-2000:], file=sys.stderr)
    out.write_text(json.dumps(result, indent=1, sort_keys=True))


def diff(a: Path, b: Path) -> int:
    A, B = json.loads(a.read_text()), json.loads(b.read_text())
    bad = 0
    for name in sorted(set(A) | set(B)):
        x, y = A.get(name), B.get(name)
        if x == y:
            continue
        bad += 1
        print(f"== {name}")
        if x is None or y is None:
            print("   only in one dump")
            continue
        for k in ("rc", "stdout", "stderr"):
            if x[k] != y[k]:
                print(f"   {k}:\n   - {x[k]!r}\n   + {y[k]!r}")
        for f in sorted(set(x["files"]) | set(y["files"])):
            u, v = x["files"].get(f), y["files"].get(f)
            if isinstance(u, list) and isinstance(v, list):
                u, v = "\n".join(u), "\n".join(v)
            if u != v and isinstance(u, str) and isinstance(v, str) and len(u) > 100:
                import difflib

                for line in list(difflib.unified_diff(u.replace("><", ">\n<").splitlines(),
                                                      v.replace("><", ">\n<").splitlines(), lineterm="", n=0))[2:12]:  # noqa: E501
                    print(f"   {f}: {line[:300]}")
            elif u != v:
                print(f"   {f}: {u} -> {v}")
    print(f"{len(set(A) | set(B)) - bad} commands identical, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=("dump", "diff"))
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path, nargs="?")
    args = ap.parse_args()
    if args.command == "dump":
        dump(args.a)
    else:
        sys.exit(diff(args.a, args.b))
