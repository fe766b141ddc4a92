"""Campaigns of unit-cell jobs over a local pool or a Dask cluster, with no shared file system.

A campaign runs jobs whose folders live on the *host* (the process that calls
:func:`run_jobs`). For each attempt of a job the host packs its inputs (spec, loading path,
saved cell) into bytes (:func:`micro_yade.runner.pack`), an executor runs
:func:`micro_yade.runner.execute` on them in a scratch folder of its own, and the outputs
come back as bytes; the host writes them into the job folder (:func:`micro_yade.jobs.unpack`)
and validates them. So:

* the workers need no file system in common with the host (``share_cells=True`` sends the
  cell's path instead of its bytes, for large cells on a shared file system);
* each job folder is locked by the host while its job is in flight
  (:class:`micro_yade.lock.JobLock`): identical requests, repeated in one campaign or made
  by other processes on the same work directory, run once at a time; a repeated request
  runs once; with ``reuse`` the others read the finished result back;
* outputs are written as each job finishes, so a campaign that dies (host killed, cluster
  lost) keeps its finished jobs for a rerun with ``reuse``;
* a worker killed mid-job (its process SIGKILLed; the YADE job dies with it) makes the
  Dask scheduler run the job again on another worker, in a new scratch folder;
* the scratch folders a killed host (or worker) leaves behind are removed by the next
  campaign on that host (or the worker's first job): their owner is dead
  (:func:`micro_yade.runner.remove_stale_scratch`).

Executors: ``None`` (a local pool of threads, one per core, each waiting on its YADE
subprocess: :func:`default_executor`), any ``concurrent.futures.Executor``, or a Dask
``distributed.Client`` (:mod:`micro_yade.cluster` connects to one). Failed jobs are results
with ``ok == False``; a lost scheduler raises :class:`~micro_yade.errors.ClusterError`.

:func:`append_to_dataset` is the only place where results meet a material data set, and it
appends only the responses of jobs that succeeded and passed validation (atomically, through
:func:`ddfenics.data.dataset.append_batch`); a campaign in which every job failed leaves the
file untouched.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import CancelledError, Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ddfenics.data.dataset import append_batch
from ddfenics.output.progress import Tracker, clock

from .errors import ClusterError, JobError
from .jobs import JobResult, check_inputs, finished_result, job_paths, next_spec, read_job, unpack
from .lock import JobLock
from .runner import abort, execute, identity, pack, remove_stale_scratch

#: Seconds a Dask client may stay disconnected from its scheduler before the campaign fails.
SCHEDULER_LOST_S = 20.0


def default_executor(max_workers: int | None = None) -> ThreadPoolExecutor:
    """Local pool, one job per core (YADE jobs are single-threaded). Its workers are threads
    of this process, each waiting on its YADE subprocess: no worker process to import the
    host's stack or to outlive it, and a YADE job dies with the process."""
    n = max_workers or os.cpu_count() or 1
    return ThreadPoolExecutor(max_workers=n, thread_name_prefix="micro_yade-job")


def is_dask_client(executor: Any) -> bool:
    return type(executor).__module__.startswith("distributed") and hasattr(executor, "scheduler")


@dataclass
class _Job:
    file: Path
    spec: dict[str, Any]
    paths: dict[str, Path]
    lock: JobLock
    attempt: int = 0
    future: Any = None
    t0: float = field(default_factory=time.time)


class _Shipper:
    """Submits attempts to an Executor or a Dask Client; on Dask each cell travels once as
    a task of its own (recomputable from the scheduler's copy if the worker holding it dies)."""

    def __init__(self, executor: Any, share_cells: bool, timeout: float, tag: str) -> None:
        self.dask = is_dask_client(executor)
        if not self.dask and not isinstance(executor, Executor):
            raise TypeError(f"expected a concurrent.futures.Executor or a dask distributed "
                            f"Client, got {type(executor).__name__}")
        self.executor, self.share_cells, self.timeout, self.tag = (executor, share_cells,
                                                                   timeout, tag)
        self._cells: dict[str, Any] = {}
        self._lost_since: float | None = None

    @property
    def address(self) -> str:
        return str(getattr(getattr(self.executor, "scheduler", None), "address", "?"))

    def submit(self, job: _Job) -> None:
        raw = json.loads(job.file.read_text())          # as rewritten by retries
        bundle, cell = pack(raw, job.paths, ship_cell=not self.share_cells)
        if not self.dask:
            job.future = self.executor.submit(execute, bundle, cell, self.timeout, job.attempt,
                                              tag=self.tag)
            return
        if cell is not None:
            sha = hashlib.sha256(cell).hexdigest()
            if sha not in self._cells:
                self._cells[sha] = self.executor.submit(identity, cell, key=f"micro-yade-cell-{sha}",
                                                        pure=False)
            cell = self._cells[sha]
        key = f"micro-yade-{job.spec['task']}-{job.file.parent.name}-{job.attempt}-{self.tag}"
        job.future = self.executor.submit(execute, bundle, cell, self.timeout, job.attempt,
                                          key=key, pure=False)

    def check(self) -> None:
        """Raise ClusterError if the Dask scheduler has been out of reach too long."""
        if not self.dask:
            return
        status = getattr(self.executor, "status", "running")
        if status == "running":
            self._lost_since = None
            return
        self._lost_since = self._lost_since or time.monotonic()
        if status in ("closed", "closing") or time.monotonic() - self._lost_since > SCHEDULER_LOST_S:
            raise self.lost()

    def lost(self) -> ClusterError:
        return ClusterError(f"lost the connection to the Dask scheduler at {self.address}; the "
                            f"jobs that finished are kept in their job folders: rerun (with "
                            f"reuse) to run only the others", self.address)

    def close(self, failed: bool) -> None:
        if self.dask:
            try:
                self.executor.cancel(list(self._cells.values()))
            except Exception:  # noqa: BLE001 - the scheduler may be gone
                pass
        elif failed:
            abort(self.tag)


