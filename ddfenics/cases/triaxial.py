"""The triaxial test of paper §4.2 assembled for the adaptive loop, whatever the oracle.

:class:`TriaxialCase` holds the cylinder (optionally with the 48° band: regions outside and
inside), the loading (consolidated at p0, then axial compression to eps_a at constant cell
pressure, the top displacement-controlled), the history-dependent DD problem, and what the
workflows record and plot per iteration: the macroscopic responses of the mechanical and the
material solutions (stress ratio sigma_zz^t / ((sigma_xx + sigma_yy)/2) with the top 15 %, and
the volumetric strain, §4.2.6), path-distance distributions, global distance, clustered paths
and the localisation.

Data-set access (§4.2.6, Fig. 14): *restricted* (every material point searches only its
region's data set) or *shared* (every point may use all data sets; the initial material state
of a point is still its own region's consolidated state, which informs the assignment).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..fem import fem_utils  # noqa: F401,I001  (dolfinx_solver first)
import numpy as np
from dolfinx import fem, mesh as dmesh
from meshes.tags import BAND, OUTSIDE

from ..data.dataset import MaterialDataSet
from ..data.loading_path import LoadingPath
from ..data.notation import deviatoric_strain
from ..data.response import ResponsePath
from ..fem.bcs import Dirichlet, Pressure
from ..method.admissible import Admissibility
from ..method.convex import LocalConvex
from ..method.metric import Metric
from ..method.projection import Region
from ..output import plotting
from ..output.results import DDResults
from ..sampling.analysis import FILENAME as ANALYSIS_FILE, Analysis
from ..sampling.experiments import control_mask
from ..sampling.orchestrator import AdaptiveSampling
from ..solve.problem import DDProblem
from ..solve.run import run_dd
from ..solve.solver import checked_moved_fraction
from .triaxial_loading import BOTTOM, LATERAL, TOP, curve_error, localisation_ratio, macroscopic_response, rigid_body_pins

#: region name -> cell tag of the band mesh (:mod:`meshes.tags`)
REGION_TAGS = {"outside": OUTSIDE, "inside": BAND}
#: options of the triaxial workflows added after run folders were first written, with the value
#: that gives what the older runs did (:func:`ddfenics.output.runfolder.options_of`)
ADDED_OPTIONS = {"moved_fraction": 0.0, "strain": "standard", "strain_paths": None, "baseline_paths": "strain",
                 "baseline_beyond": 0}


def add_solver_options(parser: argparse.ArgumentParser) -> None:
    """The triaxial workflows' options of the DD solver beyond the update: ``--moved-fraction``
    (:attr:`TriaxialCase.moved_fraction`)."""
    def fraction(text: str) -> float:
        try:
            return checked_moved_fraction(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parser.add_argument("--moved-fraction", type=fraction, default=ADDED_OPTIONS["moved_fraction"], metavar="PHI",
                        help="a DD step ends when the points that still move hold at most this volume fraction "
                             "(DDSolver.moved_fraction; approximate, 0: exact; docs/benchmarks.md: 1e-3 takes a "
                             "third to two thirds fewer iterations)")


def monotonic_path(component: str, n: int, total: float) -> LoadingPath:
    """``n`` equal increments of one Mandel strain component to ``total``, all the other
    stresses held at their consolidated values (e.g. ``"zz"``: drained triaxial compression;
    ``"xz"``: simple shear)."""
    mask = control_mask(component)
    inc = np.zeros((n, 6))
    inc[:, list(mask).index(False)] = total / n
    return LoadingPath(inc, mask)


def dataset_from_responses(responses: Sequence[ResponsePath], labels: Sequence[str]) -> MaterialDataSet:
    """A data set of response paths (one path each, in order), every path starting at the
    reference state of the experiments: its first point (index 0) is the initial state."""
    if not responses:
        raise ValueError("no response to build a data set from")
    ds = None
    for r, label in zip(responses, labels):
        args = (r.strain, r.stress, r.free_energy, r.dissipation, np.zeros(r.n_states), np.arange(r.n_states))
        if ds is None:
            ds = MaterialDataSet(*args, provenance=[{"batch": 0, "n_points": r.n_states, "iteration": None,
                                                     "source": "initial", "produced_by": label}])
        else:
            ds = ds.appended(*args, source="initial", produced_by=label)
    return ds


def union(datasets: Sequence[MaterialDataSet]) -> tuple[MaterialDataSet, list[int]]:
    """All data sets as one (path ids renumbered), and the offset of each in it."""
    out, offsets = datasets[0], [0]
    for ds in datasets[1:]:
        offsets.append(len(out))
        out = out.appended(ds.strain, ds.stress, ds.free_energy, ds.dissipation, ds.path_id, ds.step,
                           source="union")
    return out, offsets


@dataclass
class TriaxialCase:
    """The §4.2 triaxial test on a cylinder mesh, for history-dependent DD.

    Parameters
    ----------
    mesh, cell_tags, facet_tags : the cylinder (``meshes.create_cylinder``); with a band, cell
        tags 1 (outside) and 2 (inside).
    region_names : region names, ``["outside"]`` or ``["outside", "inside"]``.
    metric : the metric of eq. (8).
    p0, eps_a, height, n_steps : cell pressure, final axial strain, height, load steps.
    admissibility : the admissible set (§2.2).
    shared : iteration -> whether all points may use all data sets (§4.2.6).
    update : the DD update, "plain" (eq. 9-14) or "accelerated" (:class:`ddfenics.solve.solver.DDSolver`).
    shift : the accelerated update's shift factor (``DDSolver(shift=...)``; None: the solver's
        default for history data, 2; softening data want less, :mod:`ddfenics.method.accelerated`
        point 6).
    local_convex : None (nearest admissible data points) or a :class:`~ddfenics.method.convex.LocalConvex`
        (interpolated admissible states, :mod:`ddfenics.method.admissible`).
    search_screening : skip the searches whose answer is proven unchanged (exact;
        :class:`~ddfenics.solve.problem.DDProblem`).
    moved_fraction : a DD step ends when the points that still move hold at most this volume
        fraction (``DDSolver(moved_fraction=...)``; approximate, 0: exact).
    strain : the strain operator of the problem (and of the FE reference built from it),
        ``"standard"`` or ``"b-bar"`` (:mod:`ddfenics.fem.strain`).
    """

    mesh: dmesh.Mesh
    cell_tags: dmesh.MeshTags | None
    facet_tags: dmesh.MeshTags
    region_names: list[str]
    metric: Metric
    p0: float
    eps_a: float
    height: float
    n_steps: int
    admissibility: Admissibility = field(default_factory=Admissibility)
    shared: Callable[[int], bool] = lambda iteration: False
    update: str = "plain"
    shift: float | None = None
    local_convex: LocalConvex | None = None
    search_screening: bool = True
    moved_fraction: float = 0.0
    strain: str = "standard"

    def __post_init__(self) -> None:
        checked_moved_fraction(self.moved_fraction)   # here, not at the first DD run after the initial data
        unknown = set(self.region_names) - set(REGION_TAGS)
        if unknown or not self.region_names:
            raise ValueError(f"regions must be among {sorted(REGION_TAGS)}, got {self.region_names}")
        if len(self.region_names) > 1 and self.cell_tags is None:
            raise ValueError("two regions need the cell tags of a band mesh")
        self.V = fem.functionspace(self.mesh, ("Lagrange", 1, (3,)))
        self.times = np.arange(1, self.n_steps + 1) / self.n_steps

    def conditions(self) -> tuple[list, list]:
        """Bottom u_z = 0, top u_z = -eps_a t H, rigid-body pins, cell pressure p0 (the
        consolidated state sigma = -p0 I is the initial material state)."""
        return ([Dirichlet(BOTTOM, 0.0, component=2),
                 Dirichlet(TOP, lambda t: -self.eps_a * t * self.height, component=2),
                 *rigid_body_pins()],
                [Pressure(LATERAL, self.p0)])

    def problem(self, datasets: Mapping[str, MaterialDataSet], shared: bool = False) -> DDProblem:
        """The DD problem with restricted or shared data sets; index 0 of every data set is
        its consolidated (initial) state."""
        two = len(self.region_names) > 1
        tags = [REGION_TAGS[n] if two else None for n in self.region_names]
        if shared and two:
            data, offsets = union([datasets[n] for n in self.region_names])
            regions = [Region(data, self.metric, tag=t, name=n) for n, t in zip(self.region_names, tags)]
            initial = offsets
        else:
            regions = [Region(datasets[n], self.metric, tag=t, name=n) for n, t in zip(self.region_names, tags)]
            initial = [0] * len(regions)
        dirichlet, loads = self.conditions()
        return DDProblem(self.V, regions, dirichlet, loads, facet_tags=self.facet_tags,
                         cell_tags=self.cell_tags if two else None, history=self.admissibility,
                         local_convex=self.local_convex, search_screening=self.search_screening,
                         initial_state=initial, strain=self.strain)

    def simulation(self, log: Callable[[str], None], workflow: str,
                   writers: Callable[[DDProblem, int, Path], list] | None = None,
                   finish: Callable[[list, Path], None] | None = None):
        """The ``simulate`` callback of :class:`AdaptiveSampling`: the DD run of an iteration,
        with optional extra writers (built per run) and a ``finish(writers, out_dir)`` hook."""
        def simulate(datasets, k, out_dir):
            shared = bool(self.shared(k))
            pb = self.problem(datasets, shared)
            extra = writers(pb, k, Path(out_dir)) if writers else []
            path = run_dd(pb, self.times, out_dir, update=self.update, shift=self.shift,
                          moved_fraction=self.moved_fraction, log=log,
                          label=f"[it {k}{' shared' if shared else ''}] ",
                          metadata={"workflow": workflow, "iteration": k, "shared_data": shared}, writers=extra)
            if finish is not None:
                finish(extra, Path(out_dir))
            return path
        return simulate

    def responses(self, results: DDResults) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Macroscopic responses of the mechanical and of the material solution."""
        z = results.x[:, 2]
        mech = macroscopic_response(results.field("eps"), results.field("sig"), results.weight, z, self.height)
        mat = macroscopic_response(results.field("eps_star"), results.field("sig_star"), results.weight, z,
                                   self.height)
        return mech, mat

    def localisation(self, results: DDResults) -> dict[str, Any]:
        """The band/outside ratio of the DD solution's deviatoric strain (Fig. 8b's measure,
        :func:`ddfenics.cases.triaxial_loading.localisation_ratio`): ``localisation_ratio_dd`` at the last
        step and ``localisation_ratio_dd_per_step``. Needs the "inside" region."""
        if "inside" not in self.region_names:
            raise ValueError(f"the localisation ratio needs a band (an 'inside' region), got {self.region_names}")
        ratio = localisation_ratio(results.field("eps"), results.weight,
                                   results.region == self.region_names.index("inside"))
        return {"localisation_ratio_dd": float(ratio[-1]), "localisation_ratio_dd_per_step": ratio.tolist()}

    def evaluation(self, reference: Mapping[str, np.ndarray] | None,
                   extra: Callable[[int, DDResults], dict] | None = None):
        """The ``evaluate`` callback: responses (and errors against ``reference``)."""
        def evaluate(k, results: DDResults, datasets) -> dict[str, Any]:
            mech, mat = self.responses(results)
            out: dict[str, Any] = {"shared_data": bool(self.shared(k)),
                                   "mechanical_response": {n: v.tolist() for n, v in mech.items()},
                                   "material_response": {n: v.tolist() for n, v in mat.items()}}
            if reference is not None:
                out |= {"response_error": curve_error(mech["stress_ratio"], reference["stress_ratio"]),
                        "volumetric_error": curve_error(mech["volumetric_strain"], reference["volumetric_strain"]),
                        "material_response_error": curve_error(mat["stress_ratio"], reference["stress_ratio"])}
            if extra is not None:
                out |= extra(k, results)
            return out
        return evaluate

    def figures(self, out: str | os.PathLike, loop: AdaptiveSampling, records: list[dict],
                reference: Mapping[str, np.ndarray] | None, reference_label: str = "reference") -> None:
        """Figs. 8b, 10, 11, 12, 13a, 13b of the paper, for this run."""
        out = Path(out)
        its = [r["iteration"] for r in records]
        ea = self.eps_a * self.times
        for kind, fig in (("mechanical_response", "fig11_mechanical_response"),
                          ("material_response", "fig12_material_response")):
            for quantity, label in (("stress_ratio", r"$\sigma_{zz}^t / ((\sigma_{xx}+\sigma_{yy})/2)$"),
                                    ("volumetric_strain", r"$\epsilon_V$")):
                curves = {f"iteration {k + 1}": (ea, np.array(r[kind][quantity])) for k, r in zip(its, records)}
                ref = None if reference is None else (ea, np.asarray(reference[quantity]))
                plotting.plot_curves(curves, out / f"{fig}_{quantity}.png", r"$\epsilon_a$", label, ref,
                                     reference_label=reference_label)
        dists = [Analysis.load(loop.iteration_dir(k) / ANALYSIS_FILE).distance for k in its]
        plotting.plot_distance_distributions(dists, out / "fig13a_path_distances.png", "element path distance")
        plotting.plot_global_distance(its, [r["global_distance"] for r in records], out / "fig13b_global_distance.png")
        self._clustered_paths(loop, its, out / "fig10_clustered_paths.png")
        last = DDResults(loop.iteration_dir(its[-1]) / "results.h5")
        cell_x = last.cell_average(last.x)
        es = deviatoric_strain(last.cell_field("eps", last.n_steps - 1))
        plotting.plot_localisation(cell_x, es, out / "fig8b_localisation.png",
                                   f"deviatoric strain, iteration {its[-1] + 1}, eps_a = {ea[-1]:.0%}")

    def _clustered_paths(self, loop: AdaptiveSampling, its: list[int], path: Path) -> None:
        """Fig. 10 for the first iteration whose analysis found clusters (else the first)."""
        analyses = {k: Analysis.load(loop.iteration_dir(k) / ANALYSIS_FILE) for k in its
                    if (loop.iteration_dir(k) / ANALYSIS_FILE).exists()}
        if not analyses:
            return
        with_clusters = [k for k, a in analyses.items()
                         if any(a.by_region[n].n_clusters > 0 for n in self.region_names if n in a.by_region)]
        k = with_clusters[0] if with_clusters else min(analyses)
        res, a = DDResults(loop.iteration_dir(k) / "results.h5"), analyses[k]
        eps, sig = res.cell_field("eps"), res.cell_field("sig")
        pe, ps, lab, offset = [], [], [], 0
        for name in self.region_names:
            if name not in a.by_region:
                continue
            cells = a.cell[a.by_region[name].samples]
            pe.append(eps[:, cells].transpose(1, 0, 2))
            ps.append(sig[:, cells].transpose(1, 0, 2))
            labels = a.by_region[name].labels
            lab.append(np.where(labels >= 0, labels + offset, -1))
            offset += a.by_region[name].n_clusters
        if pe:
            plotting.plot_paths(np.concatenate(pe), np.concatenate(ps), np.concatenate(lab), path,
                                f"poorly covered paths, iteration {k + 1}: {offset} cluster(s), noise in grey")
