"""Work that one rank does for all: run a function on rank 0, give every rank its outcome.

Under ``mpiexec`` some work belongs to one process: lower-scale experiments (a pool of unit
cells, a Dask client), file writes, figures. :func:`on_root` runs such a function on rank 0 of
a communicator and hands every rank its result or, if it raised, its exception, so that all
ranks go on together or fail together (a failure on rank 0 alone would leave the others
waiting in their next collective call). The other ranks wait without spinning: MPICH's
blocking collectives busy-wait, which would take a core from the experiments rank 0 is
running; they poll a non-blocking barrier and sleep between polls (:data:`POLL_S`).

A communicator of one rank, or None, calls the function directly. This module does not import
MPI: it uses the communicator it is given.
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from mpi4py.MPI import Comm

T = TypeVar("T")

#: seconds between two polls of a rank waiting for rank 0
POLL_S = 0.02


def idle_barrier(comm: Comm) -> None:
    """A barrier at which a waiting rank sleeps between polls instead of busy-waiting."""
    request = comm.Ibarrier()
    while not request.Test():
        time.sleep(POLL_S)


def on_root(comm: Comm | None, fn: Callable[..., T], *args: Any, broadcast: bool = True, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)`` on rank 0 of ``comm`` (collective).

    Every rank returns its result (``broadcast=False``: rank 0 returns it, the others None,
    for a result that cannot or need not travel, such as an executor). If ``fn`` raises an
    ``Exception``, every rank raises it: rank 0 the original, the others a copy (or, for an
    exception that cannot be pickled, a RuntimeError with its type and message). ``fn`` runs
    on one rank: it must not call collective operations of ``comm``.
    """
    if comm is None or comm.Get_size() == 1:
        return fn(*args, **kwargs)
    result: Any = None
    outcome: tuple[bool, Any] | None = None
    error: Exception | None = None
    if comm.Get_rank() == 0:
        try:
            result = fn(*args, **kwargs)
            outcome = (True, result if broadcast else None)
        except Exception as exc:
            error = exc
            outcome = (False, _portable(exc))
    idle_barrier(comm)
    ok, value = comm.bcast(outcome, root=0)
    if error is not None:
        raise error
    if not ok:
        raise value
    return result if comm.Get_rank() == 0 else value


def _portable(exc: Exception) -> Exception:
    """``exc`` if it survives pickling, else a RuntimeError naming its type and message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"on rank 0: {type(exc).__name__}: {exc}")
