"""Running a batch on Dask: the tasks, the workers' calibration cache, the cluster, the client loop.

Each task is one output: a function of a calibration, its input captures and the output path
(:data:`TASK_KINDS`; ``"rectify"`` runs :func:`panelrectify.rectify.rectify_file`, exactly what
``panelrectify rectify`` runs). A worker process loads each calibration once and keeps it
(:class:`CalibrationCache`). The client submits the tasks that are not done, appends each
finished task's record to its folder's manifest, and shows progress.

Threading: a local cluster has process workers running one task at a time
(``threads_per_worker=1``) with ``NUMBA_NUM_THREADS = cores // workers``, so workers × numba
threads ≤ cores and no two threads of one process launch numba parallel kernels at once (numba's
``workqueue`` layer aborts the process if they do; ``omp`` and ``tbb`` would allow it). Workers
started with more threads stay safe: :func:`~panelrectify.rectify.rectify_file` serialises its
compute step per process.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..errors import CalibrationFileError, InvalidInputError, PanelRectifyError
from ..rectify import rectify_file
from ..rectify.stream import Progress
from .jobs import Job, plan_outputs
from .manifest import Manifest

__all__ = [
    "TASK_KINDS",
    "BatchResult",
    "CalibrationCache",
    "available_cores",
    "local_cluster",
    "run_batch",
    "run_task",
    "worker_info",
]

TaskFn = Callable[..., Path]


def _rectify_task(calib: Any, inputs: Sequence[str], output: str, *, dtype: str, fill: float | None) -> Path:
    (src,) = inputs
    written = rectify_file(calib, src, Path(output).parent, dtype=dtype, fill=fill)  # type: ignore[arg-type]
    if str(written) != output:  # output_path named it on the client too; a mismatch is a bug
        raise RuntimeError(f"rectify_file wrote {str(written)!r}, the batch planned {output!r}")
    return written


# kind -> fn(calibration, input paths, output path, **options) -> the file written. The luminance
# measurement (one set of S² captures per job) is to be one more kind here.
TASK_KINDS: dict[str, TaskFn] = {"rectify": _rectify_task}


def available_cores() -> int:
    """CPU cores this process may run on (``os.sched_getaffinity``, else ``os.cpu_count``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class CalibrationCache:
    """Calibrations loaded by one worker process, kept for the tasks that follow (LRU).

    Keyed by absolute path and the file's identity as this worker sees it (size, mtime_ns), so a
    calibration rewritten during a batch is loaded again. ``size`` is checked against what the
    client saw: a worker that sees another file under the same path (no shared filesystem)
    fails its tasks with a clear error.
    """

    def __init__(self, max_items: int = 2) -> None:
        self.max_items = max_items
        self.loads = 0
        self._items: OrderedDict[tuple[str, int, int], Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, path: str, size: int) -> tuple[Any, bool]:
        """The calibration at ``path`` and whether this call loaded it."""
        from ..calibration import Calibration

        try:
            st = os.stat(path)
        except OSError as exc:
            raise CalibrationFileError(
                f"calibration {path!r} cannot be read on worker {socket.gethostname()} "
                f"({exc.strerror}); every worker must see the client's paths (a shared filesystem)"
            ) from None
        if st.st_size != size:
            raise CalibrationFileError(
                f"calibration {path!r} is {st.st_size} bytes on worker {socket.gethostname()}, but "
                f"{size} bytes on the client; every worker must see the same files, unchanged "
                f"while the batch runs"
            )
        key = (path, st.st_size, st.st_mtime_ns)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key], False
            calib = Calibration.load(path)
            self._items[key] = calib
            self.loads += 1
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)
            return calib, True


