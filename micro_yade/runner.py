"""Running one attempt of a unit-cell job: the YADE subprocess, and jobs shipped as bytes.

This module is what campaign workers execute (threads of a local pool, Dask workers on
other machines). It imports neither ddfenics nor dolfinx (standard library, psutil and
``micro_yade.cell``'s pure-Python spec), so a worker starts light and opens no MPI
listener; the host validates the outputs (:mod:`micro_yade.jobs`).

* :func:`launch` runs ``yade -j1 -n -x -L micro_yade.cell.noremote cell/main.py job.json``
  in the job's folder, in its own process group, with the remote servers disabled and one
  thread. The job dies with the process that launched it: ``PR_SET_PDEATHSIG`` is set
  before YADE starts (and again, with a watchdog, by :mod:`micro_yade.cell.guard`), so a
  host or worker killed by SIGKILL never leaves an orphan YADE. It stops at its own
  wall-clock limit (``timeout``, the guard); the host kills the process group
  :data:`BACKSTOP_S` later if it is still there.
* :func:`pack` / :func:`execute` ship a job with no shared file system: :func:`pack` reads
  the job's inputs on the host (spec, loading path, saved cell) into a *bundle*;
  :func:`execute`, on the worker, writes them into a fresh scratch folder of its own (so
  two runs of one request never share a folder), runs the attempt and returns the outputs
  (status, response, partial rows, prepared cell, logs) as bytes; the host writes them into
  its own job folder. A scratch folder is named after the process that made it, and the
  folders of dead processes are removed when a campaign starts (:func:`remove_stale_scratch`).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psutil

from .cell.guard import GRACE_S, LIMIT_ENV, PARENT_ENV
from .lock import is_alive

PACKAGE_DIR = Path(__file__).resolve().parent
#: Folder to put on YADE's PYTHONPATH so that ``micro_yade.cell`` imports.
PYTHONPATH_ROOT = PACKAGE_DIR.parent
CELL_MAIN = PACKAGE_DIR / "cell" / "main.py"
HOOK = "micro_yade.cell.noremote"
#: Seconds after a job's own wall-clock limit (and its grace) before the host kills it.
BACKSTOP_S = GRACE_S + 10.0
#: Environment variable naming the folder of workers' scratch job folders.
SCRATCH_ENV = "MICRO_YADE_SCRATCH"


def yade_executable() -> str:
    """The ``yade`` executable: $MICRO_YADE_YADE, else ``yade`` on PATH, else /usr/bin/yade."""
    return os.environ.get("MICRO_YADE_YADE") or shutil.which("yade") or "/usr/bin/yade"


def yade_command(job_file: str | os.PathLike, yade: str | None = None) -> list[str]:
    """Command line of a job: one thread, no GUI, exit at the end, remote servers disabled."""
    return [yade or yade_executable(), "-j1", "-n", "-x", "-L", HOOK, str(CELL_MAIN),
            str(job_file)]


def yade_environment(time_limit: float | None = None) -> dict[str, str]:
    """Environment of a YADE job: PYTHONPATH to import micro_yade.cell, one thread, and the
    guard's parent pid (this process) and wall-clock limit."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(PYTHONPATH_ROOT)] + [
        p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env["OMP_NUM_THREADS"] = "1"
    env.pop("DISPLAY", None)
    env[PARENT_ENV] = str(os.getpid())
    if time_limit is not None:
        env[LIMIT_ENV] = repr(float(time_limit))
    else:
        env.pop(LIMIT_ENV, None)
    return env


