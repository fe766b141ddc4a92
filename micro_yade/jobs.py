"""Unit-cell jobs on the host: job folders, attempts, retries, validation.

A job is a folder holding ``job.json`` (docs/formats.md, "Unit-cell job") and, for a
``run_path`` job, the loading path; the status, the response and the logs of every attempt
end up there. :func:`run_job` runs a job in place, in this process's YADE subprocess
(:func:`micro_yade.runner.launch`); a campaign (:mod:`micro_yade.campaign`) ships the same
attempts to workers as bytes and writes their outputs back here (:func:`unpack`). Either
way a job has

* its folder locked (:class:`micro_yade.lock.JobLock`) while it runs: never two runs of a
  request at once in one folder;
* the remote servers disabled by the ``-L`` hook (the job refuses to run otherwise), so no
  port is ever opened; one OpenMP thread (``-j1``, fastest here);
* its own wall-clock limit inside YADE (``timeout``; the process group is killed if the
  job does not stop) and death with the process that launched it;
* retries for transient failures (timeout, killed, crash), and for divergence or an
  unclosed energy balance with half the time step;
* the tail of YADE's stderr in every error;
* validation of the response with :meth:`ddfenics.data.response.ResponsePath.load` (finite
  values, shapes, non-decreasing dissipation within the energy tolerance) plus the checks of
  :func:`check_response` (NaN or exploding kinetic energy = divergence; energy balance).

Failures are returned as :class:`~micro_yade.errors.JobError` in a :class:`JobResult`
(never written anywhere else), so a failed job cannot touch a data set.
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ddfenics.errors import FormatError, NonFiniteError
from ddfenics.data.loading_path import LoadingPath
from ddfenics.data.response import ResponsePath

from .cell.pathio import write_json
from .cell.spec import EXIT_CODES, FORMAT, FORMAT_VERSION, SpecError, file_sha256, normalise_job
from .errors import DivergenceError, JobError
from .lock import JobLock
from .runner import (HOOK, Launch, launch, partial_name, yade_command, yade_environment,
                     yade_executable)

__all__ = ["write_job", "read_job", "job_paths", "JobResult", "check_response", "run_job",
           "finished_result", "unpack", "next_spec", "classify", "HOOK", "yade_command",
           "yade_environment", "yade_executable"]

#: outcome kind of a failed job by its exit code
EXIT_KINDS = {code: kind for kind, code in EXIT_CODES.items() if code != 0}
RETRYABLE = {"timeout", "killed", "crashed", "error", "diverged", "energy_balance"}
HALVE_DT = {"diverged", "energy_balance"}


# ---------------------------------------------------------------------- job specs
def write_job(folder: str | os.PathLike, task: str, cell: Mapping[str, Any] | None = None,
              control: Mapping[str, Any] | None = None, stress_unit: str = "kPa",
              files: Mapping[str, str] | None = None,
              loading_path: LoadingPath | None = None,
              metadata: Mapping[str, Any] | None = None,
              cell_sha256: str | None = None) -> Path:
    """Validate a job spec and write it (with its loading path) to ``folder``/job.json.

    A run_path job needs ``cell_sha256``, the checksum of its cell file recorded at the
    cell's preparation (``cell.json``: ``facts.cell_sha256``). Nothing is written if the
    spec is invalid: :class:`~micro_yade.errors.SpecError` names the key and the defect.
    """
    spec = {"format": FORMAT, "format_version": FORMAT_VERSION, "task": task,
            "cell": dict(cell or {}), "control": dict(control or {}),
            "units": {"stress": stress_unit}, "files": dict(files or {}),
            "checksums": {"cell": cell_sha256} if cell_sha256 else {},
            "metadata": dict(metadata or {})}
    if task == "run_path" and loading_path is None and "loading_path" not in (files or {}):
        raise SpecError("job spec [loading_path]: a run_path job needs a loading path")
    norm = normalise_job(spec)                     # raises SpecError
    if task == "run_path":
        if loading_path is not None and loading_path.ncomp not in (3, 6):
            raise SpecError("job spec [loading_path]: 3 or 6 components expected")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if loading_path is not None:
        target = norm["files"]["loading_path"]
        loading_path.save(target if os.path.isabs(target) else folder / target)
    job_file = folder / "job.json"
    write_json(str(job_file), spec)
    return job_file


def read_job(job_file: str | os.PathLike) -> dict[str, Any]:
    """The normalised spec of a job file (raises SpecError / FormatError)."""
    try:
        raw = json.loads(Path(job_file).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FormatError(job_file, f"cannot read job spec: {exc}") from exc
    return normalise_job(raw)


def job_paths(job_file: str | os.PathLike, spec: Mapping[str, Any]) -> dict[str, Path]:
    """The job's files by role (absolute), plus ``partial`` for a run_path job."""
    folder = Path(job_file).resolve().parent
    paths = {k: Path(v) if os.path.isabs(v) else folder / v for k, v in spec["files"].items()}
    if "response" in paths:
        paths["partial"] = Path(partial_name(str(paths["response"])))
    return paths


