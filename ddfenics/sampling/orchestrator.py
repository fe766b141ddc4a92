"""The adaptive goal-oriented sampling loop (paper §3, Fig. 3), on disk and resumable.

Each iteration: a DD simulation with the current data sets -> coverage analysis ->
clustering of the poorly covered states or paths, per region -> one lower-scale experiment
per cluster -> expansion of the region's data set. It stops after ``max_iterations`` DD
simulations, when the global distance at the final step falls below ``global_distance_tol``,
or when there is nothing left to sample (no poorly covered sample, or no cluster).

Everything an iteration produces is kept under ``workdir/iterations/NNN/``:
``datasets.h5`` (the data sets the DD simulation used), the DD results and ParaView files,
``analysis.npz`` (coverage, labels, representatives: :mod:`.analysis`), ``responses/`` (the lower-scale
results) and, written last and atomically, ``record.json``. An interrupted run resumes after
its last iteration with a record and ends with the same result as an uninterrupted one
(the DD solver, the clustering and the oracles are deterministic for given seeds).

The options the results depend on (:meth:`AdaptiveSampling.options_record`: the loop's, the
regions', and those the caller passes as ``run_options``, e.g. a workflow's command line) are
recorded at the first run in ``workdir/run_options.json``; a resume with other values is
refused with the list of differences (:func:`ddfenics.output.runfolder.check_options`).
``summary.json`` (the records of all iterations, the options, and what the caller adds with
:meth:`AdaptiveSampling.write_summary`) is written atomically after every iteration and
rebuilt from the records when a run resumes, so a damaged summary never stops a resume.

Under MPI (``comm``) every rank runs the loop: the DD simulation and the evaluation are
collective, while rank 0 alone analyses the results, runs the experiments, expands the data
sets and writes every file; the others wait for it without spinning and receive its record
(:func:`ddfenics.collective.on_root`), so an error there reaches every rank.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..collective import on_root
from ..data.atomic import write_json
from ..data.dataset import MaterialDataSet, load_datasets, save_datasets
from ..data.loading_path import LoadingPath
from ..method.metric import Metric
from ..oracle import Oracle
from ..output.progress import Tracker
from ..output.results import DDResults
from ..output.runfolder import check_options
from .analysis import FILENAME as ANALYSIS_FILE, Analysis, RegionAnalysis
from .clustering import Clustering
from .consistency import ConsistencyCheck
from .coverage import Coverage, check_volume_weight, parse_threshold
from .expansion import expand
from .experiments import mechanical_path, state_path

if TYPE_CHECKING:
    from mpi4py.MPI import Comm

#: simulate(datasets, iteration, out_dir) -> path of the results file it wrote
Simulation = Callable[[dict[str, MaterialDataSet], int, Path], Path]
#: evaluate(iteration, results, datasets) -> extra fields of the iteration record
Evaluation = Callable[[int, DDResults, dict[str, MaterialDataSet]], dict[str, Any]]


def oracle_record(oracle: Oracle) -> dict[str, Any]:
    """What the loop records of an oracle, and checks on resume: its class, its name, the class
    of its material model (if it has one, ``oracle.model``) and its ``parameters`` (JSON
    values; an oracle without them is recorded without, and a resume cannot tell its
    parameters apart: give it a ``parameters`` attribute)."""
    record: dict[str, Any] = {"class": f"{type(oracle).__module__}.{type(oracle).__qualname__}", "name": oracle.name}
    model = getattr(oracle, "model", None)
    if model is not None:
        record["model"] = f"{type(model).__module__}.{type(model).__qualname__}"
    parameters = getattr(oracle, "parameters", None)
    record["parameters"] = None if parameters is None else json.loads(json.dumps(parameters, default=_plain))
    return record


def _plain(value: Any) -> Any:
    """JSON form of the values oracles hold in their parameters (arrays, numpy scalars, paths)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


