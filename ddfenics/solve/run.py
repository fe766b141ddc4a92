"""Run a DD simulation to files: the results time series, ParaView output and progress (lines, a bar at a terminal)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from mpi4py import MPI

from ..collective import on_root
from ..output.progress import Tracker
from ..output.results_writer import ParaViewWriter, ResultsWriter
from ..output.runfolder import claim
from .problem import DDProblem
from .solver import DDSolver, StepInfo


def prepare_output(out: str | os.PathLike, fresh: bool, comm: MPI.Comm = MPI.COMM_WORLD) -> Callable[..., None]:
    """Start a workflow's output folder (collective): :func:`ddfenics.output.runfolder.claim` on rank
    0 (with ``fresh``, empty it first if ddfenics made it; refuse a folder of other files),
    then every rank raises the same :class:`~ddfenics.errors.RunFolderError` or goes on.
    Returns the progress logger: ``print`` on rank 0, a no-op elsewhere."""
    on_root(comm, claim, out, fresh=fresh, broadcast=False)
    return print if comm.rank == 0 else (lambda *a, **k: None)


def run_dd(problem: DDProblem, times: Iterable[float], out_dir: str | os.PathLike, *, paraview: bool = True,
           log: Callable[[str], None] | None = print, label: str = "", metadata: dict | None = None,
           writers: Iterable = (), **solver_options: Any) -> Path:
    """Solve ``problem`` over ``times``; write ``results.h5`` (and ``paraview.xdmf``) in ``out_dir``.

    ``solver_options``: every keyword of :class:`DDSolver` (``max_iterations, seed, warm_start,
    initial, update, restarts, predictor, shift, moved_fraction``), forwarded unchanged, so the
    defaults are the solver's own (a history-dependent problem starts from its initial material
    states).
    ``writers``: more objects with ``write(solver, info)``, called after every step.
    Prints one line per load step (rank 0): step, time, DD iterations, global distance; at a
    terminal, with a live bar of the load steps (:mod:`ddfenics.output.progress`).
    Returns the path of the results file, on every rank once rank 0 has closed it (collective).
    The file is marked complete only if every step ran.
    """
    out = Path(out_dir)
    solver = DDSolver(problem, **solver_options)
    rank0 = problem.points.comm.rank == 0
    times = list(times)

    path = out / "results.h5"
    with contextlib.ExitStack() as stack:
        bar = stack.enter_context(Tracker(f"{label}DD load steps", len(times), log if rank0 else None))

        def progress(info: StepInfo) -> None:
            bar.line(f"  {label}step {info.step + 1}/{len(times)} t={info.t:.3f}: {info.iterations} DD iterations, "
                     f"global distance {info.global_distance:.4e}{'' if info.converged else ' (NOT converged)'}")
            bar.advance()

        files = [stack.enter_context(ResultsWriter(path, problem, metadata))]
        if paraview:
            files.append(stack.enter_context(ParaViewWriter(out / "paraview.xdmf", problem)))
        solver.run(times, files + list(writers), progress)
    problem.points.comm.barrier()   # rank 0 has closed the file: every rank may read it now
    return path
