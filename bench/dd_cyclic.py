"""History-dependent DD under unloading, reloading and load reversal, against Newton FE.

The cyclic benchmark of the project (paper §2.2: history variables exist to tell loading,
unloading and reloading apart). Every case is a boundary value problem with a weaker region,
a constitutive model per region and a displacement programme; its reference is the Newton FE
solution with the same models (:class:`ddfenics.materials.fe.ConstitutiveFE`). The data are
ideal: the models' responses along the Gauss points' own FE strain paths, through every converged
Newton sub-step (a step the FE solution halves is two increments of the paths)
(:func:`ddfenics.materials.ideal_data.strain_path_data`), thinned to a fraction of the paths
(``--fractions 0.1,0.3,1``) or completed with perturbed copies (``4``: the paths of every
point and three perturbed copies of each). As the data grow to hold every point's own path,
the DD solution must tend to the FE one at every step, past the old peak and in reverse
loading included.

Geometries (``--geometries``):

* ``band``: the §4.2 cylinder with the 48° band, non-associated Drucker-Prager (friction angle
  35° outside, 30° in the band), consolidated at 100 kPa; the top platen moves axially.
* ``block``: a box with a weaker inclusion, J2 plasticity with linear isotropic and kinematic
  hardening (:class:`ddfenics.materials.j2.J2Plasticity`, yield stress 250 outside and 150
  inside); the bottom is clamped and the top is sheared (simple shear).

Programmes (``--programmes``), each of 18 load steps, as fractions of the geometry's peak:

* ``unload-reload``: to the peak in 6 steps, unload to a fraction of it in 3 (elastic in the
  FE solution), reload to the peak in 3 and on to 1.3 times the peak in 6;
* ``reversal``: to the peak in 6 steps, reverse in 8 to the opposite sign (minus the
  geometry's reversal fraction of the peak), and back towards zero in 4.

JSON per run (``--json``): ``geometry``, ``programme``, ``fraction``, ``N``, ``configuration``,
``stress_error`` (per step, relative L2 at the Gauss points against FE),
``displacement_error_final``, ``iterations`` and ``converged`` (per step),
``d_decrease_count`` (point-steps where the DD material state's dissipation D falls by more
than 1e-12 of the largest D), ``spurious_dissipation`` (the change of the total D over the
steps where FE dissipates nothing, relative to FE's total D then; the totals per step are
``dissipation_dd`` and ``dissipation_fe``), ``ratio_dd_over_fe`` (DD
wall time, problem set-up included, over the Newton FE run just before it), the force on the
loaded boundary per step (DD and FE) and the warnings.

    OMP_NUM_THREADS=1 .venv/bin/python bench/dd_cyclic.py [--json] [--quick]
        [--geometries band,block] [--programmes unload-reload,reversal]
        [--fractions 0.1,0.3,1,4] [--configurations defaults] [--mesh paper]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import ddfenics as dd  # noqa: I001  (MPI before dolfinx)
import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ddfenics.method.convex import history_interpolation
from ddfenics.jit import compile_kernels
from ddfenics.materials import DruckerPrager, isotropic_stress
from ddfenics.materials.fe import ConstitutiveFE, NewtonConvergenceError
from ddfenics.materials.ideal_data import global_strain_paths, strain_path_data
from ddfenics.cases.triaxial_loading import rigid_body_pins
from meshes import BandSpec, create_box, create_cylinder
from meshes.tags import BAND, BOTTOM, LATERAL, OUTSIDE, TOP

N_STEPS = 18
#: relative D decrease counted by d_decrease_count (of the largest D of the run)
D_DECREASE = 1e-12
#: a step where FE's total dissipation grows by at most this fraction of it is elastic
ELASTIC_STEP = 1e-9


def programme(kind: str, peak: float, unload_to: float, reverse_to: float) -> np.ndarray:
    """The prescribed displacement at steps 1..18 (module docstring)."""
    up = np.linspace(0.0, peak, 7)[1:]
    if kind == "unload-reload":
        down = np.linspace(peak, unload_to * peak, 4)[1:]
        back = np.linspace(unload_to * peak, peak, 4)[1:]
        on = np.linspace(peak, 1.3 * peak, 7)[1:]
        return np.concatenate([up, down, back, on])
    if kind == "reversal":
        rev = np.linspace(peak, -reverse_to * peak, 9)[1:]
        back = np.linspace(-reverse_to * peak, -0.5 * reverse_to * peak, 5)[1:]
        return np.concatenate([up, rev, back])
    raise ValueError(f"unknown programme {kind!r}; choose one of {PROGRAMMES}")


PROGRAMMES = ("unload-reload", "reversal")


@dataclass
class Setup:
    """One geometry: mesh, regions and their models, boundary conditions and the programme's
    scale. ``conditions(displacement)`` gives (dirichlet, loads) for a displacement callable
    of t; ``load_condition`` is the index of the Dirichlet condition whose reaction is the
    force reported; ``force_component`` its component."""

    name: str
    mesh: object
    cell_tags: object
    facet_tags: object
    region_names: list[str]
    region_tags: list[int]
    models: list
    initial_stress: np.ndarray | None
    metric: dd.Metric
    peak: float
    unload_to: float
    reverse_to: float
    conditions: Callable[[Callable[[float], float]], tuple[list, list]]
    load_condition: int


def band_cylinder(quick: bool, mesh: str) -> Setup:
    """The §4.2 band cylinder (module docstring); the peak is an axial strain of 2 %, unloaded
    to 80 % (the elastic range of the sand is about 0.5 % of axial strain), reversed to an
    axial extension of 0.2 % (at 1 % the FE Newton iteration fails: the sand has no strength
    left in extension)."""
    sizes = {"coarse": (0.3, 0.28), "paper": (0.15, 0.14), "refined-2x": (0.075, 0.07)}
    h_xy, h_z = sizes["coarse" if quick else mesh]
    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=h_xy, h_z=h_z, band=BandSpec())
    p0, height = 100.0, 2.3
    models = [DruckerPrager(friction_angle=35.0), DruckerPrager(friction_angle=30.0)]

    def conditions(strain: Callable[[float], float]):
        return ([dd.Dirichlet(BOTTOM, 0.0, component=2),
                 dd.Dirichlet(TOP, lambda t: -height * strain(t), component=2), *rigid_body_pins()],
                [dd.Pressure(LATERAL, p0)])

    return Setup("band", msh, ct, ft, ["outside", "inside"], [OUTSIDE, BAND], models, isotropic_stress(p0),
                 dd.Metric(models[0].elastic_stiffness(6)), 0.02, 0.8, 0.1, conditions, 1)


def block(quick: bool, mesh: str) -> Setup:
    """A unit block with a weaker inclusion (|x|, |y| < 0.25, 0.25 < z < 0.75), J2 plasticity
    (E = 200e3, nu = 0.3, yield stress 250 outside, 150 inside, isotropic hardening 2e3,
    kinematic 8e3); bottom clamped, the top sheared in x with u_y = u_z = 0. The peak shear
    displacement is 3e-3 (shear strain 0.3 %, about 2.6 times the inclusion's yield strain),
    unloaded to 40 %."""
    from ddfenics.materials.j2 import J2Plasticity

    n = {"coarse": 4, "paper": 8, "refined-2x": 16}["coarse" if quick else mesh]
    msh, _, ft = create_box(MPI.COMM_WORLD, lx=1.0, ly=1.0, lz=1.0, nx=n, ny=n, nz=n)
    ct = dd.tag_cells(msh, {2: lambda x: (np.abs(x[0]) < 0.25) & (np.abs(x[1]) < 0.25) & (np.abs(x[2] - 0.5) < 0.25)},
                      default=1)
    models = [J2Plasticity(E=200e3, nu=0.3, yield_stress=250.0, isotropic_hardening=2e3, kinematic_hardening=8e3),
              J2Plasticity(E=200e3, nu=0.3, yield_stress=150.0, isotropic_hardening=2e3, kinematic_hardening=8e3)]

    def conditions(shear: Callable[[float], float]):
        return ([dd.Dirichlet(BOTTOM, 0.0), dd.Dirichlet(TOP, shear, component=0),
                 dd.Dirichlet(TOP, 0.0, component=1), dd.Dirichlet(TOP, 0.0, component=2)], [])

    return Setup("block", msh, ct, ft, ["outside", "inside"], [1, 2], models, None,
                 dd.Metric(models[0].elastic_stiffness(6)), 3e-3, 0.4, 1.0, conditions, 1)


GEOMETRIES = {"band": band_cylinder, "block": block}


def configured(name: str) -> tuple[dict, dict]:
    """(DDProblem keywords, DDSolver keywords) of a named configuration: ``defaults`` is what
    ``dd.DDProblem(..., history=dd.Admissibility())`` and ``dd.DDSolver(problem)`` give (the
    nearest admissible data point, the accelerated update); ``nearest-plain``: nearest
    admissible data points, plain update; ``interpolated``: interpolated admissible states of
    8 points with the accelerated update (bench/dd_vs_fe.py's)."""
    if name == "defaults":
        return {}, {}
    if name == "nearest-plain":
        return {"local_convex": None}, {"update": "plain"}
    if name == "interpolated":
        return {"local_convex": history_interpolation(8)}, {"update": "accelerated"}
    raise ValueError(f"unknown configuration {name!r}; choose one of {CONFIGURATIONS}")


CONFIGURATIONS = ("defaults", "nearest-plain", "interpolated")


def run_case(setup: Setup, kind: str, fractions: Sequence[float], configurations: Sequence[str],
             max_iterations: int | None) -> list[dict]:
    prog = programme(kind, setup.peak, setup.unload_to, setup.reverse_to)
    steps = np.arange(N_STEPS + 1, dtype=float)

    def value(t: float) -> float:
        return float(np.interp(t, steps, np.concatenate([[0.0], prog])))

    dirichlet, loads = setup.conditions(value)
    V = fem.functionspace(setup.mesh, ("Lagrange", 1, (3,)))
    times = steps[1:]

    def problem(sets, **kw) -> dd.DDProblem:
        regions = [dd.Region(ds, setup.metric, tag=t, name=n)
                   for ds, t, n in zip(sets, setup.region_tags, setup.region_names)]
        return dd.DDProblem(V, regions, dirichlet, loads, facet_tags=setup.facet_tags, cell_tags=setup.cell_tags,
                            history=dd.Admissibility(), initial_state=[0] * len(regions), **kw)

    dummy = dd.MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))
    pb0 = problem([dummy] * len(setup.models))
    pts = pb0.points

    def run_fe():
        t0 = time.perf_counter()
        fe = ConstitutiveFE.from_problem(pb0, setup.models, initial_stress=setup.initial_stress, max_halvings=6)
        eps0 = fe.strain.copy()
        out = {"eps": [], "sig": [], "D": [], "force": [], "newton": 0, "path": []}
        for t in times:
            info = fe.solve(t)
            out["newton"] += info.iterations
            out["path"] += [e - eps0 for e in info.strains]   # every converged sub-step
            out["eps"].append(fe.strain - eps0)
            out["sig"].append(fe.stress.copy())
            out["D"].append(fe.dissipation.copy())
            out["force"].append(float(fe.reactions[setup.load_condition]))
        out["u"] = fe.u.x.array.copy()
        return time.perf_counter() - t0, out

    try:
        t_fe, ref = run_fe()
    except NewtonConvergenceError as exc:   # no reference: the case is reported, not compared
        print(f"\n{setup.name} / {kind}: no FE reference ({exc})", flush=True)
        return [{"geometry": setup.name, "programme": kind, "error": f"FE reference failed: {exc}"}]
    D_fe = np.array([pts.integral(D) for D in ref["D"]])
    elastic = np.diff(np.concatenate([[0.0], D_fe])) <= ELASTIC_STEP * np.maximum(D_fe, 1e-300)
    # the points' strain paths through every converged FE sub-step (a halved step is two
    # increments of the paths, as the model integrated it), all ranks' points, global order
    paths, region = global_strain_paths(pts, ref["path"])
    n_points = [int((region == r).sum()) for r in range(len(setup.models))]
    print(f"\n{setup.name} / {kind}: {pts.n_global} points, Newton FE {t_fe:.2f} s ({ref['newton']} iterations); "
          f"FE elastic at steps {[k + 1 for k in np.flatnonzero(elastic)]}", flush=True)
    rows = []
    for frac in fractions:
        sets = [strain_path_data(setup.models[r], paths[region == r], setup.initial_stress
                                 if setup.initial_stress is not None else np.zeros(6),
                                 max(1, int(round(frac * n_points[r]))) * (paths.shape[1] + 1), seed=r)
                for r in range(len(setup.models))]
        for conf in configurations:
            pkw, skw = configured(conf)
            if max_iterations is not None:
                skw = skw | {"max_iterations": max_iterations}
            t_pair, _ = run_fe()
            t0 = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                pb = problem(sets, **pkw)
                solver = dd.DDSolver(pb, **skw)
                per = {"stress_error": [], "iterations": [], "converged": [], "force": [], "D": []}
                for j, t in enumerate(times):
                    info = solver.solve_step(t)
                    per["stress_error"].append(dd.relative_l2_point_error(pb, solver.sig, ref["sig"][j]))
                    per["iterations"].append(info.iterations)
                    per["converged"].append(info.converged)
                    per["force"].append(info.reactions[setup.load_condition])
                    per["D"].append(pb.projection.energies(solver.state)[1])
                    print(f"    {conf} N-fraction {frac:g} step {j + 1}: {info.iterations} it"
                          f"{'' if info.converged else ' (NOT converged)'}, stress error {per['stress_error'][-1]:.2e}"
                          f", force {per['force'][-1]:.4g} (FE {ref['force'][j]:.4g})", file=sys.stderr, flush=True)
            t_dd = time.perf_counter() - t0
            D = np.array(per.pop("D"))
            D_prev = np.concatenate([pb.projection.energies(_initial(pb))[1][None], D[:-1]])
            scale = max(float(pts.comm.allreduce(np.abs(D).max(initial=0.0), op=MPI.MAX)), 1e-300)
            decreases = int(pts.comm.allreduce(int(np.count_nonzero(D - D_prev < -D_DECREASE * scale))))
            D_dd = np.array([pts.integral(x) for x in D])
            dD_dd = np.diff(np.concatenate([[pts.integral(D_prev[0])], D_dd]))
            spurious = float(sum(abs(dD_dd[k]) / D_fe[k] for k in np.flatnonzero(elastic) if D_fe[k] > 0))
            u_ref = fem.Function(V)
            u_ref.x.array[:] = ref["u"]
            row = {"geometry": setup.name, "programme": kind, "fraction": frac, "N": sum(len(s) for s in sets),
                   "configuration": conf, "stress_error": per["stress_error"],
                   "displacement_error_final": dd.relative_l2_displacement_error(pb.constraint.u, u_ref),
                   "iterations": per["iterations"], "converged": per["converged"], "d_decrease_count": decreases,
                   "spurious_dissipation": spurious, "ratio_dd_over_fe": t_dd / t_pair, "dd_time_s": t_dd,
                   "fe_time_s": t_pair, "force_dd": per["force"], "force_fe": ref["force"],
                   "dissipation_dd": D_dd.tolist(), "dissipation_fe": D_fe.tolist(),
                   "warnings": sorted({str(w.message)[:160] for w in caught})}
            rows.append(row)
            print(f"  {conf:>12s} fraction {frac:g} (N = {row['N']}): stress error at the peak "
                  f"{per['stress_error'][5]:.2e}, max {max(per['stress_error']):.2e}, final "
                  f"{per['stress_error'][-1]:.2e}; {sum(per['iterations'])} iterations "
                  f"({per['converged'].count(False)} steps not converged); D decreases {decreases}, spurious "
                  f"dissipation {spurious:.2e}; DD/FE {row['ratio_dd_over_fe']:.2f}", flush=True)
    return rows


