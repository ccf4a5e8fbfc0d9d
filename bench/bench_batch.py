"""Benchmark of ``panelrectify batch``: full-size captures on a local Dask cluster against
sequential ``rectify`` in one process, and the workers' memory over the run.

The scene: the simulator's paper rig at full size (4896×2752 uint16 capture, 3840×2160 panel),
calibrated with the default ``smooth`` method; ``--images`` (16) smooth random 12-bit captures
as TIFFs under /tmp (deleted afterwards), rectified to float32 TIFFs.

Rows, interleaved round-robin ``--repeats`` times in one process so machine load hits all alike:
* sequential: :func:`panelrectify.rectify.rectify_file` over the images in this process with the
  calibration already loaded and warm: what ``panelrectify rectify`` runs, numba on every core;
* batch: :func:`panelrectify.batch.run_batch` on a running ``LocalCluster`` of W process workers
  (``NUMBA_NUM_THREADS = cores // W``), for each ``--workers`` W. Its first run on a fresh cluster
  (workers load the calibration and numba's cache) is reported apart, as is the cluster start.

Worker memory: every worker's RSS sampled every 50 ms (psutil) from the cluster's start to the
end of the last run. Usage: ``.venv/bin/python bench/bench_batch.py [--images 16] [--repeats 3]
[--workers 1,2]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any


sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_rectify import make_bench_image  # noqa: E402


def make_calibration(folder: Path) -> Path:
    """Simulate the paper rig's dot capture at full size, calibrate (smooth), save."""
    from panelrectify import DotGridSpec, render_pattern
    from panelrectify.calibrate.calibration import Calibration
    from panelrectify.simulate import preset_rig, simulate_capture

    rig = preset_rig("paper")
    spec = DotGridSpec.for_panel(width=rig.panel_shape[1], height=rig.panel_shape[0])
    cap = simulate_capture(render_pattern(spec), rig, seed=0)
    path = folder / "calib.npz"
    Calibration.from_capture(cap.image, spec).save(path)
    return path