# ---------------------------------------------------------------------- results
@dataclass
class JobResult:
    """Outcome of one job: ``response`` (run_path) or ``cell_info`` (prepare) when ``ok``,
    else ``error``; ``status`` is the job's status file; ``attempts`` counts the runs."""

    job_file: str
    task: str
    ok: bool
    response: ResponsePath | None = None
    cell_info: dict[str, Any] | None = None
    error: JobError | None = None
    status: dict[str, Any] = field(default_factory=dict)
    attempts: int = 1
    wall_time_s: float = 0.0

    def unwrap(self) -> ResponsePath | dict[str, Any]:
        """The response (or cell info); raises the job's error if it failed."""
        if not self.ok:
            assert self.error is not None
            raise self.error
        return self.response if self.task == "run_path" else self.cell_info  # type: ignore[return-value]


def check_response(resp: ResponsePath, control: Mapping[str, Any], source: str) -> None:
    """Host-side checks beyond the format: divergence and energy balance.

    Raises :class:`DivergenceError` if the kinetic energy is not small against the stored
    energy (``kinetic_ratio_max``), :class:`JobError` (kind ``energy_balance``) if the
    relative residual of the energy balance exceeds ``energy_tolerance``.
    """
    kin = resp.diagnostics.get("kinetic_energy")
    if kin is not None and resp.free_energy is not None:
        ratio = float(np.max(kin) / max(np.max(np.abs(resp.free_energy)), 1e-300))
        if ratio > control["kinetic_ratio_max"]:
            raise DivergenceError(f"kinetic energy reached {ratio:.3g} x the stored energy "
                                  f"(limit {control['kinetic_ratio_max']:g})", "diverged", source)
    diag = resp.metadata.get("diagnostics", {})
    res = diag.get("energy_residual")
    if res is not None:
        worst = float(np.max(np.abs(res)))
        if not np.isfinite(worst) or worst > control["energy_tolerance"]:
            raise JobError(f"energy balance not closed: relative residual {worst:.3g} > "
                           f"tolerance {control['energy_tolerance']:g}", "energy_balance", source)