def _initial(pb: dd.DDProblem):
    """The initial material states of a history problem (before its first step)."""
    return pb.projection.from_index(np.zeros(pb.points.M, dtype=np.int64))


def main() -> None:
    if MPI.COMM_WORLD.rank != 0:   # rank 0 reports; the others compute
        sys.stdout = sys.stderr = open(os.devnull, "w")
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true", help="coarse meshes, fractions 0.3 and 1, unload-reload only")
    ap.add_argument("--geometries", default=",".join(GEOMETRIES))
    ap.add_argument("--programmes", default=",".join(PROGRAMMES))
    ap.add_argument("--fractions", default="0.1,0.3,1,4",
                    help="data: fractions of the points' own paths (4: all and three perturbed copies of each)")
    ap.add_argument("--configurations", default="defaults", help=f"comma-separated, of {CONFIGURATIONS}")
    ap.add_argument("--mesh", default="paper", choices=("coarse", "paper", "refined-2x"))
    ap.add_argument("--max-iterations", type=int, default=None)
    args = ap.parse_args()
    geometries = args.geometries.split(",")
    programmes = ["unload-reload"] if args.quick else args.programmes.split(",")
    fractions = [0.3, 1.0] if args.quick else [float(f) for f in args.fractions.split(",")]
    confs = args.configurations.split(",")
    for name, known in (("geometry", GEOMETRIES), ("programme", PROGRAMMES), ("configuration", CONFIGURATIONS)):
        chosen = {"geometry": geometries, "programme": programmes, "configuration": confs}[name]
        bad = sorted(set(chosen) - set(known))
        if bad:
            raise SystemExit(f"unknown {name}(s) {bad}; choose from {sorted(known)}")
    t_jit = compile_kernels()
    rows = []
    for g in geometries:
        setup = GEOMETRIES[g](args.quick, args.mesh)
        for kind in programmes:
            rows += run_case(setup, kind, fractions, confs, args.max_iterations)
    if args.json and MPI.COMM_WORLD.rank == 0:
        print(json.dumps({"benchmark": "dd_cyclic", "kernels_s": t_jit, "results": rows}, indent=1))


if __name__ == "__main__":
    main()