def _failure(job: _Job, exc: BaseException) -> JobResult:
    """The result of an attempt whose task itself failed (no outcome came back)."""
    name = type(exc).__name__
    if name == "KilledWorker":
        kind, msg = "killed", f"the Dask workers that ran it died ({exc})"
    else:
        kind, msg = "error", f"the task failed on the worker: {name}: {exc}"
    e = JobError(msg, kind, str(job.file), attempts=job.attempt)
    return JobResult(str(job.file), job.spec["task"], False, error=e, attempts=job.attempt)


def run_jobs(job_files: Sequence[str | os.PathLike], executor: Any = None,
             timeout: float = 3600.0, retries: int = 1, reuse: bool = False,
             share_cells: bool = False, log: Callable[[str], None] | None = print) -> list[JobResult]:
    """Run jobs on ``executor`` (default: a local pool, closed afterwards); the results come
    back in the order of ``job_files`` (a file given twice runs once). ``timeout`` is the
    wall-clock limit of each attempt. Failed jobs are results with ``ok == False``. With
    ``reuse``, jobs that already finished well are read back instead of run again.

    ``log`` gets one line per finished job, with the estimated time left (the mean wall time
    per job so far); at a terminal the campaign shows a live bar with it instead
    (:mod:`ddfenics.output.progress`). ``log=None``: silent.

    Raises SpecError/FormatError for a bad job file (before anything runs) and
    :class:`~micro_yade.errors.ClusterError` if the Dask scheduler is lost.
    """
    files = [Path(f).resolve() for f in job_files]
    if not files:
        return []
    jobs: dict[Path, _Job] = {}
    for f in dict.fromkeys(files):
        spec = read_job(f)
        paths = job_paths(f, spec)
        check_inputs(f, spec, paths)
        jobs[f] = _Job(f, spec, paths, JobLock(f.parent))
    remove_stale_scratch()             # the scratch folders of killed hosts and pool workers
    own = executor is None
    ex = default_executor(min(len(jobs), os.cpu_count() or 1)) if own else executor
    shipper = _Shipper(ex, share_cells, timeout, uuid.uuid4().hex[:12])
    results: dict[Path, JobResult] = {}
    waiting = list(jobs)
    running: list[Path] = []
    failed = True
    bar = Tracker("unit-cell jobs", len(jobs), log, eta=True).__enter__()
    try:
        while waiting or running:
            for f in list(waiting):
                job = jobs[f]
                if not job.lock.try_acquire():
                    continue
                waiting.remove(f)
                done = finished_result(f) if reuse else None
                if done is not None:
                    results[f] = done
                    job.lock.release()
                    bar.advance()
                    continue
                job.attempt, job.t0 = 1, time.time()
                shipper.submit(job)
                running.append(f)
            progressed = False
            for f in list(running):
                job = jobs[f]
                if not job.future.done():
                    continue
                progressed = True
                try:
                    outcome = job.future.result()
                except CancelledError as exc:
                    if shipper.dask:
                        raise shipper.lost() from exc
                    raise
                except Exception as exc:  # noqa: BLE001 - a task error becomes a failed attempt
                    result = _failure(job, exc)
                else:
                    result = unpack(f, job.spec, job.paths, outcome, job.attempt)
                following = next_spec(f, job.spec, result, job.attempt, retries)
                if following is not None:
                    job.spec, job.attempt = following, job.attempt + 1
                    shipper.submit(job)
                    continue
                result.wall_time_s = time.time() - job.t0
                results[f] = result
                running.remove(f)
                job.lock.release()
                bar.advance()
                bar.line(f"campaign: job {len(results)}/{len(jobs)} {'done' if result.ok else 'FAILED'} "
                         f"({f.parent.name}, {result.wall_time_s:.1f} s), about {clock(bar.time_left())} left")
            shipper.check()
            if not progressed:
                time.sleep(0.1)
        failed = False
    finally:
        bar.close()
        for job in jobs.values():
            if job.future is not None and not job.future.done():
                job.future.cancel()
            job.lock.release()
        shipper.close(failed)
        if own:
            ex.shutdown(wait=not failed, cancel_futures=True)
    return [results[f] for f in files]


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
