"""The YADE unit cell as a :class:`ddfenics.oracle.Oracle` (paper §4.2.5).

:class:`YadeUnitCellOracle` prepares (consolidates) its cell once, saves it under
``workdir/cells/<cell key>/`` and reuses it from then on, also across instances and
processes: the key is a hash of the normalised cell spec, so the same spec always finds the
same saved cell and every loading path starts from the same state of the same cell; the
sha256 of the saved file, recorded at preparation, is checked by every job before YADE
loads it. Each loading path becomes one job folder ``workdir/runs/<request key>/``, the key
a hash of the cell key and checksum, the control, the stress unit and the loading path
(with its metadata), and the jobs run on an executor (a local pool by default, or a Dask
client, with no file system shared with the workers: :mod:`micro_yade.campaign`). A request
that already finished well in its folder is answered from there without running YADE
again, so a campaign interrupted by a crash loses only its unfinished jobs.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ddfenics.data.loading_path import LoadingPath
from ddfenics.data.response import ResponsePath

from .campaign import run_jobs
from .cell.spec import STRESS_UNITS, SpecError, cell_key, normalise_cell, normalise_control
from .errors import CampaignError, JobError
from .jobs import JobResult, write_job


class YadeUnitCellOracle:
    """Lower-scale oracle backed by a periodic YADE unit cell.

    Parameters
    ----------
    cell : cell spec (docs/formats.md, "Unit-cell job"; SI units), defaults filled in.
    workdir : folder of the saved cells and of the job folders.
    control : control spec of the loading paths (inertial number, stress tolerance, ...).
    stress_unit : unit of the stresses of loading paths and responses ("kPa" by default).
    executor : ``concurrent.futures.Executor`` or Dask ``Client`` for the jobs (None: a
        local pool per call, one job per core); :func:`micro_yade.cluster.connect` gives a
        client of a running cluster.
    timeout : wall-clock limit of each job attempt (s); ``retries``: extra attempts of a
        failed job.
    share_cells : the workers read the saved cell from ``workdir`` (a file system they
        share with this process) instead of receiving it with each campaign.
    """

    def __init__(self, cell: Mapping[str, Any] | None = None, workdir: str | os.PathLike = "yade_work",
                 control: Mapping[str, Any] | None = None, stress_unit: str = "kPa",
                 executor: Any = None, timeout: float = 3600.0, retries: int = 1,
                 name: str | None = None, share_cells: bool = False) -> None:
        self.cell = normalise_cell(dict(cell or {}))          # raises SpecError early
        self.control = normalise_control(dict(control or {}))
        if stress_unit not in STRESS_UNITS:
            raise SpecError(f"job spec [units.stress]: must be one of {sorted(STRESS_UNITS)}, "
                            f"got {stress_unit!r}")
        self.stress_unit = stress_unit
        self.workdir = Path(workdir).resolve()
        self.executor = executor
        self.timeout = timeout
        self.retries = retries
        self.share_cells = share_cells
        self.key = cell_key(self.cell)
        self.name = name or (f"yade_unit_cell[{self.cell['shape']},n={self.cell['n_particles']},"
                             f"p0={self.cell['p0_Pa']:g}Pa,key={self.key}]")
        self._cell_info: dict[str, Any] | None = None

    @property
    def parameters(self) -> dict[str, Any]:
        """Everything its responses depend on (recorded by the sampling loop, checked on resume)."""
        return {"cell": self.cell, "control": self.control, "stress_unit": self.stress_unit}

    # ------------------------------------------------------------------ the cell
    @property
    def cell_dir(self) -> Path:
        return self.workdir / "cells" / self.key

    @property
    def cell_file(self) -> Path:
        return self.cell_dir / "cell.yade.gz"

    def prepare(self, force: bool = False) -> dict[str, Any]:
        """Consolidate and save the cell (on the executor) unless a saved cell of the same
        spec exists; returns the cell facts (void ratio, stress, coordination, sha256 of the
        saved file, ...). Raises JobError."""
        if self._cell_info is not None and not force:
            return self._cell_info["facts"]
        # a cell prepared before (its sha256 checked) is read back; the job folder's lock
        # makes concurrent oracles prepare once, the others wait and read the cell back
        job = write_job(self.cell_dir, "prepare", self.cell, self.control, self.stress_unit)
        [result] = run_jobs([job], self.executor, self.timeout, self.retries, reuse=not force)
        self._cell_info = result.unwrap()                # type: ignore[assignment]
        return self._cell_info["facts"]                  # type: ignore[index]

    @property
    def cell_info(self) -> dict[str, Any]:
        self.prepare()
        return self._cell_info["facts"]                  # type: ignore[index]

    # ------------------------------------------------------------------ experiments
    def job_files(self, paths: Sequence[LoadingPath]) -> list[Path]:
        """Write one job folder per loading path (the cell must be prepared); the folder of
        an earlier identical request is reused (its outputs, if any, are kept).

        Each path is first put on its grid of :data:`~ddfenics.data.loading_path.QUANTUM_DIGITS`
        significant digits (:meth:`LoadingPath.quantised`): the DEM answers a difference of
        round-off with another response, and paths taken from DD solutions differ by round-off
        between runs on other partitions, so on the grid they are the same request."""
        self.prepare()
        files = []
        for p in (path.quantised() for path in paths):
            folder = self.workdir / "runs" / self.request_key(p)
            files.append(write_job(folder, "run_path", self.cell, self.control,
                                   self.stress_unit, files={"cell": str(self.cell_file)},
                                   loading_path=p, metadata={"oracle": self.name},
                                   cell_sha256=self.cell_info["cell_sha256"]))
        return files

    def request_key(self, path: LoadingPath) -> str:
        """Name of the job folder of ``path``: a hash of everything its response depends on."""
        request = {"cell": self.key, "cell_sha256": self.cell_info["cell_sha256"],
                   "control": self.control, "stress_unit": self.stress_unit,
                   "path": path.to_dict()}
        blob = json.dumps(request, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:20]

    def results(self, paths: Sequence[LoadingPath]) -> list[JobResult]:
        """Run the paths; one :class:`JobResult` per path, in order (failures included).
        Requests that finished well before are read back; repeated paths run once."""
        return run_jobs(self.job_files(paths), self.executor, self.timeout, self.retries,
                        reuse=True, share_cells=self.share_cells)

    def run_many(self, paths: Sequence[LoadingPath]) -> list[ResponsePath | JobError]:
        """Responses to ``paths`` (order preserved), after all jobs finished; a failed job
        has its :class:`JobError` in its place (the :class:`ddfenics.oracle.Oracle` protocol:
        one failure costs one experiment). :meth:`run_all` raises instead."""
        return [r.response if r.ok else r.error for r in self.results(paths)]  # type: ignore[misc]

    def run_all(self, paths: Sequence[LoadingPath]) -> list[ResponsePath]:
        """Like :meth:`run_many`, but raises :class:`CampaignError` if any job failed, after
        all jobs finished, with the good responses kept in its ``results``."""
        outcomes = self.run_many(paths)
        failures: dict[int, JobError] = {i: o for i, o in enumerate(outcomes) if isinstance(o, JobError)}
        if failures:
            raise CampaignError([None if isinstance(o, JobError) else o for o in outcomes], failures)
        return outcomes                                   # type: ignore[return-value]

    def run(self, path: LoadingPath) -> ResponsePath:
        """Response of the cell to one path; raises the job's error if it failed."""
        return self.results([path])[0].unwrap()          # type: ignore[return-value]