def classify(job_file: Path, spec: dict[str, Any], paths: dict[str, Path], run: Launch,
             attempt: int) -> JobResult:
    """The result of one attempt from how YADE ended and the files in the job folder."""
    status: dict[str, Any] = {}
    if paths["status"].exists():
        try:
            status = json.loads(paths["status"].read_text())
        except (OSError, json.JSONDecodeError):
            status = {}
    rc, wall = run.returncode, run.wall_time_s

    def fail(kind: str, message: str, cls: type[JobError] = JobError) -> JobResult:
        e = cls(message, kind, str(job_file), rc, run.stderr_tail, attempt)
        return JobResult(str(job_file), spec["task"], False, error=e, status=status,
                         attempts=attempt, wall_time_s=wall)

    if run.error:
        return fail("launch", run.error)
    if run.backstop:
        return fail("timeout", f"YADE did not stop at its wall-clock limit and was killed "
                               f"after {wall:.0f} s")
    if rc is not None and rc < 0:
        try:
            name = signal.Signals(-rc).name
        except ValueError:
            name = str(-rc)
        return fail("killed", f"YADE was killed by signal {name}" if name == "SIGKILL" else
                    f"YADE was terminated by signal {name}")
    if rc != 0:
        kind = status.get("kind") if status.get("status") == "error" else None
        kind = kind or EXIT_KINDS.get(rc, "crashed")
        if not status:
            kind = "crashed" if rc not in EXIT_KINDS or rc == 1 else kind
        msg = status.get("message") or f"YADE exited with code {rc} without a status file"
        return fail(kind, msg, DivergenceError if kind == "diverged" else JobError)
    if status.get("status") != "ok":
        return fail("crashed", "YADE exited normally but the job wrote no 'ok' status")
    return _outputs(job_file, spec, paths, status, attempt, wall, fail)


def _outputs(job_file: Path, spec: dict[str, Any], paths: dict[str, Path], status: dict[str, Any],
             attempt: int, wall: float, fail: Callable[..., JobResult]) -> JobResult:
    """The result of a job whose YADE run ended with an 'ok' status: its outputs, validated."""
    if spec["task"] == "prepare":
        try:
            info = json.loads(paths["cell_info"].read_text())
        except (OSError, json.JSONDecodeError) as exc:
            return fail("invalid_result", f"cell info file unreadable: {exc}")
        if not paths["cell"].exists():
            return fail("invalid_result", f"cell file {paths['cell']} missing")
        recorded = info.get("facts", {}).get("cell_sha256") if isinstance(info, dict) else None
        if recorded != file_sha256(str(paths["cell"])):
            return fail("invalid_result", f"cell file {paths['cell']} does not match the "
                                          f"sha256 recorded in {paths['cell_info']}")
        return JobResult(str(job_file), "prepare", True, cell_info=info, status=status,
                         attempts=attempt, wall_time_s=wall)
    control = spec["control"]
    try:
        resp = ResponsePath.load(paths["response"], dissipation_tol=control["energy_tolerance"])
    except NonFiniteError as exc:
        return fail("diverged", f"response contains NaN/inf: {exc}", DivergenceError)
    except FormatError as exc:
        return fail("invalid_result", f"response failed validation: {exc}")
    try:
        check_response(resp, control, str(job_file))
    except JobError as exc:
        return fail(exc.kind, exc.message, type(exc))
    return JobResult(str(job_file), "run_path", True, response=resp, status=status,
                     attempts=attempt, wall_time_s=wall)


