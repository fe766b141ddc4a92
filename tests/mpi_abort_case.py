"""A script that fails on rank 1 only while rank 0 waits in a collective:
``mpiexec -n 2 python mpi_abort_case.py MODE`` with MODE ``run_cli`` (a workflow's runner; the
failure is a RunFolderError, which run_cli turns into a SystemExit with its message), ``hook``
(:func:`ddfenics.abort_on_error`) or ``aborting`` (the context manager). Unguarded, the
same script spins until it is killed."""

import sys
import time

import ddfenics as dd  # noqa: I001  (MPI before anything else)
from mpi4py import MPI

from ddfenics.errors import RunFolderError
from ddfenics.output.runfolder import run_cli

MESSAGE = "rank 1 failed on purpose"


def main() -> None:
    comm = MPI.COMM_WORLD
    if comm.rank == 1:
        time.sleep(0.5)   # rank 0 is inside the allreduce by now
        raise (RunFolderError if mode == "run_cli" else RuntimeError)(MESSAGE)
    comm.allreduce(1)


mode = sys.argv[1]
if mode == "run_cli":
    run_cli(main)
elif mode == "hook":
    dd.abort_on_error()
    main()
elif mode == "aborting":
    with dd.aborting():
        main()
else:
    raise SystemExit(f"unknown mode {mode!r}")
