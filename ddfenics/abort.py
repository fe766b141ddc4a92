"""A failure on one MPI rank ends the whole job, with that rank's message.

Under ``mpiexec`` an exception raised on one rank only leaves the other ranks waiting in their
next collective call (an allreduce, a gather, a solve); MPICH's ranks busy-wait there, so the
job spins at full CPU until it is killed by hand or by the scheduler. The helpers here turn such
a failure into ``MPI_Abort`` on ``MPI.COMM_WORLD``: the failing rank prints its traceback (or
the message of a ``SystemExit``) to stderr, headed by its rank, and the launcher ends every
rank within seconds with a non-zero exit status.

* :func:`aborting` is a context manager: ``with aborting(): main()``. The workflows' common
  runner :func:`ddfenics.output.runfolder.run_cli` uses it.
* :func:`abort_on_error` installs it as ``sys.excepthook``, for a script of your own: call it
  once after ``import ddfenics``; an exception that reaches the top level of any rank then
  aborts the job. (A ``sys.exit`` does not reach the hook: exit through an exception, or
  wrap the script in :func:`aborting`, which also aborts on a non-zero ``SystemExit``.)

In a process alone in its MPI world (a serial run), or one that never started MPI, nothing
changes: the exception propagates as usual. This module never starts MPI itself.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback
from collections.abc import Iterator
from types import TracebackType
from typing import NoReturn

#: seconds between the failing rank's message and MPI_Abort: the launcher forwards a rank's
#: stderr asynchronously and drops what it has not read when the abort kills the job (the
#: message went missing now and then in tests/test_abort.py, run_cli mode)
ABORT_GRACE = 0.2


def world_size() -> int:
    """Ranks in ``MPI.COMM_WORLD``; 1 if this process has not started MPI (or has ended it)."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is None or not mpi.Is_initialized() or mpi.Is_finalized():
        return 1
    return mpi.COMM_WORLD.Get_size()


def exit_status(exc: BaseException) -> int:
    """The exit status an exception ends a process with: a ``SystemExit``'s code (1 for a
    message, 0 for None), 1 for anything else."""
    if isinstance(exc, SystemExit):
        code = exc.code
        return 0 if code is None else code if isinstance(code, int) else 1
    return 1


def abort_job(exc: BaseException, tb: TracebackType | None = None) -> NoReturn:
    """Print ``exc`` (its traceback, or a ``SystemExit``'s message) to stderr, headed by this
    rank, and end every rank of ``MPI.COMM_WORLD`` with :func:`exit_status` of it (1 at least)."""
    from mpi4py import MPI

    world = MPI.COMM_WORLD
    if isinstance(exc, SystemExit):
        text = f"{exc.code}\n" if isinstance(exc.code, str) else ""
    else:
        text = "".join(traceback.format_exception(type(exc), exc, tb if tb is not None else exc.__traceback__))
    sys.stdout.flush()
    sys.stderr.write(f"ddfenics: rank {world.Get_rank()} of {world.Get_size()} failed; aborting all ranks\n{text}")
    sys.stderr.flush()
    time.sleep(ABORT_GRACE)
    status = max(exit_status(exc), 1)
    world.Abort(status)
    os._exit(status)   # MPICH's Abort may return once it has told the launcher: end this rank anyway


@contextlib.contextmanager
def aborting() -> Iterator[None]:
    """Run a block; if it raises on a rank of a job with several ranks (any exception, or a
    ``SystemExit`` with a non-zero status), abort the whole job from that rank
    (:func:`abort_job`). Serial, or with a zero exit status, the exception propagates."""
    try:
        yield
    except BaseException as exc:
        if world_size() > 1 and exit_status(exc) != 0:
            abort_job(exc)
        raise


def abort_on_error() -> None:
    """Make an exception that reaches the top level of any rank abort the whole MPI job
    (``sys.excepthook``; see the module docstring). Serial runs keep Python's own report.
    Calling it again changes nothing."""
    if getattr(sys.excepthook, "_ddfenics_abort", False):
        return
    previous = sys.excepthook

    def hook(kind: type[BaseException], exc: BaseException, tb: TracebackType | None) -> None:
        if world_size() > 1:
            abort_job(exc, tb)
        previous(kind, exc, tb)

    hook._ddfenics_abort = True   # type: ignore[attr-defined]
    sys.excepthook = hook