def cell_code_version() -> str:
    """sha256 of the YADE-side code (``micro_yade/cell/*.py``): host and workers must run
    the same cells."""
    h = hashlib.sha256()
    for f in sorted((PACKAGE_DIR / "cell").glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


@dataclass(frozen=True)
class Launch:
    """How one YADE run ended: return code (negative: killed by that signal), whether the
    host's backstop killed it, wall time, the tail of this attempt's stderr."""

    returncode: int | None
    backstop: bool
    wall_time_s: float
    stderr_tail: str
    error: str = ""            # why YADE could not be started (kind "launch")


#: YADE processes started by :func:`execute` in this process, by campaign tag.
_RUNNING: dict[str, set[subprocess.Popen[bytes]]] = {}
_RUNNING_LOCK = threading.Lock()


def abort(tag: str) -> None:
    """Kill the YADE jobs that :func:`execute` runs in this process for campaign ``tag``
    (a campaign that stops early does not wait for its running jobs)."""
    with _RUNNING_LOCK:
        procs = list(_RUNNING.pop(tag, ()))
    for proc in procs:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _prctl() -> Callable[..., int] | None:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()
PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> Callable[[], None] | None:
    """``preexec_fn`` of a job: SIGKILL the child when the thread that started it ends,
    from before YADE even starts (and exit if that already happened)."""
    if _PRCTL is None:
        return None

    def preexec() -> None:
        _PRCTL(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(137)

    return preexec


def kill_group(proc: subprocess.Popen) -> None:
    """Kill a process started with ``start_new_session=True`` and everything in its session
    (a YADE job and its children; a dask nanny, worker and their YADE jobs), then reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def tail(path: Path, start: int, lines: int = 30) -> str:
    """The last non-empty lines of a log from byte ``start``, colour codes removed."""
    try:
        with open(path, "rb") as fh:
            fh.seek(start)
            text = fh.read().decode("utf-8", "replace")
    except OSError:
        return ""
    text = re.sub(r"\x1b\[[0-9;]*m", "", text)
    keep = [ln for ln in text.splitlines() if ln.strip()]
    return "\n".join(keep[-lines:])


def launch(job_file: Path, timeout: float, attempt: int, *, yade: str | None = None,
           on_start: Callable[[int], None] | None = None,
           keep_fds: tuple[int, ...] = (), tag: str | None = None) -> Launch:
    """Run YADE on ``job_file`` once, in its folder; logs are appended to ``stdout.log`` and
    ``stderr.log`` there. ``timeout`` is the job's own wall-clock limit; ``keep_fds`` are
    inherited by YADE (the folder's lock); ``on_start(pid)`` is called once it runs; with a
    campaign ``tag``, :func:`abort` can kill it."""
    folder = job_file.parent
    out, err = folder / "stdout.log", folder / "stderr.log"
    with open(out, "ab") as fo, open(err, "ab") as fe:
        for fh in (fo, fe):
            fh.write(f"\n===== attempt {attempt} {time.strftime('%Y-%m-%d %H:%M:%S')} on "
                     f"{socket.gethostname()} =====\n".encode())
            fh.flush()
        err_start = fe.tell()
        t0 = time.time()
        try:
            proc = subprocess.Popen(yade_command(job_file, yade), cwd=folder, stdout=fo,
                                    stderr=fe, stdin=subprocess.DEVNULL,
                                    env=yade_environment(timeout), start_new_session=True,
                                    pass_fds=keep_fds,
                                    preexec_fn=_die_with_parent(os.getpid()))
        except OSError as exc:
            return Launch(None, False, 0.0, "", error=f"cannot start YADE ({exc}); is the "
                                                      f"Debian package 'yade' installed?")
        (folder / "pid").write_text(str(proc.pid))
        if tag is not None:
            with _RUNNING_LOCK:
                _RUNNING.setdefault(tag, set()).add(proc)
        try:
            if on_start is not None:
                on_start(proc.pid)
            rc = proc.wait(timeout=timeout + BACKSTOP_S)
            backstop = False
        except subprocess.TimeoutExpired:
            kill_group(proc)
            rc, backstop = proc.returncode, True
        except BaseException:
            kill_group(proc)                   # never leave an orphan YADE behind
            raise
        finally:
            if tag is not None:
                with _RUNNING_LOCK:
                    _RUNNING.get(tag, set()).discard(proc)
    return Launch(rc, backstop, time.time() - t0, tail(err, err_start))


# ---------------------------------------------------------------------- jobs as bytes
#: Output files of each task, by their role in the spec's ``files``.
OUTPUTS = {"prepare": ("cell", "cell_info", "status"), "run_path": ("response", "status")}


def partial_name(response: str) -> str:
    """The file of the rows of an unfinished path, next to ``response``."""
    stem = response[:-4] if response.endswith(".npz") else response
    return stem + ".partial.npz"


def pack(raw_spec: dict[str, Any], paths: dict[str, Path], *, ship_cell: bool = True,
         ) -> tuple[dict[str, Any], bytes | None]:
    """The bundle of a job (its raw spec and its input files as bytes) and, for a run_path
    job with ``ship_cell``, the cell file's bytes (sent apart: a campaign ships one cell to
    many jobs). Without ``ship_cell`` the worker reads the cell at its host path (a shared
    file system)."""
    bundle: dict[str, Any] = {"spec": raw_spec, "inputs": {}, "code": cell_code_version()}
    cell = None
    if raw_spec["task"] == "run_path":
        bundle["inputs"]["loading_path"] = paths["loading_path"].read_bytes()
        if ship_cell:
            cell = paths["cell"].read_bytes()
        else:
            bundle["cell_path"] = str(paths["cell"])
    return bundle, cell


def identity(x: bytes) -> bytes:
    """A Dask task returning its input: a campaign's cell bytes, held by the scheduler (and
    recomputed from its copy if the worker holding the result dies). Defined here so that
    workers never import the host side."""
    return x


#: Scratch job folders are named ``micro-yade-job-<pid>-<start>-<host>-<random>``: the process
#: that made them (its pid and start time in centiseconds) on this host, so that a folder whose
#: owner is dead can be told from one in use (:func:`remove_stale_scratch`).
SCRATCH_PREFIX = "micro-yade-job-"
_SCRATCH_NAME = re.compile(rf"^{SCRATCH_PREFIX}(\d+)-(\d+)-(.+)-[a-z0-9_]+$")
_swept: set[str] = set()               # the scratch roots this process has cleaned once


def new_scratch_folder(root: str | None = None) -> Path:
    """A fresh scratch folder in ``root`` (default :func:`scratch_root`) named after this process."""
    start = psutil.Process().create_time()
    prefix = f"{SCRATCH_PREFIX}{os.getpid()}-{round(start * 100)}-{socket.gethostname()}-"
    return Path(tempfile.mkdtemp(prefix=prefix, dir=root or scratch_root()))


def remove_stale_scratch(root: str | os.PathLike | None = None) -> list[Path]:
    """Delete the scratch folders in ``root`` (default :func:`scratch_root`) whose owner was a
    process of this host that is no longer alive (same pid *and* start time, so a reused pid
    is not taken for the owner); returns them. Folders of live processes, of other hosts (a
    shared ``$MICRO_YADE_SCRATCH``), of other users and of other names are left alone. A
    killed host or worker leaves its in-flight folders behind (its ``execute`` never reaches
    its ``finally``); every campaign removes them when it starts."""
    folder = Path(root or scratch_root())
    _swept.add(str(folder))
    removed = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return []
    host, uid = socket.gethostname(), os.getuid()
    for entry in entries:
        m = _SCRATCH_NAME.match(entry.name)
        if m is None or m.group(3) != host:
            continue
        try:
            if not entry.is_dir() or entry.is_symlink() or entry.stat().st_uid != uid:
                continue
        except OSError:
            continue
        if is_alive({"pid": int(m.group(1)), "start_time": int(m.group(2)) / 100}):
            continue
        shutil.rmtree(entry, ignore_errors=True)
        removed.append(entry)
    return removed


def scratch_root() -> str:
    """Where a worker makes its scratch job folders: $MICRO_YADE_SCRATCH, else the Dask
    worker's local directory, else the system's temporary folder."""
    if os.environ.get(SCRATCH_ENV):
        return os.environ[SCRATCH_ENV]
    try:
        from distributed import get_worker
        return get_worker().local_directory
    except (ImportError, ValueError):
        return tempfile.gettempdir()


def execute(bundle: dict[str, Any], cell: bytes | None, timeout: float, attempt: int = 1,
            yade: str | None = None, tag: str | None = None) -> dict[str, Any]:
    """Run one attempt of a bundled job in a fresh scratch folder; returns the outcome:
    ``returncode``, ``backstop``, ``wall_time_s``, ``stderr_tail``, ``error``, ``worker``,
    ``code`` (the worker's cell code version) and ``files`` (outputs by role, bytes) and
    ``logs`` (this attempt's stdout and stderr, bytes). The scratch folder is deleted."""
    code = cell_code_version()
    outcome: dict[str, Any] = {"worker": socket.gethostname(), "code": code, "files": {},
                               "logs": {}, "returncode": None, "backstop": False,
                               "wall_time_s": 0.0, "stderr_tail": "", "error": ""}
    if bundle["code"] != code:
        outcome["error"] = (f"worker {socket.gethostname()} runs other unit-cell code "
                            f"(micro_yade/cell sha256 {code[:12]}...) than the host "
                            f"({bundle['code'][:12]}...): install the same version of the "
                            f"project on every worker")
        return outcome
    spec = dict(bundle["spec"])
    task = spec["task"]
    files = {"status": "status.json"}
    if task == "prepare":
        files |= {"cell": "cell.yade.gz", "cell_info": "cell.json"}
    else:
        files |= {"loading_path": "path.json", "response": "response.npz",
                  "cell": bundle.get("cell_path") or "cell.yade.gz"}
    spec["files"] = files
    root = scratch_root()
    if root not in _swept:            # a worker cleans up once after the killed workers before it
        remove_stale_scratch(root)
    folder = new_scratch_folder(root)
    try:
        for role, data in bundle["inputs"].items():
            (folder / files[role]).write_bytes(data)
        if cell is not None:
            (folder / files["cell"]).write_bytes(cell)
        job_file = folder / "job.json"
        job_file.write_text(json.dumps(spec))
        run = launch(job_file, timeout, attempt, yade=yade, tag=tag)
        outcome |= {"returncode": run.returncode, "backstop": run.backstop,
                    "wall_time_s": run.wall_time_s, "stderr_tail": run.stderr_tail,
                    "error": run.error}
        names = {role: files[role] for role in OUTPUTS[task]}
        if task == "run_path":
            names["partial"] = partial_name(files["response"])
        for role, name in names.items():
            if (folder / name).exists():
                outcome["files"][role] = (folder / name).read_bytes()
        for name in ("stdout.log", "stderr.log"):
            if (folder / name).exists():
                outcome["logs"][name] = (folder / name).read_bytes()
        return outcome
    finally:
        shutil.rmtree(folder, ignore_errors=True)
