"""Unit-cell jobs on the host: job folders, YADE subprocesses, retries, validation.

A job is a folder holding ``job.json`` (docs/formats.md, "Unit-cell job") and, for a
``run_path`` job, the loading path; YADE writes the status, the response and its logs
there. :func:`run_job` runs ``yade -j1 -n -x -L micro_yade.cell.noremote cell/main.py
job.json`` as a subprocess in its own process group, with

* the remote servers disabled by the ``-L`` hook (the job refuses to run otherwise), so no
  port is ever opened; one OpenMP thread (``-j1``, fastest here);
* a timeout (the process group is killed), and retries for transient failures (timeout,
  killed, crash), and for divergence or an unclosed energy balance with half the time step;
* the tail of YADE's stderr in every error;
* validation of the response with :meth:`ddfenics.response.ResponsePath.load` (finite
  values, shapes, non-decreasing dissipation within the energy tolerance) plus the checks of
  :func:`check_response` (NaN or exploding kinetic energy = divergence; energy balance).

Failures are returned as :class:`~micro_yade.errors.JobError` in a :class:`JobResult`
(never written anywhere else), so a failed job cannot touch a data set.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ddfenics.errors import FormatError
from ddfenics.loading_path import LoadingPath
from ddfenics.response import ResponsePath

from .cell.pathio import write_json
from .cell.spec import FORMAT, FORMAT_VERSION, SpecError, normalise_job
from .errors import DivergenceError, JobError

PACKAGE_DIR = Path(__file__).resolve().parent
#: Folder to put on YADE's PYTHONPATH so that ``micro_yade.cell`` imports.
PYTHONPATH_ROOT = PACKAGE_DIR.parent
CELL_MAIN = PACKAGE_DIR / "cell" / "main.py"
HOOK = "micro_yade.cell.noremote"
EXIT_KINDS = {2: "spec", 3: "diverged", 4: "infeasible", 5: "ports", 1: "error"}
RETRYABLE = {"timeout", "killed", "crashed", "error", "diverged", "energy_balance"}
HALVE_DT = {"diverged", "energy_balance"}
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def yade_executable() -> str:
    """The ``yade`` executable: $MICRO_YADE_YADE, else ``yade`` on PATH, else /usr/bin/yade."""
    exe = os.environ.get("MICRO_YADE_YADE") or shutil.which("yade") or "/usr/bin/yade"
    return exe


def yade_command(job_file: str | os.PathLike, yade: str | None = None) -> list[str]:
    """Command line of a job: one thread, no GUI, exit at the end, remote servers disabled."""
    return [yade or yade_executable(), "-j1", "-n", "-x", "-L", HOOK, str(CELL_MAIN),
            str(job_file)]


def yade_environment() -> dict[str, str]:
    """Environment of a YADE job: PYTHONPATH to import micro_yade.cell, one thread."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(PYTHONPATH_ROOT)] + [
        p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env["OMP_NUM_THREADS"] = "1"
    env.pop("DISPLAY", None)
    return env


# ---------------------------------------------------------------------- job specs
def write_job(folder: str | os.PathLike, task: str, cell: Mapping[str, Any] | None = None,
              control: Mapping[str, Any] | None = None, stress_unit: str = "kPa",
              files: Mapping[str, str] | None = None,
              loading_path: LoadingPath | None = None,
              metadata: Mapping[str, Any] | None = None) -> Path:
    """Validate a job spec and write it (with its loading path) to ``folder``/job.json.

    Nothing is written if the spec is invalid: :class:`~micro_yade.errors.SpecError` names
    the key and the defect.
    """
    spec = {"format": FORMAT, "format_version": FORMAT_VERSION, "task": task,
            "cell": dict(cell or {}), "control": dict(control or {}),
            "units": {"stress": stress_unit}, "files": dict(files or {}),
            "metadata": dict(metadata or {})}
    norm = normalise_job(spec)                     # raises SpecError
    if task == "run_path":
        if loading_path is None and "loading_path" not in (files or {}):
            raise SpecError("job spec [loading_path]: a run_path job needs a loading path")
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
    folder = Path(job_file).resolve().parent
    return {k: Path(v) if os.path.isabs(v) else folder / v for k, v in spec["files"].items()}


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