@dataclass
class RegionSampling:
    """How the data set of one region grows.

    oracle : its lower-scale model.
    metric : the metric of eq. (8) the DD simulation uses in the region. The loop whitens the
        samples for the clustering and finds duplicates with the metric stored in the DD
        results file (the one the run used: :meth:`DDResults.metric`) and refuses a
        simulation whose metric differs from this one.
    control : the stress-control mask of the experiments (ncomp bools, True = stress
        controlled), or a callable ``(iteration, step) -> mask``: the control type may change
        per iteration (§4.2.6) and along the loading (e.g. stress control in an isotropic
        stage, then eps_zz and the other stresses in the axial stage). ``step`` is the stored
        DD step a state comes from, or that an increment of a path ends at.
    max_experiments : at most this many experiments per iteration (the representatives of the
        most poorly covered samples first); None: one per representative.
    """

    oracle: Oracle
    metric: Metric
    control: np.ndarray | Callable[[int, int], np.ndarray] = field(default_factory=lambda: np.zeros(6, dtype=bool))
    max_experiments: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.oracle, Oracle):
            missing = [a for a in ("name", "run", "run_many") if not hasattr(self.oracle, a)]
            raise TypeError(f"RegionSampling(oracle=...) needs an oracle (ddfenics.oracle.Oracle: name, run, "
                            f"run_many); a {type(self.oracle).__name__} has no {', '.join(missing)}. A material "
                            "model is not an oracle: wrap it in one (e.g. ddfenics.materials.DruckerPragerOracle(model))")

    def mask(self, iteration: int, step: int) -> np.ndarray:
        m = self.control(iteration, step) if callable(self.control) else self.control
        m = np.asarray(m, dtype=bool)
        if m.shape != (self.metric.ncomp,):
            raise ValueError(f"control mask must have {self.metric.ncomp} entries, got shape {m.shape}")
        return m


@dataclass
class _Plan:
    """The experiments of one region in one iteration: their loading paths, each with the
    label of its cluster, and the metric their responses are keyed with."""

    region: str
    metric: Metric
    n_clusters: int
    n_noise: int
    paths: list[LoadingPath] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)

    def add(self, path: LoadingPath, label: int) -> None:
        self.paths.append(path)
        self.labels.append(label)


