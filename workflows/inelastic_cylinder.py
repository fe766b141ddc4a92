"""History-dependent DD with path-based adaptive sampling, against a known inelastic material
(paper §2.2, §3, §4.2.4-4.2.5; the §4.2 triaxial test with a constitutive oracle for LS-DEM).

The §4.2 triaxial test: a cylinder (D = 1 cm, H = 2.3 cm) consolidated isotropically at
100 kPa, then compressed axially to 15 % at constant cell pressure. The lower-scale model is
a non-associated Drucker-Prager material with exact thermodynamics
(:mod:`ddfenics.materials`), so the answer is known.

Another lower-scale model: ``main(argv, materials)`` takes one model per region (any model of
the driver's protocol, :class:`ddfenics.materials.driver.MaterialModel`, e.g.
:class:`ddfenics.materials.j2.J2Plasticity`), which becomes the region's oracle
(:class:`ddfenics.materials.oracle.ModelOracle`) and the FE reference's material (``main``'s
docstring; tests/test_workflows.py runs it with J2).

Cases (--case):

* ``band`` (default, Validation 2): the mesh has a band of elements at 48° (paper Fig. 8b);
  the material inside is weaker (friction angle 30° against 35°), each region has its own
  data set and oracle. The reference is the direct FE solution of the same problem with the
  model (:class:`~ddfenics.materials.fe.ConstitutiveFE`, Newton with return mapping).
  Measured with --quick (defaults, 6 iterations, 124 -> 1213 data points; the accelerated
  update's shift a = 2 of history data): response error 0.132, 0.0166, 0.0123, 0.0118,
  0.0119, 0.0118; stress error against FE on element averages (``stress_error_element``, the
  resolution at which the loop samples) 0.123, 0.043, 0.041, 0.041, 0.040, 0.040; at the Gauss
  points (``stress_error``) 0.205, then 0.167-0.169. The FE stress oscillates between the Gauss
  points of an element (volumetric locking of the linear hexahedra under plastic flow), and
  that share of it (``reference_stress_within_element``, 0.165) is nearly all of the
  point error (docs/history.md, "Element and point errors").
* ``homogeneous`` (Validation 1): one region, one material; the reference is the oracle's own
  drained triaxial response, which the DD response must approach (--quick: response error
  0.123 -> 2.0e-4 in 3 iterations).

DD: the accelerated update with interpolated admissible states of 8 data points (the
configuration whose error falls with the data, docs/history.md); ``--update plain
--interpolation 0`` gives the paper's plain scheme with nearest admissible points.

Data efficiency (``--baselines``, band cases): after the loop, DD runs with random-path data
sets (:mod:`ddfenics.sampling.random_paths`) at sizes doubling from the adaptive final size,
until one reaches the adaptive final element stress error, and ``--baseline-beyond`` sizes more
(:func:`ddfenics.sampling.efficiency.points_needed`). ``--baseline-paths mixed`` (default): each
region's oracle under the loop's control, to end points of a Latin hypercube over the FE box
of the controlled quantities; ``strain``: monotonic strain paths to final strains uniform in the
box of the FE strains. The results go to summary.json ``data_efficiency`` and error_vs_size.png
(both error measures). Measured with --quick (docs/history.md): the mixed-control baseline
reaches the adaptive 0.040 with 2 294 points against 1 169 (2.0x), and levels off near 0.04
up to 18 662 points; the strain paths never converge (element errors 0.51-1.42 up to 38 812
points).
* ``localise``: the band mesh with a weaker band that softens (friction angle 26°, cohesion
  20 kPa softening linearly to 0 over a plastic shear strain of 0.15, H = 100 kPa: net
  softening while the cohesion falls) in the band case's outside (35°, H = 500 kPa). The
  direct FE solution: the whole band flows from the first step and reaches its residual
  strength, the outside keeps loading plastically (every point plastic, the stress ratio rises
  every step, 3.57 -> 4.29 with --quick), and the band/outside ratio of the volume-averaged
  deviatoric strain eps_S = sqrt(2/3)|dev eps| (:func:`ddfenics.cases.triaxial_loading.localisation_ratio`)
  grows while the band softens: 2.63 -> 3.51 (``--quick``), 3.06 -> 4.79 -> 4.45 (paper mesh).
  At 48° the band's simple shear is, in the x-z axes, nearly a plane-strain compression
  (eps_xx ~ -eps_zz, eps_yy small; the FE band ends at eps = (0.30, 0.16, -0.32)), which
  neither initial history contains: without a third, plane-strain initial history (eps_zz to
  15 %, eps_yy = 0, the other stresses held) the DD solution does not localise at all (ratio
  1.00 ± 0.04 over 6 iterations, response error 0.055-0.060, measured). The band's experiments
  control eps_zz and eps_yy (the band's shear in the x-z plane is a plane-strain deformation)
  and the other stresses. Measured with --quick, iterations 0-5: DD ratio at the end 2.31,
  3.21, 3.09, 3.10, 3.08, 3.21 against FE 3.51, response error 0.049, 0.051, 0.048, 0.032,
  0.027, 0.026; both bars of the convergence issue (ratio within 10 %, response error <= 0.03)
  are met at the last iteration. The localisation history is not FE's: the DD band localises
  from step 4-5 (ratio 1.2-1.4 over steps 1-3, FE 2.6-3.0) and overshoots (5.9 at step 6)
  before it settles; the element stress error against FE is 0.12. With eps_zz control alone
  in the band (the hardening case's) the ratio ends at 1.99 (response error 0.032), with
  ``--control-inside zz,yy,xz`` at 3.44 (0.059), with ``--control-inside xz`` at 0.4-0.5
  (docs/history.md, "Localisation of the softening band", lists the options measured). With
  ideal data (every Gauss point's own FE path) the same DD solver localises with FE from the
  first step (tests/test_history_localisation.py). This case keeps the shift 1/2 of the
  accelerated update (its band softens; ddfenics.method.accelerated, point 6). summary.json holds
  per iteration ``localisation_ratio_fe`` and ``localisation_ratio_dd`` (final step) with
  their per-step values, and Fig. 8b is drawn for both (fig8b_localisation.png: DD, last
  iteration; fig8b_localisation_fe.png).

Initial data: per region, two loading histories from the consolidated state run by the oracle:
drained triaxial compression to 5 % only (eps_zz controlled, the other stresses held) and
simple shear to 15 % (eps_xz controlled, the other stresses held), 30 increments each (62
points), and for ``localise`` also plane-strain compression to 15 % (93 points): scarce, and
without the answer beyond a third of the test. Path
sampling: elements above the median path distance are clustered by DBSCAN with the path metric
of eq. (25) (r = 0.1 x mean path distance, s_min = ceil(n_p/10)); one path per cluster, the
closest to the time-averaged cluster path, and the 10 most poorly covered noise paths, are run
by the region's oracle with mixed control: eps_zz (and in the softening band eps_yy) and the
other stresses (§4.2.5). The paper controls eps_xz inside the band, where its sand localises
in simple shear; this hardening Drucker-Prager band does not localise, its elements deform
triaxially, and eps_zz control serves them better (``--control-inside xz`` gives the paper's
choice; ``--control-change
2:inside=all`` changes a region's control from a sampling iteration on, and docs/history.md
measures mixed control followed by pure strain control). The oracle integrates
each path increment in 4 sub-steps; an experiment it cannot integrate (a load reversal within
one increment) is skipped and recorded in ``failed_experiments``.

    .venv/bin/python workflows/inelastic_cylinder.py --quick --out out/inelastic
    .venv/bin/python workflows/inelastic_cylinder.py --case homogeneous --quick --out out/inelastic_hom
    .venv/bin/python workflows/inelastic_cylinder.py --case localise --quick --out out/inelastic_loc

Outputs in --out: summary.json (per iteration database_size, global_distance, response_error,
volumetric_error, displacement_error, stress_error, stress_error_element,
reference_stress_within_element, n_clusters, wall_time_s, ...),
fig8b_localisation.png (and, with --case localise,
fig8b_localisation_fe.png), fig10_clustered_paths.png, fig11_mechanical_response.png, fig12_material_response.png,
fig13a_path_distances.png, fig13b_global_distance.png, and iterations/NNN/ (data sets, DD
results, ParaView files). An interrupted run resumes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import ddfenics  # noqa: F401  (loads MPI before dolfinx)
import numpy as np
from mpi4py import MPI

from ddfenics.method.accelerated import SHIFT
from ddfenics.method.admissible import Admissibility
from ddfenics.method.convex import history_interpolation
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.data.loading_path import LoadingPath
from ddfenics.materials import DruckerPrager, MaterialModel, ModelOracle
from ddfenics.materials.driver import isotropic_stress
from ddfenics.fem.strain import STRAINS
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.ideal_data import strain_path_data
from ddfenics.method.metric import Metric
from ddfenics.solve.reference import ErrorHistory
from ddfenics.solve.run import prepare_output
from ddfenics.output.runfolder import options_of, run_cli
from ddfenics.sampling.clustering import Clustering
from ddfenics.sampling.consistency import add_consistency_option, consistency_check
from ddfenics.sampling.experiments import add_control_options, control_mask, control_rules
from ddfenics.sampling.efficiency import Efficiency, points_needed
from ddfenics.sampling.orchestrator import AdaptiveSampling, RegionSampling, SamplingOptions
from ddfenics.sampling.random_paths import mixed_control_paths, random_strain_paths
from ddfenics.cases.triaxial import (ADDED_OPTIONS, TriaxialCase, add_solver_options, dataset_from_responses,
                                     monotonic_path)
from ddfenics.output import plotting
from ddfenics.data.notation import deviatoric_strain
from ddfenics.output.results import DDResults
from ddfenics.cases.triaxial_loading import localisation_ratio, macroscopic_response
from meshes import COARSE, PAPER, BandSpec, create_cylinder

P0, H, EPS_A = 100.0, 2.3, 0.15
SIG0 = isotropic_stress(P0)
BAND_MATERIALS = {"outside": DruckerPrager(friction_angle=35.0), "inside": DruckerPrager(friction_angle=30.0)}
MATERIALS = {"band": BAND_MATERIALS, "homogeneous": BAND_MATERIALS,
             "localise": {"outside": DruckerPrager(friction_angle=35.0),
                          "inside": DruckerPrager(friction_angle=26.0, cohesion=20.0, hardening=100.0,
                                                  residual_cohesion=0.0, softening_strain=0.15)}}
#: per case, the strain-controlled components of each region's experiments (the others are
#: stress controlled, §4.2.5): eps_zz outside and in the hardening band; eps_zz and eps_yy in the
#: softening band, whose shear in the x-z plane is a plane-strain deformation
CONTROL = {"band": {"outside": "zz", "inside": "zz"}, "homogeneous": {"outside": "zz", "inside": "zz"},
           "localise": {"outside": "zz", "inside": "zz,yy"}}
#: the stress error of the data-efficiency comparison: on element averages, the resolution at which the
#: loop samples (coverage, clustering and experiments are per element; docs/history.md, "Element and
#: point errors")
ERROR_KEY = "stress_error_element"
SIZES = {"quick": dict(mesh=COARSE, n_steps=10, iterations=6, data_increments=30),
         "full": dict(mesh=PAPER, n_steps=15, iterations=7, data_increments=30)}


def plane_strain_path(n: int, total: float) -> LoadingPath:
    """``n`` equal increments of eps_zz to ``total`` with eps_yy held at zero and the other
    stresses at their consolidated values: drained plane-strain (biaxial) compression."""
    inc = np.zeros((n, 6))
    inc[:, 2] = total / n
    return LoadingPath(inc, control_mask(["zz", "yy"]))


def initial_data(oracle: ModelOracle, n: int, *, plane_strain: bool = False) -> MaterialDataSet:
    """Loading histories from the consolidated state, ``n`` increments each: drained triaxial
    compression to 5 % only (a third of the test) and simple shear (eps_xz) to 15 % (tensor
    component), so the data do not contain the answer beyond eps_a = 5 %; with
    ``plane_strain`` also drained plane-strain compression (eps_yy = 0) to 15 %, the
    kinematics of a band in the x-z plane (see the localise case)."""
    paths = [monotonic_path("zz", n, -EPS_A / 3), monotonic_path("xz", n, np.sqrt(2) * EPS_A)]
    labels = ["triaxial history", "simple-shear history"]
    if plane_strain:
        paths.append(plane_strain_path(n, -EPS_A))
        labels.append("plane-strain history")
    return dataset_from_responses([oracle.run(p) for p in paths], labels)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="coarse mesh, 10 steps, 6 iterations (default)")
    size.add_argument("--full", action="store_true", help="paper-size mesh, 15 steps, 7 iterations")
    ap.add_argument("--case", choices=["band", "homogeneous", "localise"], default="band")
    ap.add_argument("--out", type=Path, default=Path("out/inelastic_cylinder"))
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--fresh", action="store_true", help="delete --out first instead of resuming")
    ap.add_argument("--update", choices=["plain", "accelerated"], default="accelerated",
                    help="DD update; docs/history.md compares the two on history-dependent problems (the plain "
                         "update stops at fixed points away from the solution)")
    ap.add_argument("--interpolation", type=int, default=8, metavar="K",
                    help="interpolated admissible states from K data points (0: the nearest admissible "
                         "data point); docs/history.md: with --update accelerated the error falls with N")
    ap.add_argument("--shift", type=float, default=None, metavar="A",
                    help="shift factor of the accelerated update (ddfenics.method.accelerated; default: the solver's "
                         "2 for history data, and 1/2 for the softening --case localise, point 6)")
    add_solver_options(ap)
    ap.add_argument("--admissibility", choices=["balance", "second_law"], default="balance",
                    help="admissible set of eq. (17): the energy balance, or its second-law relaxation (Fig. 2)")
    add_control_options(ap, outside=None, inside=None)
    ap.add_argument("--strain", choices=list(STRAINS), default="standard",
                    help="strain operator of DD and FE: b-bar frees the linear hexahedra of volumetric locking")
    ap.add_argument("--strain-paths", type=int, default=None, metavar="K",
                    help="from iteration K on, also drive every representative along its DD strain path under "
                         "strain control")
    ap.add_argument("--radius-factor", type=float, default=0.1, help="DBSCAN r / mean path distance (§4.2.4)")
    ap.add_argument("--min-samples-fraction", type=float, default=0.1, help="DBSCAN s_min / n_p (§4.2.4)")
    ap.add_argument("--noise", choices=["ignore", "sample"], default="sample",
                    help="DBSCAN noise policy (default 'sample': with the paper's DBSCAN parameters the "
                         "clusters of this coarse problem empty after the first expansion; the most poorly "
                         "covered noise paths keep the loop going)")
    ap.add_argument("--max-noise-samples", type=int, default=10)
    ap.add_argument("--baselines", action="store_true",
                    help="band cases: after the loop, random-path data sets of growing size until they reach "
                         "the adaptive run's final stress error (data efficiency, error_vs_size.png)")
    ap.add_argument("--baseline-paths", choices=["mixed", "strain"], default="mixed",
                    help="random paths of --baselines: under the loop's control to Latin-hypercube end points "
                         "(mixed), or strain paths to uniform final strains (strain)")
    ap.add_argument("--baseline-beyond", type=int, default=2, metavar="K",
                    help="baseline sizes run after the one that reaches the adaptive error (the curve beyond it)")
    ap.add_argument("--max-baseline-size", type=int, default=40000, help="largest random-path data set")
    add_consistency_option(ap, 4)
    args = ap.parse_args(argv)
    for region, components in CONTROL[args.case].items():   # the case's control where none was given
        if getattr(args, f"control_{region}") is None:
            setattr(args, f"control_{region}", components)
    return args


@dataclass
class Reference:
    """What the DD solution is compared with: the mechanical response ``curves`` (stress ratio
    and volumetric strain per step), the writers/evaluation hooks of the loop, and what the
    summary records of it."""

    curves: dict[str, np.ndarray]
    writers: Callable | None = None
    finish: Callable | None = None
    extra: Callable | None = None
    summary: dict = field(default_factory=dict)
    fe_strain: list[np.ndarray] | None = None   # gathered FE strains per step (localise)
    strain_box: tuple[np.ndarray, np.ndarray] | None = None   # the FE strains' range (all points, steps)
    stress_box: tuple[np.ndarray, np.ndarray] | None = None   # the FE stresses' range, minus SIG0


def fe_reference(case: TriaxialCase, pb0, materials: dict, localise: bool, comm, log) -> Reference:
    """Direct FE with the regions' models (band, localise); the softening band may need
    halved load steps. With ``localise`` also the band/outside deviatoric strain ratio."""
    names = case.region_names
    fe = ConstitutiveFE.from_problem(pb0, [materials[nm] for nm in names], initial_stress=SIG0, max_halvings=8)
    eps0 = fe.strain.copy()
    fields, strains, stresses, halvings = [], [], [], []
    t_fe = time.perf_counter()
    for t in case.times:
        halvings.append(fe.solve(t).halvings)
        fields.append((fe.u.x.array.copy(), fe.stress.copy()))
        strains.append(fe.strain - eps0)
        stresses.append(fe.stress.copy())
    kinds = ", ".join(sorted({type(materials[nm]).__name__ for nm in names}))
    log(f"reference: direct FE with the model(s) {kinds}, {case.n_steps} steps in "
        f"{time.perf_counter() - t_fe:.1f} s, {sum(halvings)} halving(s)")
    pts = pb0.points
    curves = macroscopic_response(np.array(strains), np.array(stresses), pts.weights, pts.coordinates[:, 2], H,
                                  comm=comm)
    ref = Reference(curves, writers=lambda pb, k, d: [ErrorHistory(pb, fields.__getitem__)],
                    summary={"fe_halvings": halvings}, strain_box=value_range(strains, comm),
                    stress_box=value_range([s - SIG0 for s in stresses], comm))
    fe_ratio = None
    if localise:   # band/outside strain ratio of the FE solution, over all ranks' points
        ref.fe_strain = [pts.gather_points(e) for e in strains]
        fe_ratio = localisation_ratio(np.array(strains), pts.weights, pts.region == names.index("inside"),
                                      comm=comm).tolist()
        log("reference: band/outside deviatoric strain ratio per step " + " ".join(f"{r:.2f}" for r in fe_ratio))
        ref.summary["localisation_ratio_fe_per_step"] = fe_ratio

    def finish(extra, out_dir):
        if comm.rank == 0:
            (out_dir / "errors.json").write_text(json.dumps(extra[0].summary()))

    def extra(k, results):
        path = Path(results.path).parent / "errors.json"   # written by rank 0 in finish
        out = comm.bcast(json.loads(path.read_text()) if comm.rank == 0 else None)
        if localise:
            out |= {"localisation_ratio_fe": fe_ratio[-1]} | case.localisation(results)
        return out

    ref.finish, ref.extra = finish, extra
    return ref


def value_range(values: list[np.ndarray], comm) -> tuple[np.ndarray, np.ndarray]:
    """Componentwise minimum and maximum of point values (strains, stresses) of every step and
    point of all ranks (collective)."""
    everywhere = np.concatenate(values)
    lo, hi = everywhere.min(axis=0), everywhere.max(axis=0)
    comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
    comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
    return lo, hi


def oracle_reference(case: TriaxialCase, oracle: ModelOracle) -> Reference:
    """The homogeneous case: the oracle's own drained triaxial response."""
    r = oracle.run(monotonic_path("zz", case.n_steps, -EPS_A))
    return Reference({"stress_ratio": r.stress[1:, 2] / r.stress[1:, 0], "volumetric_strain": r.strain[1:, :3].sum(axis=1)})