_CACHE = CalibrationCache()


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one task (on a worker) and return its manifest record; never raises for a bad input.

    ``task``: ``kind``, ``calibration`` (absolute path), ``calibration_bytes``, ``inputs``
    (absolute paths), ``output`` (absolute path), ``options`` (keyword arguments of the kind).
    The record holds ``input`` (a path, or a list for a task of several captures), ``output``,
    ``status`` (``"ok"`` or ``"failed"``), ``seconds``, ``error`` (one line, or None),
    ``bytes`` (the output's size), the settings, ``worker`` and ``calibration_loaded``.
    """
    t0 = time.perf_counter()
    inputs = list(task["inputs"])
    rec: dict[str, Any] = {
        "input": inputs[0] if len(inputs) == 1 else inputs,
        "output": task["output"],
        "kind": task["kind"],
        "calibration": task["calibration"],
        **task["settings"],
    }
    loaded = False
    try:
        calib, loaded = _CACHE.get(task["calibration"], task["calibration_bytes"])
        written = TASK_KINDS[task["kind"]](calib, inputs, task["output"], **task["options"])
        rec.update(status="ok", error=None, bytes=written.stat().st_size)
    except PanelRectifyError as exc:
        rec.update(status="failed", error=_one_line(str(exc)), bytes=None)
    except Exception as exc:  # noqa: BLE001 - a task reports its failure; the batch goes on
        rec.update(status="failed", error=_one_line(f"{type(exc).__name__}: {exc}"), bytes=None)
    rec.update(seconds=round(time.perf_counter() - t0, 4), worker=_worker_name(),
               calibration_loaded=loaded)
    return rec


def worker_info() -> dict[str, Any]:
    """What a worker runs with: host, cores, Dask threads, numba threads, panelrectify version."""
    import numba

    from .. import __version__

    return {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "cores": available_cores(),
        "nthreads": _worker_nthreads(),
        "numba_threads": int(numba.config.NUMBA_NUM_THREADS),
        "panelrectify": __version__,
    }


def local_cluster(*, workers: int | None = None, quiet: bool = True) -> Any:
    """A ``distributed.LocalCluster`` on this machine, set up for rectifying (module docstring).

    ``workers`` process workers (default: one per core, at most 8), one Dask thread each,
    ``NUMBA_NUM_THREADS = cores // workers``; scheduler and workers listen on 127.0.0.1 only;
    no dashboard.

    Raises
    ------
    InvalidInputError
        ``workers`` is not an integer in 1 … cores.
    """
    from distributed import LocalCluster

    cores = available_cores()
    n = _worker_count(workers, cores)
    return LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, silence_logs=logging.ERROR if quiet else logging.WARNING,
        env={"NUMBA_NUM_THREADS": str(max(1, cores // n))},
    )


def _worker_count(workers: int | None, cores: int) -> int:
    n = min(cores, 8) if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= cores:
        raise InvalidInputError(
            f"workers must be an integer from 1 to {cores} (the cores here: workers x numba "
            f"threads must not exceed them), got {workers!r}"
        )
    return n


@dataclass
class BatchResult:
    """What a batch did: the records of the tasks it ran (in finishing order), and the rest.

    ``exit_code``: 0 when nothing failed (all done, run now or before), 1 when some task failed.
    """

    records: list[dict[str, Any]] = field(default_factory=list)
    skipped: int = 0
    seconds: float = 0.0
    workers: dict[str, dict[str, Any]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r["status"] != "ok"]

    @property
    def exit_code(self) -> int:
        return 1 if self.failed else 0


def run_batch(
    jobs: Sequence[Job],
    *,
    scheduler: str | Any | None = None,
    workers: int | None = None,
    dtype: Literal["float32", "uint16"] = "float32",
    fill: float | None = None,
    progress: bool | None = None,
    connect_timeout: float = 10.0,
) -> BatchResult:
    """Rectify every image of every job on Dask; skip what each folder's manifest says is done.

    Parameters
    ----------
    jobs : sequence of Job
    scheduler : str or distributed.Client, optional
        Address of a running scheduler (``"tcp://host:8786"``) or a connected client; ``None``
        starts a :func:`local_cluster` for this batch.
    workers : int, optional
        Workers of the local cluster (not allowed with ``scheduler``).
    dtype, fill
        As in :func:`panelrectify.rectify.rectify_file`.
    progress : bool, optional
        Progress bar on stderr; ``None``: only when stderr is a terminal.
    connect_timeout : float
        Seconds to wait for the scheduler and for its first worker.

    Returns
    -------
    BatchResult
        A failing input is a record with ``"status": "failed"`` (and ``exit_code`` 1), not an
        exception.

    Raises
    ------
    InvalidInputError, CalibrationFileError
        Before any task runs: bad options, a calibration that does not load, colliding outputs,
        a done output made with other settings, a locked folder, no scheduler or workers.
    """
    t0 = time.perf_counter()
    settings = {"dtype": dtype, "fill": _check_options(dtype, fill)}
    if scheduler is not None and workers is not None:
        raise InvalidInputError("workers applies to the local cluster only; drop it or the scheduler")
    if scheduler is None:
        _worker_count(workers, available_cores())
    if not jobs:
        raise InvalidInputError("no jobs given; give at least one calibration and its images")
    plan = plan_outputs(jobs)
    sizes = _check_calibrations(jobs)
    result = BatchResult()
    manifests: dict[Path, Manifest] = {}
    try:
        tasks = []
        for job, outs in zip(jobs, plan):
            if job.out not in manifests:
                manifests[job.out] = Manifest.open(job.out)
            m = manifests[job.out]
            task_settings = {"kind": "rectify", "calibration": str(job.calibration), **settings}
            for src, out in zip(job.images, outs):
                m.remove_stale_temporaries(out)
                if m.is_done(str(src), out, task_settings):
                    result.skipped += 1
                    continue
                tasks.append({
                    "kind": "rectify", "calibration": str(job.calibration),
                    "calibration_bytes": sizes[job.calibration], "inputs": [str(src)],
                    "output": str(out), "settings": settings,
                    "options": {"dtype": dtype, "fill": fill},
                })
        if tasks:
            with _connect(scheduler, workers, connect_timeout) as client:
                result.workers, result.warnings = _check_workers(client)
                _run_tasks(client, tasks, manifests, result, progress)
    finally:
        for m in manifests.values():
            m.close()
    result.seconds = time.perf_counter() - t0
    return result


def _run_tasks(client: Any, tasks: list[dict[str, Any]], manifests: dict[Path, Manifest],
               result: BatchResult, progress: bool | None) -> None:
    from distributed import as_completed

    enabled = sys.stderr.isatty() if progress is None else progress
    bar = Progress(len(tasks), enabled=enabled, label="batch")
    tag = os.urandom(4).hex()
    futures, by_key = [], {}
    for k, task in enumerate(tasks):  # earlier jobs first, so workers keep their calibration
        f = client.submit(run_task, task, key=f"panelrectify-{task['kind']}-{tag}-{k}",
                          pure=False, priority=-k)
        futures.append(f)
        by_key[f.key] = task
    n_failed = 0
    try:
        for f in as_completed(futures):
            task = by_key.pop(f.key)
            try:
                rec = f.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: record it, go on
                rec = _client_side_failure(task, exc)
            manifests[Path(rec["output"]).parent].append(rec)
            result.records.append(rec)
            n_failed += rec["status"] != "ok"
            bar.update(len(result.records), note=f", {n_failed} failed" if n_failed else "")
            f.release()
    finally:
        bar.close()


def _client_side_failure(task: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    inputs = task["inputs"]
    return {
        "input": inputs[0] if len(inputs) == 1 else inputs, "output": task["output"],
        "kind": task["kind"], "calibration": task["calibration"], **task["settings"],
        "status": "failed", "error": _one_line(f"{type(exc).__name__}: {exc}"), "bytes": None,
        "seconds": None, "worker": None, "calibration_loaded": False,
    }


class _Connection:
    """``with _connect(...) as client``: a client to the given scheduler or to a new local cluster."""

    def __init__(self, client: Any, cluster: Any, owned: bool) -> None:
        self.client, self.cluster, self.owned = client, cluster, owned

    def __enter__(self) -> Any:
        return self.client

    def __exit__(self, *exc: object) -> None:
        if self.owned:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()


def _connect(scheduler: str | Any | None, workers: int | None, timeout: float) -> _Connection:
    from distributed import Client

    if scheduler is None:
        cluster = local_cluster(workers=workers)
        try:
            return _Connection(Client(cluster), cluster, owned=True)
        except BaseException:
            cluster.close()
            raise
    if not isinstance(scheduler, str):  # a connected distributed.Client
        return _Connection(scheduler, None, owned=False)
    try:
        client = Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InvalidInputError(
            f"cannot connect to the Dask scheduler at {scheduler!r} ({type(exc).__name__}: {exc}); "
            f"is `dask scheduler` running there and reachable?"
        ) from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        client.close()
        raise InvalidInputError(
            f"the Dask scheduler at {scheduler!r} has no workers after {timeout:g} s; start some "
            f"with `dask worker {scheduler}`"
        ) from None
    return _Connection(client, None, owned=True)


def _check_workers(client: Any) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Ask every worker what it runs with; refuse workers without this panelrectify."""
    from .. import __version__

    try:
        info = client.run(worker_info)
    except Exception as exc:  # noqa: BLE001 - e.g. ModuleNotFoundError on a worker
        raise InvalidInputError(
            f"the Dask workers cannot run panelrectify ({type(exc).__name__}: {exc}); install "
            f"panelrectify {__version__} on every worker"
        ) from None
    bad = sorted({i["panelrectify"] for i in info.values()} - {__version__})
    if bad:
        raise InvalidInputError(
            f"Dask workers run panelrectify {', '.join(bad)}, this client {__version__}; install the "
            f"same version everywhere"
        )
    warnings = []
    hosts: dict[str, list[dict[str, Any]]] = {}
    for i in info.values():
        hosts.setdefault(i["host"], []).append(i)
    for host, ws in sorted(hosts.items()):
        used = sum(w["nthreads"] * w["numba_threads"] for w in ws)
        if used > ws[0]["cores"]:
            warnings.append(
                f"host {host}: Dask threads x numba threads over its {len(ws)} worker(s) = {used} > "
                f"{ws[0]['cores']} cores; start its workers with NUMBA_NUM_THREADS="
                f"{max(1, ws[0]['cores'] // sum(w['nthreads'] for w in ws))}"
            )
    return info, warnings


def _check_options(dtype: str, fill: float | None) -> str | None:
    """Validate ``dtype`` and ``fill`` once, before any task; returns ``fill`` as recorded."""
    if dtype not in ("float32", "uint16"):
        raise InvalidInputError(f"dtype must be 'float32' or 'uint16', got {dtype!r}")
    if fill is None:
        return None
    try:
        f = float(fill)
    except (TypeError, ValueError):
        raise InvalidInputError(f"fill must be a number, got {fill!r}") from None
    if dtype == "uint16" and not (f == f and f == int(f) and 0 <= f <= 65535):
        raise InvalidInputError(
            f"fill={fill!r} cannot be stored in a uint16 image; pass an integer in [0, 65535]"
        )
    return repr(f)


def _check_calibrations(jobs: Sequence[Job]) -> dict[Path, int]:
    """Load each calibration once here, so a bad one stops the batch before it starts."""
    from ..calibration import Calibration

    sizes = {}
    for job in jobs:
        if job.calibration not in sizes:
            Calibration.load(job.calibration)
            sizes[job.calibration] = job.calibration.stat().st_size
    return sizes


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):  # not on a Dask worker
        return f"{socket.gethostname()}:{os.getpid()}"


def _worker_nthreads() -> int:
    try:
        from distributed import get_worker

        w = get_worker()
        return int(getattr(w, "nthreads", None) or w.state.nthreads)
    except (ImportError, ValueError, AttributeError):
        return 1


def _one_line(text: str) -> str:
    return " ".join(text.split())