def _tail(path: Path, start: int, lines: int = 30) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(start)
            text = fh.read().decode("utf-8", "replace")
    except OSError:
        return ""
    text = _ANSI.sub("", text)
    keep = [ln for ln in text.splitlines() if ln.strip()]
    return "\n".join(keep[-lines:])


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    """Kill the job's own process group (created with start_new_session)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _attempt(job_file: Path, spec: dict[str, Any], paths: dict[str, Path], timeout: float,
             yade: str | None, on_start: Callable[[int], None] | None,
             attempt: int) -> JobResult:
    """One run of the job; returns a JobResult (ok or with its error)."""
    for key in ("status", "response"):
        if key in paths and paths[key].exists():
            paths[key].unlink()                 # a stale file must never pass for a new one
    folder = job_file.parent
    out, err = folder / "stdout.log", folder / "stderr.log"
    with open(out, "ab") as fo, open(err, "ab") as fe:
        for fh in (fo, fe):
            fh.write(f"\n===== attempt {attempt} {time.strftime('%Y-%m-%d %H:%M:%S')} =====\n"
                     .encode())
            fh.flush()
        err_start = fe.tell()
        t0 = time.time()
        try:
            proc = subprocess.Popen(yade_command(job_file, yade), cwd=folder, stdout=fo,
                                    stderr=fe, stdin=subprocess.DEVNULL,
                                    env=yade_environment(), start_new_session=True)
        except OSError as exc:
            e = JobError(f"cannot start YADE ({exc}); is the Debian package 'yade' installed?",
                         "launch", str(job_file))
            return JobResult(str(job_file), spec["task"], False, error=e, attempts=attempt)
        (folder / "pid").write_text(str(proc.pid))
        if on_start is not None:
            on_start(proc.pid)
        try:
            rc = proc.wait(timeout=timeout)
            timed_out = False
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            rc, timed_out = proc.returncode, True
        except BaseException:
            _kill_group(proc)                   # never leave an orphan YADE behind
            raise
    wall = time.time() - t0
    tail = _tail(err, err_start)
    status: dict[str, Any] = {}
    if paths["status"].exists():
        try:
            status = json.loads(paths["status"].read_text())
        except (OSError, json.JSONDecodeError):
            status = {}

    def fail(kind: str, message: str, cls: type[JobError] = JobError) -> JobResult:
        e = cls(message, kind, str(job_file), rc, tail, attempt)
        return JobResult(str(job_file), spec["task"], False, error=e, status=status,
                         attempts=attempt, wall_time_s=wall)

    if timed_out:
        return fail("timeout", f"YADE did not finish within {timeout:g} s and was killed")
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
        return JobResult(str(job_file), "prepare", True, cell_info=info, status=status,
                         attempts=attempt, wall_time_s=wall)
    control = spec["control"]
    try:
        resp = ResponsePath.load(paths["response"], dissipation_tol=control["energy_tolerance"])
    except FormatError as exc:
        if "NaN" in str(exc):
            return fail("diverged", f"response contains NaN/inf: {exc}", DivergenceError)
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


def run_job(job_file: str | os.PathLike, timeout: float = 3600.0, retries: int = 1,
            yade: str | None = None,
            on_start: Callable[[int], None] | None = None, reuse: bool = False) -> JobResult:
    """Run one job to completion, retrying transient failures; never raises for a failed
    job (the error is in the result) but raises SpecError/FormatError for a bad job file.

    ``on_start(pid)`` is called with the YADE process id of every attempt. With ``reuse``, a
    job that already finished well (see :func:`finished_result`) is not run again.
    """
    job_file = Path(job_file).resolve()
    spec = read_job(job_file)
    paths = job_paths(job_file, spec)
    if spec["task"] == "run_path" and not paths["loading_path"].exists():
        raise SpecError(f"job spec [files.loading_path]: {paths['loading_path']} does not exist")
    if not reuse:
        return _run(job_file, spec, paths, timeout, retries, yade, on_start)
    with open(job_file.parent / ".run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)          # one run of a request, whoever asks for it
        try:
            done = finished_result(job_file)
            return done if done is not None else _run(job_file, spec, paths, timeout, retries,
                                                      yade, on_start)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _run(job_file: Path, spec: dict[str, Any], paths: dict[str, Path], timeout: float,
         retries: int, yade: str | None, on_start: Callable[[int], None] | None) -> JobResult:
    """Attempts of a job until success, a non-retryable failure or ``retries`` exhausted."""
    t0 = time.time()
    attempt, result = 0, None
    raw = json.loads(job_file.read_text())
    while True:
        attempt += 1
        result = _attempt(job_file, spec, paths, timeout, yade, on_start, attempt)
        if result.ok or attempt > retries or result.error is None \
                or result.error.kind not in RETRYABLE:
            break
        if result.error.kind in HALVE_DT:       # rerun with half the time step
            raw.setdefault("control", {})
            raw["control"]["dt_safety_factor"] = 0.5 * spec["control"]["dt_safety_factor"]
            spec = normalise_job(raw)
            write_json(str(job_file), raw)
    result.wall_time_s = time.time() - t0
    return result