def random_path_baseline(case: TriaxialCase, materials: dict, ref: Reference, out: Path, increments: int,
                         log, sampling: dict[str, RegionSampling], kind: str) -> Callable[[int], dict]:
    """``run(n)``: the DD solution with n random-path data points (n / regions per region, paths
    of ``increments`` increments from the consolidated state; :mod:`ddfenics.sampling.random_paths`),
    its errors against the direct FE solution. ``kind`` "mixed": under each region's control of
    the loop's experiments (``sampling``), to end points of a Latin hypercube over the box of the
    FE solution's changes of the controlled quantities, run by the region's oracle; "strain":
    strain paths to final strains uniform in the box of the FE strains. Runs are kept in
    out/random_paths/<kind>-N<n>/."""
    simulate = case.simulation(log, "inelastic_cylinder", ref.writers, ref.finish)
    evaluate = case.evaluation(ref.curves, ref.extra)

    def region_data(r: int, nm: str, per_region: int) -> tuple[MaterialDataSet, int]:
        n_paths = max(1, per_region // (increments + 1))
        if kind == "strain":
            paths = random_strain_paths(n_paths, increments, *ref.strain_box, seed=r)
            return strain_path_data(materials[nm], paths, SIG0, per_region, seed=r), 0
        mask = sampling[nm].mask(0, 0)
        lo, hi = (np.where(mask, s, e) for s, e in zip(ref.stress_box, ref.strain_box))
        oracle = sampling[nm].oracle
        outcomes = oracle.run_many(mixed_control_paths(n_paths, increments, lo, hi, mask, seed=r, metadata={"region": nm}))
        responses = [o for o in outcomes if not isinstance(o, BaseException)]
        return dataset_from_responses(responses, [oracle.name] * len(responses)), len(outcomes) - len(responses)

    def run(n: int) -> dict:
        d = out / "random_paths" / f"{kind}-N{n}"
        if (d / "record.json").exists():
            return json.loads((d / "record.json").read_text())
        d.mkdir(parents=True, exist_ok=True)
        per_region = n // len(case.region_names)
        made = {nm: region_data(r, nm, per_region) for r, nm in enumerate(case.region_names)}
        sets = {nm: ds for nm, (ds, _) in made.items()}
        rec = evaluate(0, DDResults(simulate(sets, 0, d)), sets)
        keep = ("stress_error", "stress_error_element", "displacement_error", "response_error", "volumetric_error")
        out_rec = ({"database_size": sum(len(s) for s in sets.values()), "failed_paths": sum(f for _, f in made.values())}
                   | {k: rec[k] for k in keep})
        if case.mesh.comm.rank == 0:
            (d / "record.json").write_text(json.dumps(out_rec))
        return out_rec
    return run


def report(args, case: TriaxialCase, loop: AdaptiveSampling, records: list[dict], ref: Reference, materials: dict,
           log, seconds: float, efficiency: Efficiency | None = None) -> None:
    """summary.json, the figures of §4.2 (and Fig. 8b of the FE solution), the closing line."""
    names = case.region_names
    reference = {"case": args.case, "stress_ratio": ref.curves["stress_ratio"].tolist(),
                 "volumetric_strain": ref.curves["volumetric_strain"].tolist(),
                 "axial_strain": (EPS_A * case.times).tolist()} | ref.summary
    loop.write_summary(records, reference=reference, materials={n: m.parameters for n, m in materials.items() if n in names},
                       data_efficiency=None if efficiency is None else efficiency.as_dict())
    case.figures(args.out, loop, records, ref.curves)
    if efficiency is not None:   # the §4.1 figure for history data: error against data-set size
        series = {f"{label}, {where}": (np.array([r["database_size"] for r in runs]), np.array([r[key] for r in runs]))
                  for label, runs in (("adaptive (path sampling)", records), ("random paths", efficiency.runs))
                  for where, key in (("elements", ERROR_KEY), ("Gauss points", "stress_error"))}
        plotting.plot_error_vs_size(series, args.out / "error_vs_size.png", "stress error against direct FE")
        needed = (f"{efficiency.points_needed} ({efficiency.ratio:.1f}x)" if efficiency.points_needed
                  else f"more than {efficiency.max_size} (> {efficiency.ratio_lower_bound:.1f}x)")
        log(f"data efficiency: random paths need {needed} points for the adaptive stress error "
            f"{efficiency.target_error:.3e} reached with {efficiency.adaptive_size}")
    last = records[-1]
    if ref.fe_strain is not None:   # Fig. 8b of the FE solution, on the cells of the DD results
        res = DDResults(loop.iteration_dir(last["iteration"]) / "results.h5")
        plotting.plot_localisation(res.cell_average(res.x), deviatoric_strain(res.cell_average(ref.fe_strain[-1])),
                                   args.out / "fig8b_localisation_fe.png",
                                   f"deviatoric strain, direct FE, eps_a = {EPS_A:.0%}")
        log(f"localisation: band/outside deviatoric strain ratio FE {last['localisation_ratio_fe']:.2f}, DD "
            + " ".join(f"{r['localisation_ratio_dd']:.2f}" for r in records) + " (per iteration)")
    log(f"inelastic cylinder ({args.case}): {len(records)} iterations in {seconds:.1f} s; "
        f"response error {records[0]['response_error']:.3e} -> {last['response_error']:.3e}, volumetric "
        f"{records[0]['volumetric_error']:.3e} -> {last['volumetric_error']:.3e}, global distance "
        f"{records[0]['global_distance']:.3e} -> {last['global_distance']:.3e}")


def main(argv: Sequence[str] | None = None, materials: Mapping[str, MaterialModel] | None = None) -> None:
    """The workflow; ``argv`` its command-line options (default: the script's), ``materials``
    the lower-scale model of each region ("outside", and "inside" for the band cases; default
    the case's Drucker-Prager models): any model of the driver's protocol
    (:class:`ddfenics.materials.driver.MaterialModel`, e.g. ``J2Plasticity``) is the oracle
    of its region (:class:`ddfenics.materials.oracle.ModelOracle`) and the FE reference's
    material; the metric is the outside model's elastic stiffness. ::

        import ddfenics  # first
        from ddfenics.materials import J2Plasticity
        from workflows.inelastic_cylinder import main
        main(["--quick", "--out", "out/j2"], {"outside": J2Plasticity(...), "inside": J2Plasticity(...)})
    """
    # configure (§4.2.1): the cylinder, its materials, the initial data and the reference
    args = parse_args(argv)
    consistency = consistency_check(args)   # the options checked before any work
    cfg = SIZES["full" if args.full else "quick"]
    comm = MPI.COMM_WORLD
    band = args.case in ("band", "localise")
    names = ["outside", "inside"] if band else ["outside"]
    materials = dict(MATERIALS[args.case] if materials is None else materials)
    missing = [nm for nm in names if nm not in materials]
    if missing:
        raise SystemExit(f"error: the {args.case} case needs a model for the region(s) {missing}, got {sorted(materials)}")
    log = prepare_output(args.out, args.fresh, comm)
    mesh, cell_tags, facet_tags = create_cylinder(comm, h_xy=cfg["mesh"].h_xy, h_z=cfg["mesh"].h_z,
                                                  band=BandSpec() if band else None)
    local_convex = history_interpolation(args.interpolation)
    shift = args.shift
    if shift is None and args.update == "accelerated" and args.case == "localise":
        shift = SHIFT   # softening data: a large shift destabilises their modes (ddfenics.method.accelerated, point 6)
    case = TriaxialCase(mesh, cell_tags, facet_tags, names, Metric(materials["outside"].elastic_stiffness(6)),
                        P0, EPS_A, H, cfg["n_steps"], Admissibility(args.admissibility), update=args.update,
                        shift=shift, local_convex=local_convex, moved_fraction=args.moved_fraction,
                        strain=args.strain)
    oracles = {n: ModelOracle(materials[n], initial_stress=SIG0, substeps=4) for n in names}
    initial = {nm: initial_data(oracles[nm], cfg["data_increments"], plane_strain=args.case == "localise")
               for nm in names}
    pb0 = case.problem(initial)
    ref = (fe_reference(case, pb0, materials, args.case == "localise", comm, log) if band
           else oracle_reference(case, oracles["outside"]))

    # call: the adaptive path-sampling loop (§4.2.3-4.2.6)
    sampling = {nm: RegionSampling(oracles[nm], case.metric, rule) for nm, rule in control_rules(args, names).items()}
    clustering = Clustering(args.radius_factor, args.min_samples_fraction, noise=args.noise,
                            max_noise_samples=args.max_noise_samples)
    options = SamplingOptions(mode="path", max_iterations=args.iterations or cfg["iterations"], clustering=clustering,
                              strain_paths=args.strain_paths, consistency_tol=args.consistency_tol)
    loop = AdaptiveSampling(args.out, case.simulation(log, "inelastic_cylinder", ref.writers, ref.finish), sampling,
                            initial, options, case.evaluation(ref.curves, ref.extra), log,
                            run_options=options_of(args, ("out", "fresh", "consistency_sample", "consistency_tol"), added=ADDED_OPTIONS),
                            comm=comm, consistency=consistency)
    t0 = time.perf_counter()
    records = loop.run()
    efficiency = None
    if args.baselines and band:   # the data efficiency against random-path sampling (§4.1)
        last = records[-1]
        efficiency = points_needed(last[ERROR_KEY], last["database_size"],
                                   random_path_baseline(case, materials, ref, args.out, cfg["data_increments"], log,
                                                        sampling, args.baseline_paths),
                                   error_key=ERROR_KEY, max_size=args.max_baseline_size,
                                   beyond=args.baseline_beyond, log=log)

    # plot and report (Figs. 8b, 10-14)
    if comm.rank == 0:
        report(args, case, loop, records, ref, materials, log, time.perf_counter() - t0, efficiency)


if __name__ == "__main__":
    run_cli(main)