@dataclass(frozen=True)
class SamplingOptions:
    """Options of the loop (defaults from the paper), checked when they are made.

    mode : "state" (§4.1: element states) or "path" (§4.2: element paths).
    max_iterations : at most this many DD simulations.
    global_distance_tol : stop when the global distance at the final step is at most this.
    threshold : poorly covered above it: "median", a quantile "q0.75" or a number
        (:meth:`Coverage.analyse`).
    clustering : the DBSCAN of the poorly covered samples.
    volume_weight : path mode: "relative" or "absolute" (:meth:`Coverage.analyse`).
    duplicate_tolerance : relative tolerance of the duplicate check (:func:`expand`).
    strain_paths : path mode: from this iteration on (None: never) every representative is
        also driven along its own DD strain path under full strain control, besides its
        mixed-control experiment (two experiments per cluster): the data then hold the
        material's stresses at the strains the DD solution reached, a fixed point of the loop
        like FE^2's (docs/history.md, "Experiments along the DD strain paths").
    consistency_tol : stop when the consistency error of the iteration's DD solution is at most
        this (:mod:`.consistency`; 0: never), before its experiments are run: a solution the
        lower-scale model confirms along its own strain paths needs no more data. Needs the
        loop's consistency check.
    """

    mode: str = "state"                        # "state" (§4.1) or "path" (§4.2)
    max_iterations: int = 12
    global_distance_tol: float = 0.0
    threshold: float | str = "median"
    clustering: Clustering = field(default_factory=Clustering)
    volume_weight: str = "relative"            # path mode: see Coverage.analyse
    duplicate_tolerance: float = 1e-9
    strain_paths: int | None = None
    consistency_tol: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in ("state", "path"):
            raise ValueError(f"mode must be 'state' or 'path', got {self.mode!r}")
        if self.strain_paths is not None:
            if isinstance(self.strain_paths, bool) or int(self.strain_paths) != self.strain_paths or self.strain_paths < 0:
                raise ValueError(f"strain_paths must be None or an iteration number >= 0, got {self.strain_paths!r}")
            if self.mode != "path":
                raise ValueError("strain_paths drives the representatives' DD strain paths: path mode only")
        if not (np.isfinite(self.consistency_tol) and self.consistency_tol >= 0):
            raise ValueError(f"consistency_tol must be a non-negative number, got {self.consistency_tol!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if not (np.isfinite(self.global_distance_tol) and self.global_distance_tol >= 0):
            raise ValueError(f"global_distance_tol must be a non-negative number, got {self.global_distance_tol!r}")
        parse_threshold(self.threshold)
        if not isinstance(self.clustering, Clustering):
            raise TypeError(f"clustering must be a Clustering, got {type(self.clustering).__name__}")
        check_volume_weight(self.volume_weight)
        if not (np.isfinite(self.duplicate_tolerance) and self.duplicate_tolerance >= 0):
            raise ValueError(f"duplicate_tolerance must be a non-negative number, got {self.duplicate_tolerance!r}")


class AdaptiveSampling:
    """The sampling loop of §3.

    Parameters
    ----------
    workdir : where every iteration is kept (created; an existing run there is resumed).
    simulate : runs the DD simulation of the problem with given data sets (see ``Simulation``).
    sampling : one :class:`RegionSampling` per region (data set) name.
    initial : the initial data sets (used only when the run starts afresh).
    options : :class:`SamplingOptions`.
    evaluate : optional extra per-iteration metrics (errors against a reference, ...).
    log : progress printer (default ``print``; at a terminal, lines above a live bar of the
        iterations: :mod:`ddfenics.output.progress`).
    run_options : the caller's options the results depend on (JSON values), recorded with the
        loop's own at the first run and checked on resume; e.g.
        :func:`ddfenics.output.runfolder.options_of` of a workflow's command line.
    comm : under MPI, the communicator of the DD simulations (every rank runs the loop, and
        ``simulate`` and ``evaluate`` on all of them); rank 0 alone writes every file, runs the
        experiments and decides the expansion, and the other ranks receive its record and
        read its files (:func:`ddfenics.collective.on_root`). None: one process.
    consistency : the consistency check of every iteration's DD solution
        (:mod:`.consistency`: each region's oracle under full strain control along the DD strain
        paths of the cluster representatives and of a fixed random sample of elements;
        ``consistency_error`` and its companions in the record); None: no check. It costs
        ``consistency.sample_size`` experiments per region and iteration plus one per
        representative, and changes nothing the loop decides (not a recorded option) but its
        stop with ``SamplingOptions.consistency_tol``.
    """

    def __init__(self, workdir: str | os.PathLike, simulate: Simulation, sampling: Mapping[str, RegionSampling],
                 initial: Mapping[str, MaterialDataSet], options: SamplingOptions | None = None,
                 evaluate: Evaluation | None = None, log: Callable[[str], None] = print, *,
                 run_options: Mapping[str, Any] | None = None, comm: Comm | None = None,
                 consistency: ConsistencyCheck | None = ConsistencyCheck()) -> None:
        self.workdir = Path(workdir)
        self.simulate = simulate
        self.sampling = dict(sampling)
        missing = set(initial) ^ set(self.sampling)
        if missing:
            raise ValueError(f"initial data sets and sampling must name the same regions; mismatch: {sorted(missing)}")
        self.initial = dict(initial)
        self.options = options or SamplingOptions()
        self.evaluate = evaluate
        self.log = log
        self.run_options = dict(run_options or {})
        self.comm = comm
        if consistency is not None and not isinstance(consistency, ConsistencyCheck):
            raise TypeError(f"consistency must be a ConsistencyCheck or None, got {type(consistency).__name__}")
        if consistency is None and self.options.consistency_tol > 0:
            raise ValueError("SamplingOptions(consistency_tol=...) stops on the consistency check: give the loop "
                             "one (consistency=ConsistencyCheck(...))")
        self.consistency = consistency
        self._recorded_options: dict[str, Any] | None = None
        self._say = log          # the lines of an iteration: through the progress tracker while the loop runs

    # ------------------------------------------------------------------ paths
    def iteration_dir(self, k: int) -> Path:
        return self.workdir / "iterations" / f"{k:03d}"

    def options_record(self) -> dict[str, Any]:
        """Everything the results depend on that the loop knows: its options, each region's
        oracle, metric, control (a callable control is known only through ``run_options``)
        and experiment cap, and the caller's ``run_options``."""
        opt = self.options
        regions = {}
        for name, rs in sorted(self.sampling.items()):
            control = "callable (see the caller's options)" if callable(rs.control) else \
                np.asarray(rs.control, dtype=bool).tolist()
            regions[name] = {"oracle": oracle_record(rs.oracle), "metric": rs.metric.C.tolist(), "control": control,
                             "max_experiments": rs.max_experiments}
        sampling = {"mode": opt.mode, "max_iterations": opt.max_iterations,
                    "global_distance_tol": opt.global_distance_tol, "threshold": opt.threshold,
                    "clustering": dict(vars(opt.clustering)), "volume_weight": opt.volume_weight,
                    "duplicate_tolerance": opt.duplicate_tolerance}
        if opt.strain_paths is not None:   # recorded when used: folders written before the option resume
            sampling["strain_paths"] = opt.strain_paths
        if opt.consistency_tol > 0:
            sampling["consistency_tol"] = opt.consistency_tol
        return {"sampling": sampling,
                "regions": regions, "caller": self.run_options}

    def records(self) -> list[dict[str, Any]]:
        """Records of the completed iterations, in order."""
        out = []
        k = 0
        while (self.iteration_dir(k) / "record.json").exists():
            out.append(json.loads((self.iteration_dir(k) / "record.json").read_text()))
            k += 1
        return out

    # ------------------------------------------------------------------ the loop
    def run(self) -> list[dict[str, Any]]:
        """Run (or resume) the loop; returns the records of all iterations. Raises
        :class:`~ddfenics.errors.RunFolderError` if a resume would change the options.
        Collective over ``comm``."""
        records = self.records()
        self._recorded_options = on_root(self.comm, self._start, records)
        if records and records[-1].get("stop"):
            self.log(f"sampling: run in {self.workdir} already finished ({records[-1]['stop']})")
            return records
        k = len(records)
        if k > 0:
            self.log(f"sampling: resuming after iteration {k - 1}")
        with Tracker("sampling iterations", self.options.max_iterations, self.log) as bar:
            bar.advance(k)
            self._say = bar.line
            while True:
                rec = self._iteration(k)
                records.append(rec)
                self.write_summary(records)
                bar.advance()
                if rec.get("stop"):
                    bar.line(f"sampling: stop after iteration {k}: {rec['stop']}")
                    return records
                k += 1

    def _start(self, records: list[dict[str, Any]]) -> dict[str, Any]:
        """Check (or record) the options, rebuild the summary of a resumed run, save the
        initial data sets of a new one; returns the recorded options."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._recorded_options = check_options(self.workdir, self.options_record(), first_run=not records)
        if records:
            self.write_summary(records)   # rebuilt from the records: a damaged summary does not matter
        else:
            self.iteration_dir(0).mkdir(parents=True, exist_ok=True)
            save_datasets(self.iteration_dir(0) / "datasets.h5", self.initial)
        return self._recorded_options

    def _iteration(self, k: int) -> dict[str, Any]:
        """Iteration k: the DD simulation and the evaluation (every rank), then its
        conclusion (:meth:`_conclude`, on rank 0); returns its record."""
        t0 = time.perf_counter()
        d = self.iteration_dir(k)
        datasets = load_datasets(d / "datasets.h5")
        size = sum(len(ds) for ds in datasets.values())
        self._say(f"sampling: iteration {k}: DD simulation with {size} data points "
                 f"({', '.join(f'{n}: {len(ds)}' for n, ds in datasets.items())})")
        results = DDResults(self.simulate(datasets, k, d))
        if not results.complete:
            raise RuntimeError(f"iteration {k}: the DD results file {results.path} is incomplete")
        extra = {} if self.evaluate is None else self.evaluate(k, results, datasets)
        return on_root(self.comm, self._conclude, k, results, datasets, extra, t0)

    def _conclude(self, k: int, results: DDResults, datasets: dict[str, MaterialDataSet], extra: dict[str, Any],
                  t0: float) -> dict[str, Any]:
        """The coverage analysis, the stop decision, the experiments and expansion of
        iteration k, and its files (the next data sets, the analysis, the record written
        last); returns the record."""
        opt = self.options
        d = self.iteration_dir(k)
        size = sum(len(ds) for ds in datasets.values())
        cov = Coverage.analyse(results, opt.mode, opt.threshold, volume_weight=opt.volume_weight)
        rec: dict[str, Any] = {
            "iteration": k, "database_size": size, "dataset_sizes": {n: len(ds) for n, ds in datasets.items()},
            "global_distance": float(results.global_distance[-1]),
            "global_distance_per_step": results.global_distance.tolist(),
            "median_local_distance": cov.median, "threshold": cov.threshold,
            "n_poorly_covered": cov.n_poorly_covered, "converged_steps": int(results.converged.sum()),
            "n_steps": results.n_steps,
        }
        rec.update(extra)
        last = k + 1 >= opt.max_iterations
        stop = None
        if rec["global_distance"] <= opt.global_distance_tol:
            stop = f"global distance {rec['global_distance']:.3e} <= tolerance {opt.global_distance_tol:.3e}"
        elif cov.n_poorly_covered == 0:
            stop = "no poorly covered element"
        new_sets, n_exp, n_added, failed = datasets, 0, 0, []
        plans: list[_Plan] = []
        analysis: dict[str, RegionAnalysis] = {}
        if stop is None and not last:
            plans, analysis = self._plan(k, results, cov)
            if not any(pl.paths for pl in plans):
                stop = "no cluster: nothing to sample"
        elif stop is None:
            stop = f"iteration budget ({opt.max_iterations} DD simulations) reached"
        n_clusters = sum(pl.n_clusters for pl in plans)
        Analysis(cov.distance, cov.cell, cov.step, cov.region, cov.poorly_covered, analysis).save(d / ANALYSIS_FILE)
        check = ""
        if self.consistency is not None:
            reps = {name: cov.cell[a.representatives] for name, a in analysis.items()}
            result = self.consistency.run(results, {n: rs.oracle for n, rs in self.sampling.items()}, reps)
            rec.update(result.record())
            check = f", consistency error {result.error:.3e} ({result.n_experiments} experiment(s))"
            if stop is None and opt.consistency_tol > 0 and result.error <= opt.consistency_tol:
                stop = f"consistency error {result.error:.3e} <= tolerance {opt.consistency_tol:.3e}"
        if stop is None:
            new_sets, n_exp, n_added, failed = self._sample(k, plans, datasets)
        rec.update(n_clusters=n_clusters, n_experiments=n_exp, n_added=n_added, failed_experiments=failed,
                   stop=stop, wall_time_s=time.perf_counter() - t0)
        self._say(f"sampling: iteration {k}: global distance {rec['global_distance']:.4e}, "
                 f"{cov.n_poorly_covered} poorly covered, {n_clusters} cluster(s), {n_added} point(s) added"
                 f"{check}, {rec['wall_time_s']:.1f} s")
        if stop is None:
            nd = self.iteration_dir(k + 1)
            nd.mkdir(parents=True, exist_ok=True)
            save_datasets(nd / "datasets.h5", new_sets)
        write_json(d / "record.json", rec)
        return rec

    def _plan(self, k: int, results: DDResults, cov: Coverage) -> tuple[list[_Plan], dict[str, RegionAnalysis]]:
        """Cluster the poorly covered samples of every sampled region and make the loading
        path of each experiment (one per representative; with ``strain_paths`` from this
        iteration, two). Returns the plans and the clusterings by region."""
        opt = self.options
        eps = results.cell_field("eps")   # (steps, cells, ncomp)
        sig = results.cell_field("sig")
        plans: list[_Plan] = []
        analysis: dict[str, RegionAnalysis] = {}
        for r, name in enumerate(results.region_names):
            if name not in self.sampling:
                raise ValueError(f"the DD results have a region {name!r} without a RegionSampling")
            rs = self.sampling[name]
            metric = results.metric(name)
            if not np.allclose(metric.C, rs.metric.C, rtol=1e-12, atol=0.0):
                raise ValueError(f"iteration {k}: the DD run {results.path} used another metric in region "
                                 f"{name!r} than its RegionSampling declares (C = {metric.C.tolist()} "
                                 f"against {rs.metric.C.tolist()})")
            sel = np.flatnonzero(cov.poorly_covered & (cov.region == r))
            if sel.size == 0:
                continue
            cells, steps = cov.cell[sel], cov.step[sel]
            if opt.mode == "state":
                e, s = eps[steps, cells], sig[steps, cells]
                samples = metric.whiten(e, s)
            else:
                e, s = eps[:, cells].transpose(1, 0, 2), sig[:, cells].transpose(1, 0, 2)
                samples = metric.whiten(e, s)
                if results.initial_eps is not None:   # paths start at the initial material state
                    e0 = results.cell_average(results.initial_eps)[cells]
                    s0 = results.cell_average(results.initial_sig)[cells]
                    e, s = np.concatenate([e0[:, None], e], axis=1), np.concatenate([s0[:, None], s], axis=1)
            clusters = opt.clustering.fit(samples, cov.distance[sel])
            if opt.mode == "path":  # increment j of a path ends at stored step j (or j - 1 without initial state)
                first = 0 if results.initial_eps is not None else 1
                path_masks = np.stack([rs.mask(k, j) for j in range(first, results.n_steps)])
            reps, rep_labels = clusters.representatives, clusters.representative_label
            if rs.max_experiments is not None and len(reps) > rs.max_experiments:
                keep = np.sort(np.argsort(-cov.distance[sel][reps], kind="stable")[: rs.max_experiments])
                reps, rep_labels = reps[keep], rep_labels[keep]
            plan = _Plan(name, metric, clusters.n_clusters, clusters.n_noise)
            for rep, label in zip(reps, rep_labels):
                meta = {"iteration": k, "region": name, "cluster": int(label), "cell": int(cells[rep]),
                        "step": int(steps[rep])}
                plan.add(state_path(e[rep], s[rep], rs.mask(k, int(steps[rep])), meta) if opt.mode == "state"
                         else mechanical_path(e[rep], s[rep], path_masks, meta), int(label))
                if opt.strain_paths is not None and k >= opt.strain_paths:
                    plan.add(mechanical_path(e[rep], s[rep], np.zeros_like(path_masks), meta | {"control": "strain"}),
                             int(label))
            plans.append(plan)
            analysis[name] = RegionAnalysis(sel, clusters.labels, sel[reps] if len(reps) else np.zeros(0, np.int64),
                                            clusters.radius, clusters.min_samples)
        return plans, analysis

    def _sample(self, k: int, plans: list[_Plan], datasets: dict[str, MaterialDataSet]):
        """Run the planned experiments and expand the data sets with their responses.
        Returns (data sets, experiments, points added, failures)."""
        opt = self.options
        new_sets = dict(datasets)
        n_exp = n_added = 0
        failed: list[dict[str, Any]] = []
        (self.iteration_dir(k) / "responses").mkdir(exist_ok=True)
        for plan in plans:
            name, rs = plan.region, self.sampling[plan.region]
            outcomes = []
            if plan.paths:
                self._say(f"sampling: iteration {k}: {len(plan.paths)} experiment(s) in region {name!r} "
                         f"({plan.n_clusters} cluster(s), {plan.n_noise} noise sample(s)) with {rs.oracle.name}")
                t_exp = time.perf_counter()
                outcomes = rs.oracle.run_many(plan.paths)
                self._say(f"sampling: iteration {k}: region {name!r}: experiments done in "
                         f"{time.perf_counter() - t_exp:.1f} s")
            responses = []
            for i, (path, resp) in enumerate(zip(plan.paths, outcomes)):
                path.save(self.iteration_dir(k) / "responses" / f"{name}_{i:03d}_path.json")
                if isinstance(resp, BaseException):
                    failed.append({"region": name, "experiment": i, "error": f"{type(resp).__name__}: {resp}"})
                    self._say(f"sampling: iteration {k}: experiment {name}/{i} failed and is skipped: {resp}")
                    continue
                resp.save(self.iteration_dir(k) / "responses" / f"{name}_{i:03d}.npz")
                responses.append(resp)
            new_sets[name], report = expand(datasets[name], responses, plan.metric,
                                            which="last" if opt.mode == "state" else "all",
                                            duplicate_tolerance=opt.duplicate_tolerance, iteration=k,
                                            source=f"oracle:{rs.oracle.name}", produced_by="AdaptiveSampling",
                                            clusters=plan.labels)
            n_exp += len(plan.paths)
            n_added += report.n_added
        return new_sets, n_exp, n_added, failed

    def write_summary(self, records: list[dict[str, Any]] | None = None, **extra: Any) -> dict[str, Any]:
        """Write ``summary.json`` atomically: the records (default: those on disk), the
        recorded options and ``extra`` fields (JSON values; others as strings); returns it.
        Not collective: under MPI, rank 0 writes and every rank returns the summary."""
        summary = {"iterations": self.records() if records is None else records,
                   "options": self._recorded_options if self._recorded_options is not None else self.options_record()}
        summary |= extra
        if self.comm is None or self.comm.Get_rank() == 0:
            write_json(self.workdir / "summary.json", summary, default=str)
        return summary