class RssSampler:
    """Sample the RSS of some processes every ``period`` s in a thread, until :meth:`stop`."""

    def __init__(self, pids: dict[str, int], period: float = 0.05) -> None:
        import psutil

        self.procs = {name: psutil.Process(pid) for name, pid in pids.items()}
        self.samples: dict[str, list[tuple[float, int]]] = {name: [] for name in pids}
        self.marks: list[tuple[str, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            t = time.perf_counter()
            for name, p in self.procs.items():
                self.samples[name].append((t, p.memory_info().rss))
            self._stop.wait(0.05)

    def mark(self, label: str) -> None:
        self.marks.append((label, time.perf_counter()))

    def at(self, name: str, t: float) -> int:
        """The last sample of ``name`` at or before ``t``."""
        before = [rss for ts, rss in self.samples[name] if ts <= t]
        return before[-1] if before else self.samples[name][0][1]

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def run(images: int, repeats: int, worker_counts: list[int]) -> dict[str, Any]:
    from distributed import Client

    from panelrectify.batch import Job, local_cluster, run_batch
    from panelrectify.batch.worker import available_cores
    from panelrectify.calibrate.calibration import Calibration
    from panelrectify.io import write_image
    from panelrectify.rectify import rectify_file

    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_", dir="/tmp"))
    clusters: dict[int, tuple[Any, Any, RssSampler]] = {}
    try:
        t = time.perf_counter()
        calib_path = make_calibration(tmp)
        t_calib = time.perf_counter() - t
        inputs = []
        for i in range(images):
            inputs.append(tmp / f"cap{i:02d}.tiff")
            write_image(inputs[-1], make_bench_image(seed=i))
        t = time.perf_counter()
        calib = Calibration.load(calib_path)
        (tmp / "warm").mkdir()
        rectify_file(calib, inputs[0], tmp / "warm")
        t_seq_cold = time.perf_counter() - t  # what each `panelrectify rectify` call pays once
        start_s, cold_s = {}, {}
        for w in worker_counts:
            t = time.perf_counter()
            cluster = local_cluster(workers=w)
            client = Client(cluster)
            start_s[w] = time.perf_counter() - t
            pids = client.run(os.getpid)
            sampler = RssSampler({f"W={w} #{k}": pid for k, pid in enumerate(pids.values())})
            sampler.mark("start")
            clusters[w] = (cluster, client, sampler)
        times: dict[str, list[float]] = {"sequential": []}
        times.update({f"batch W={w}": [] for w in worker_counts})
        for rep in range(repeats + 1):  # rep 0: the batch's first run on its fresh cluster
            out = tmp / f"seq{rep}"
            out.mkdir()
            t = time.perf_counter()
            for p in inputs:
                rectify_file(calib, p, out)
            if rep:
                times["sequential"].append(time.perf_counter() - t)
            shutil.rmtree(out)
            for w, (_, client, sampler) in clusters.items():
                out = tmp / f"batch{w}-{rep}"
                t = time.perf_counter()
                res = run_batch([Job(calib_path, inputs, out)], scheduler=client)
                dt = time.perf_counter() - t
                if res.exit_code or len(res.records) != images:
                    raise RuntimeError(f"batch failed: {res.failed[:1]}")
                sampler.mark(f"end {rep}")
                (times[f"batch W={w}"].append(dt) if rep else cold_s.__setitem__(w, dt))
                shutil.rmtree(out)
        memory = []
        for w, (_, _, sampler) in clusters.items():
            sampler.stop()
            times_ = [t for _, t in sampler.marks]  # start, end 0, end 1, ...
            for name, samples in sampler.samples.items():
                runs = []
                for a, b in zip(times_, times_[1:]):  # each batch run: (peak, at its end)
                    inside = [r for t, r in samples if a < t <= b] or [sampler.at(name, b)]
                    runs.append((max(inside) / 2**20, sampler.at(name, b) / 2**20))
                memory.append(dict(worker=name, samples=len(samples),
                                   idle_mb=sampler.at(name, times_[0]) / 2**20, runs=runs))
        return dict(images=images, repeats=repeats, cores=available_cores(), calibrate_s=t_calib,
                    seq_cold_s=t_seq_cold, start_s=start_s, cold_s=cold_s,
                    times={k: statistics.median(v) for k, v in times.items()}, all_times=times,
                    memory=memory, load=(load0, os.getloadavg()))
    finally:
        for cluster, client, sampler in clusters.values():
            sampler.stop()
            client.close()
            cluster.close()
        shutil.rmtree(tmp, ignore_errors=True)


def print_tables(r: dict[str, Any]) -> None:
    n = r["images"]
    seq = r["times"]["sequential"]
    cores = r["cores"]
    print(f"\n### batch: {n} full-size captures (4896x2752 uint16 -> 3840x2160 float32 TIFF), "
          f"median of {r['repeats']} interleaved runs, {cores} cores")
    print(f"load average {r['load'][0][0]:.2f} at start, {r['load'][1][0]:.2f} at end\n")
    print(f"| run | {n} images, s | images/s | time / sequential |")
    print("|---|---|---|---|")
    print(f"| sequential `rectify_file` in one process ({cores} numba threads), warm | {seq:.2f} | "
          f"{n / seq:.1f} | 1.00 |")
    for w in r["start_s"]:
        t = r["times"][f"batch W={w}"]
        print(f"| `batch`, LocalCluster {w} worker(s) x {max(1, cores // w)} numba thread(s), warm | "
              f"{t:.2f} | {n / t:.1f} | {t / seq:.2f} |")
    for w in r["start_s"]:
        t = r["cold_s"][w]
        print(f"| `batch` first run on a fresh {w}-worker cluster (workers load the calibration) | "
              f"{t:.2f} | {n / t:.1f} | {t / seq:.2f} |")
    print()
    print("one-off costs: " + ", ".join(
        [f"`Calibration.load` + first rectify in this process {r['seq_cold_s']:.2f} s"]
        + [f"start of a {w}-worker cluster {s:.2f} s" for w, s in r["start_s"].items()]))
    print("\nall runs, s: " + "; ".join(f"{k}: {', '.join(f'{x:.2f}' for x in v)}"
                                        for k, v in r["all_times"].items()))
    runs = len(r["memory"][0]["runs"])
    print("\n### worker memory: RSS in MB, sampled every 50 ms; peak / at the end of each batch run "
          "(run 1 on the fresh cluster)\n")
    print("| worker | samples | idle after start | " + " | ".join(f"run {k + 1}" for k in range(runs)) + " |")
    print("|---|---|---|" + "---|" * runs)
    for m in r["memory"]:
        cells = " | ".join(f"{peak:.0f} / {end:.0f}" for peak, end in m["runs"])
        print(f"| {m['worker']} | {m['samples']} | {m['idle_mb']:.0f} | {cells} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts to compare")
    a = ap.parse_args()
    import logging

    import distributed  # noqa: F401 - sets up its loggers on import; quiet them after

    logging.getLogger("distributed").setLevel(logging.ERROR)  # the clusters' shutdown chatter
    print_tables(run(a.images, a.repeats, [int(w) for w in a.workers.split(",")]))


if __name__ == "__main__":
    main()
