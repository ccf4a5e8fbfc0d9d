"""Is ``centroid="epsf"`` a default candidate? The smooth map with the ePSF centres on every lens
of ``bench_accuracy.py`` (same scenes, same figures), beside the stored weighted-centroid figures.

Usage: ``.venv/bin/python bench/bench_epsf_default.py [--size full|small]``
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_accuracy as A  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", choices=tuple(A.SIZES), default="full")
    a = ap.parse_args(argv)
    A.VARIANTS["smooth-epsf"] = ("smooth", "epsf")
    stored = A.load_expected()[a.size]
    print(f"## smooth map: ePSF centres against the stored weighted ones ({a.size}; load "
          f"{os.getloadavg()[0]:.1f})\n")
    print("| lens | map RMS epsf / weighted | map max epsf / weighted | strip RMS epsf / weighted | verdict |")
    print("|---|---|---|---|---|")
    for lens in A.LENSES:
        scene = A.make_scene(lens, a.size)
        f = A.figures(scene, "smooth-epsf")
        w = stored[lens]["smooth"]
        win = all(f[k] <= 1.02 * w[k] for k in ("map_rms", "map_max", "strip_rms"))
        print(f"| {lens} | {f['map_rms']:.5f} / {w['map_rms']:.5f} | {f['map_max']:.5f} / "
              f"{w['map_max']:.5f} | {f['strip_rms']:.5f} / {w['strip_rms']:.5f} | "
              f"{'wins or ties' if win else 'loses'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