def finished_result(job_file: str | os.PathLike) -> JobResult | None:
    """The result of an earlier run of the job if it ended with an 'ok' status and its
    outputs still pass validation (``attempts == 0``: nothing was run); None otherwise (never
    run, interrupted, failed, or outputs missing or invalid)."""
    job_file = Path(job_file).resolve()
    spec = read_job(job_file)
    paths = job_paths(job_file, spec)
    try:
        status = json.loads(paths["status"].read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if status.get("status") != "ok":
        return None

    def fail(kind: str, message: str, cls: type[JobError] = JobError) -> JobResult:
        return JobResult(str(job_file), spec["task"], False, error=cls(message, kind, str(job_file)),
                         status=status, attempts=0)

    result = _outputs(job_file, spec, paths, status, 0, 0.0, fail)
    return result if result.ok else None


def prepare_attempt(paths: dict[str, Path]) -> None:
    """Delete the outputs of an earlier attempt: a stale file must never pass for a new one."""
    for key in ("status", "response"):
        if key in paths and paths[key].exists():
            paths[key].unlink()


def next_spec(job_file: Path, spec: dict[str, Any], result: JobResult, attempt: int,
              retries: int) -> dict[str, Any] | None:
    """The spec of the next attempt after a failed one, or None if the job is finished
    (success, a failure that is not retried, or ``retries`` exhausted). Divergence and an
    unclosed energy balance are retried with half the time step (job.json is rewritten)."""
    if result.ok or attempt > retries or result.error is None \
            or result.error.kind not in RETRYABLE:
        return None
    if result.error.kind in HALVE_DT:
        raw = json.loads(job_file.read_text())
        raw.setdefault("control", {})
        raw["control"]["dt_safety_factor"] = 0.5 * spec["control"]["dt_safety_factor"]
        spec = normalise_job(raw)
        write_json(str(job_file), raw)
    return spec


def check_inputs(job_file: Path, spec: dict[str, Any], paths: dict[str, Path]) -> None:
    """Inputs that must exist on the host before a job is run (raises SpecError)."""
    if spec["task"] == "run_path" and not paths["loading_path"].exists():
        raise SpecError(f"job spec [files.loading_path]: {paths['loading_path']} does not exist")


def run_job(job_file: str | os.PathLike, timeout: float = 3600.0, retries: int = 1,
            yade: str | None = None,
            on_start: Callable[[int], None] | None = None, reuse: bool = False) -> JobResult:
    """Run one job in place (in this process's YADE subprocess) to completion, retrying
    transient failures; never raises for a failed job (the error is in the result) but
    raises SpecError/FormatError for a bad job file.

    The job folder is locked meanwhile (:class:`~micro_yade.lock.JobLock`; a concurrent
    request for the same folder waits, and YADE holds the lock too); ``timeout`` is the
    wall-clock limit of each attempt. ``on_start(pid)`` is called with the YADE process id
    of every attempt. With ``reuse``, a job that already finished well (see
    :func:`finished_result`) is not run again.
    """
    job_file = Path(job_file).resolve()
    spec = read_job(job_file)
    paths = job_paths(job_file, spec)
    check_inputs(job_file, spec, paths)
    with JobLock(job_file.parent) as lock:     # one run of a request, whoever asks for it
        done = finished_result(job_file) if reuse else None
        if done is not None:
            return done
        t0 = time.time()
        attempt = 0
        while True:
            attempt += 1
            prepare_attempt(paths)

            def started(pid: int) -> None:
                lock.add_process(pid)
                if on_start is not None:
                    on_start(pid)

            run = launch(job_file, timeout, attempt, yade=yade, on_start=started,
                         keep_fds=(lock.fileno(),))
            result = classify(job_file, spec, paths, run, attempt)
            following = next_spec(job_file, spec, result, attempt, retries)
            if following is None:
                break
            spec = following
        result.wall_time_s = time.time() - t0
        return result


def unpack(job_file: Path, spec: dict[str, Any], paths: dict[str, Path],
           outcome: dict[str, Any], attempt: int) -> JobResult:
    """Write the outcome of a shipped attempt (:func:`micro_yade.runner.execute`) into the
    host's job folder and classify it. The logs are appended; outputs are written
    atomically, the status last, so that a folder never shows an 'ok' status before its
    response."""
    prepare_attempt(paths)
    if "partial" in paths and paths["partial"].exists() and "partial" not in outcome["files"]:
        paths["partial"].unlink()
    folder = job_file.parent
    for name, data in outcome["logs"].items():
        with open(folder / name, "ab") as fh:
            fh.write(data)
    for role in sorted(outcome["files"], key=lambda r: r == "status"):
        target = paths[role]
        tmp = target.with_name(".tmp-" + target.name)
        with open(tmp, "wb") as fh:
            fh.write(outcome["files"][role])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    run = Launch(outcome["returncode"], outcome["backstop"], outcome["wall_time_s"],
                 outcome["stderr_tail"], outcome["error"])
    return classify(job_file, spec, paths, run, attempt)
