"""Batches of captures on Dask distributed: many calibrations, resumable, identical to ``rectify``.

* :class:`Job`, :func:`load_jobs` — a calibration, its captures and an output folder; the
  ``--jobs`` JSON file; with a :class:`MeasureSet` (dark and flat frames, S) a job is one
  luminance measurement (``--measure``).
* :func:`run_batch` — run the jobs on a local cluster (:func:`local_cluster`) or an existing
  scheduler; each task is :func:`panelrectify.rectify.rectify_file`, as ``panelrectify rectify``
  runs it, so outputs are the same bytes.
* :func:`run_task`, :data:`TASK_KINDS`, :class:`CalibrationCache` — what runs on the workers.
* :class:`Manifest` — ``OUTDIR/manifest.jsonl``: one line per finished task; what is done is
  skipped on a rerun.

The command line, exit codes and running on several hosts: README.md ("Batches on Dask").
"""

from __future__ import annotations

from .jobs import MEASURE_OUTPUTS, Job, MeasureSet, load_jobs, plan_outputs
from .manifest import MANIFEST_NAME, Manifest
from .run import BatchResult, assign_workers, local_cluster, run_batch
from .worker import TASK_KINDS, CalibrationCache, clear_worker_cache, run_task, worker_info

__all__ = [
    "MANIFEST_NAME",
    "MEASURE_OUTPUTS",
    "TASK_KINDS",
    "BatchResult",
    "CalibrationCache",
    "Job",
    "Manifest",
    "MeasureSet",
    "assign_workers",
    "clear_worker_cache",
    "load_jobs",
    "local_cluster",
    "plan_outputs",
    "run_batch",
    "run_task",
    "worker_info",
]
