"""Campaigns of unit-cell jobs over any ``concurrent.futures.Executor``.

Each job is an independent YADE subprocess (one thread), so a campaign is a map of
:func:`micro_yade.jobs.run_job` over job files. By default the map runs on a local process
pool with one worker per core (:func:`default_executor`); a Dask ``distributed.Client`` is
accepted as well (its :meth:`get_executor`), for clusters: the job folders must then be on
a file system the workers share.

:func:`append_to_dataset` is the only place where results meet a material data set, and it
appends only the responses of jobs that succeeded and passed validation (atomically, through
:func:`ddfenics.dataset.append_batch`); a campaign in which every job failed leaves the
file untouched.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ddfenics.dataset import append_batch

from .jobs import JobResult, run_job


def default_executor(max_workers: int | None = None) -> ProcessPoolExecutor:
    """Local process pool, one worker per core (YADE jobs are single-threaded); the
    ``spawn`` start method keeps workers free of the parent's threads and locks."""
    n = max_workers or os.cpu_count() or 1
    return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))


def as_executor(executor: Any) -> Executor:
    """An Executor from an Executor or a Dask ``distributed.Client``."""
    if isinstance(executor, Executor):
        return executor
    get = getattr(executor, "get_executor", None)
    if callable(get):
        ex = get()
        if isinstance(ex, Executor):
            return ex
    raise TypeError(f"expected a concurrent.futures.Executor or a dask distributed Client, "
                    f"got {type(executor).__name__}")


def run_jobs(job_files: Sequence[str | os.PathLike], executor: Any = None,
             timeout: float = 3600.0, retries: int = 1, reuse: bool = False) -> list[JobResult]:
    """Run jobs on ``executor`` (default: a local pool, closed afterwards); the results come
    back in the order of ``job_files``. Failed jobs are results with ``ok == False``. With
    ``reuse``, jobs that already finished well are read back instead of run again."""
    files = [str(Path(f).resolve()) for f in job_files]
    if not files:
        return []
    own = executor is None
    ex = default_executor(min(len(files), os.cpu_count() or 1)) if own else as_executor(executor)
    try:
        futures = [ex.submit(run_job, f, timeout, retries, reuse=reuse) for f in files]
        return [f.result() for f in futures]
    finally:
        if own:
            ex.shutdown(wait=True)


def append_to_dataset(dataset_file: str | os.PathLike, name: str,
                      results: Iterable[JobResult], **provenance: Any) -> int:
    """Append the responses of the successful results as one batch of data set ``name``;
    returns the number of points appended (0: the file was not touched).

    Each response is one path (``path_id``) with its rows as ``step``; free energy and
    dissipation are appended with the points (paper §2.2).
    """
    good = [r.response for r in results if r.ok and r.response is not None]
    if not good:
        return 0
    strain = np.concatenate([g.strain for g in good])
    stress = np.concatenate([g.stress for g in good])
    A = np.concatenate([g.free_energy for g in good])
    D = np.concatenate([g.dissipation for g in good])
    pid = np.concatenate([np.full(g.n_states, i) for i, g in enumerate(good)])
    step = np.concatenate([np.arange(g.n_states) for g in good])
    provenance.setdefault("source", "yade-unit-cell")
    provenance.setdefault("produced_by", "micro_yade")
    provenance.setdefault("n_paths", len(good))
    append_batch(dataset_file, name, strain, stress, A, D, pid, step, **provenance)
    return int(strain.shape[0])
