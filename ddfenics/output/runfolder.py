"""A workflow's output folder: whose it is (a marker file), and the options its results depend on.

* :func:`claim` starts an output folder; every script of the project that writes one (the
  workflows, the tutorial, the benchmarks' figure folders, the API reference) calls it
  first, before it computes anything (through :func:`ddfenics.solve.run.prepare_output` under MPI). A folder ddfenics made holds the marker file
  :data:`MARKER`; only such a folder (or an empty one) is written into, and only such a folder
  is emptied by ``--fresh``: a folder of other files (a thesis, a home directory) is refused
  with a clear error and left untouched. The claiming process holds an exclusive lock on
  :data:`LOCK` until it ends, so a second run in the same folder is refused (and ``--fresh``
  never empties a folder a live run writes into).
* :func:`check_options` records, at the first run, every option the results depend on in
  :data:`OPTIONS_FILE`; a resume with other values is refused with the list of differences
  (options that do not change the results, such as ``--out`` or the number of workers, are
  left out by the caller).

This module imports neither MPI nor dolfinx (the collective wrapper is
:func:`ddfenics.solve.run.prepare_output`; :func:`run_cli` aborts an MPI job through
:mod:`ddfenics.abort`, which uses MPI only if the process started it).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import fcntl
import json
import math
import os
import shutil
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from ..abort import aborting
from ..data.atomic import write_json
from ..errors import RunFolderError

MARKER = ".ddfenics-output"
LOCK = ".ddfenics-output.lock"
OPTIONS_FILE = "run_options.json"
FORMAT = "ddfenics-run-options"

_held: dict[Path, Any] = {}      # the lock files of the folders this process claimed (held until it exits)


def claim(out: str | os.PathLike, *, fresh: bool = False) -> Path:
    """Make ``out`` an output folder of ddfenics (create it and its marker) and hold its lock
    until this process ends; with ``fresh``, empty it first. Raises :class:`RunFolderError`
    if ``out`` is not a folder, holds files but no marker (it is then neither written into
    nor deleted), or is in use by another process."""
    out = Path(out)
    marker = out / MARKER
    if out.is_symlink() and not out.exists():
        raise RunFolderError(f"{out} is a symbolic link to {os.readlink(out)}, which does not exist: create the "
                             "folder it points to, or choose another --out")
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"{out} is not a folder: choose another --out")
    if out.is_dir() and not marker.exists() and any(out.iterdir()):
        action = "delete it (--fresh)" if fresh else "write into it"
        raise RunFolderError(
            f"{out} holds files that ddfenics did not write (it has no {MARKER} marker): refusing to {action}. "
            f"Choose a new or empty folder for --out; to adopt an output folder of an earlier ddfenics version, "
            f"create the marker file {marker}")
    out.mkdir(parents=True, exist_ok=True)
    _lock(out)
    if fresh:
        for child in out.iterdir():         # the folder itself stays (it may be a link, or a mount)
            if child.name in (MARKER, LOCK):
                continue
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    if not marker.exists():
        write_json(marker, {"format": "ddfenics-output", "created": _now()})
    return out


def _lock(out: Path) -> None:
    """Take the folder's lock (flock on ``LOCK``) for the rest of this process, or raise."""
    key = Path(os.path.realpath(out))
    if key in _held:
        return
    fh = open(key / LOCK, "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        owner = fh.read().strip() or "unknown"
        fh.close()
        raise RunFolderError(f"{out} is in use by another run (process {owner}); wait for it to end or choose "
                             "another --out") from None
    fh.seek(0)
    fh.truncate()
    fh.write(str(os.getpid()))
    fh.flush()
    _held[key] = fh


def options_of(args: argparse.Namespace, ignore: Iterable[str] = ("out", "fresh"), *,
               added: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The command-line options of a workflow as plain JSON values, without ``ignore``.

    ``added``: options added after run folders were first written, with the value that gives
    what those runs did; an option at that value is left out, so that a folder recorded before
    it existed still resumes (:func:`check_options`), and one at another value is recorded."""
    skip = set(ignore)
    old = dict(added or {})
    return {k: _plain(v) for k, v in sorted(vars(args).items())
            if k not in skip and not (k in old and v == old[k])}


def check_options(folder: str | os.PathLike, options: Mapping[str, Any], *, first_run: bool) -> dict[str, Any]:
    """Record ``options`` in ``folder/run_options.json`` (with ``first_run``: nothing computed
    yet, so they may also replace a record) or compare them with the record; returns the
    recorded options. Raises :class:`RunFolderError` listing every difference."""
    path = Path(folder) / OPTIONS_FILE
    current = _plain(options)
    if first_run or not path.exists():
        write_json(path, {"format": FORMAT, "format_version": 1, "recorded": _now(), "options": current})
        return current
    try:
        recorded = json.loads(path.read_text())["options"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RunFolderError(f"{path}: cannot read the recorded options ({exc}); start afresh (--fresh)") from exc
    diffs = differences(recorded, current)
    if diffs:
        raise RunFolderError(f"{folder}: refusing to resume with options that change the results "
                             f"(recorded at the first run in {path.name}): {'; '.join(diffs)}. Resume with the "
                             "recorded options, or start afresh (--fresh, or another --out)")
    return recorded


def differences(recorded: Any, current: Any, where: str = "", *, rel_tol: float = 1e-12,
                skip: Callable[[str], bool] | None = None, zero: float = 0.0) -> list[str]:
    """Human-readable differences between two JSON values (dotted keys). Numbers agree within
    ``rel_tol`` (relative), or when both are at most ``zero`` in magnitude (round-off of a
    vanishing quantity); the entries of dicts whose key ``skip(key)`` accepts are left out."""
    if isinstance(recorded, dict) and isinstance(current, dict):
        out = []
        for k in sorted(set(recorded) | set(current)):
            if skip is not None and skip(str(k)):
                continue
            key = f"{where}.{k}" if where else str(k)
            if k not in recorded:
                out.append(f"{key}: not recorded, now {json.dumps(current[k])}")
            elif k not in current:
                out.append(f"{key}: recorded {json.dumps(recorded[k])}, now absent")
            else:
                out += differences(recorded[k], current[k], key, rel_tol=rel_tol, skip=skip, zero=zero)
        return out
    if isinstance(recorded, list) and isinstance(current, list) and len(recorded) == len(current):
        return [d for i, (a, b) in enumerate(zip(recorded, current))
                for d in differences(a, b, f"{where}[{i}]", rel_tol=rel_tol, skip=skip, zero=zero)]
    if _number(recorded) and _number(current) and (math.isclose(recorded, current, rel_tol=rel_tol, abs_tol=1e-300)
                                                   or max(abs(recorded), abs(current)) <= zero):
        return []       # a float recomputed from the same inputs (e.g. a fitted metric) may differ in its last bit
    return [] if recorded == current else [f"{where or 'options'}: recorded {json.dumps(recorded)}, "
                                            f"now {json.dumps(current)}"]


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@contextlib.contextmanager
def exit_on_refusal() -> Iterator[None]:
    """A :class:`RunFolderError` raised inside ends the script with its message (exit status
    1) instead of a traceback: the command-line form of the refusals of this module."""
    try:
        yield
    except RunFolderError as exc:
        raise SystemExit(f"error: {exc}") from None


def run_cli(main: Callable[[], Any]) -> None:
    """Run a workflow's ``main`` under :func:`exit_on_refusal`: a :class:`RunFolderError` ends
    it with its message (exit status 1) instead of a traceback. Under ``mpiexec``, a failure on
    any rank (an exception, or a non-zero ``SystemExit``) aborts every rank with that rank's
    message (:func:`ddfenics.abort.aborting`) instead of leaving the others waiting in a
    collective."""
    with aborting(), exit_on_refusal():
        main()


def _plain(v: Any) -> Any:
    """JSON-plain copy of ``v`` (paths and other objects as strings, tuples as lists)."""
    return json.loads(json.dumps(v, default=str))


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
