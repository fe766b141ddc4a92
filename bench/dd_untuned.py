"""History-dependent DD with the library's defaults on problems the cyclic benchmark was not
tuned on: other geometries, cells, dimensions, models and controls (paper §2.2).

Every case: a body with a weaker region, one constitutive model per region, a programme with
unloading and (mostly) reversal into the opposite sign, its Newton FE solution
(:class:`ddfenics.materials.fe.ConstitutiveFE`), ideal data along every Gauss point's FE strain
path (:func:`ddfenics.materials.ideal_data.strain_path_data`, thinned to ``--fractions`` of the
paths), and DD with ``dd.DDProblem(..., history=dd.Admissibility())`` and ``dd.DDSolver(problem)``.
With every path in the data the FE solution is a DD solution of global distance 0.

Cases (``--cases``):

* ``cantilever``: J2 beam 4 x 1 x 1, clamped at x = 0, its tip displaced in y up, down to the
  opposite sign and up again (13 steps); tetrahedra; the 1 x 1 x 1 part at the clamp weaker;
* ``cantilever-force``: the same, the tip loaded by a traction (force control);
* ``bar-hex``, ``bar-tet``: J2 bar 2 x 1 x 1 on rollers, pulled, unloaded to 0.3 of the peak and
  pulled on (9 steps), a weaker ball of the same elasticity: the first steps are homogeneous;
* ``plate-quad``, ``plate-tri``, ``plate-crossed``: J2 plate 2 x 1 in plane strain, pulled,
  reversed into compression and pulled again (13 steps), a weaker disc of the same elasticity;
  quadrilaterals, triangles with one diagonal, crossed diagonals;
* ``plate-tri-soft``: the triangle plate with a softer disc (E 1.5e5 against 2e5);
* ``plate-tri-deep``, ``plate-crossed-deep``: the triangle plates pulled 8 times as far, so
  that the first step goes deep into plasticity from the virgin state (which every path
  shares: a crowded step, ddfenics.solve.solver);
* ``plate-dp-quad``, ``plate-dp-tri``: Drucker-Prager plate 1 x 2 in plane strain consolidated
  at 100 kPa, compressed under a lateral pressure, unloaded and compressed on (9 steps), a
  weaker inclined band.

JSON (``--json``), per case and fraction: ``case``, ``fraction``, ``N``, ``stress_error``
(per step, relative L2 at the Gauss points against FE), ``iterations`` and ``converged`` (per
step), ``d_decrease_count`` (point-steps where D falls by more than 1e-12 of the largest D),
``ratio_dd_over_fe`` (DD wall time, problem set-up included, over the Newton FE time) and the
warnings.

    OMP_NUM_THREADS=1 .venv/bin/python bench/dd_untuned.py [--json] [--cases cantilever,...]
        [--fractions 1,0.3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import ddfenics as dd  # noqa: I001  (MPI before dolfinx)
import numpy as np
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI

from ddfenics.jit import compile_kernels
from ddfenics.materials import DruckerPrager, isotropic_stress
from ddfenics.materials.ideal_data import global_strain_paths, strain_path_data
from ddfenics.materials.j2 import J2Plasticity

#: the tolerance of a fall of D counted as a decrease, relative to the largest D
D_DECREASE = 1e-12


@dataclass
class Case:
    """A boundary value problem with its models, programme and conditions."""

    V: fem.FunctionSpace
    facets: dmesh.MeshTags
    cells: dmesh.MeshTags
    models: list
    times: np.ndarray
    dirichlet: list
    loads: list
    initial_stress: np.ndarray | None = None


def _ramp(times: np.ndarray, programme: np.ndarray, scale: float = 1.0) -> Callable[[float], float]:
    def value(t: float) -> float:
        return scale * float(np.interp(t, np.concatenate([[0.0], times]), np.concatenate([[0.0], programme])))
    return value


def _j2(weak_E: float = 2.0e5) -> list:
    return [J2Plasticity(yield_stress=250.0, isotropic_hardening=3e3, kinematic_hardening=3e3),
            J2Plasticity(E=weak_E, yield_stress=150.0, isotropic_hardening=3e3, kinematic_hardening=3e3)]


def cantilever(force: bool) -> Case:
    comm = MPI.COMM_WORLD
    msh = dmesh.create_box(comm, [np.zeros(3), np.array([4.0, 1.0, 1.0])], [12, 3, 3], dmesh.CellType.tetrahedron)
    facets = dd.tag_facets(msh, {1: lambda x: np.isclose(x[0], 0.0), 2: lambda x: np.isclose(x[0], 4.0)},
                           overlap="first")
    cells = dd.tag_cells(msh, {2: lambda x: x[0] < 1.0}, default=1)
    programme = np.array([0.25, 0.5, 0.75, 1.0, 0.5, 0.0, -0.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.2])
    times = np.arange(1.0, programme.size + 1)
    models = [J2Plasticity(yield_stress=200.0, isotropic_hardening=5e3, kinematic_hardening=1e3),
              J2Plasticity(yield_stress=120.0, isotropic_hardening=5e3, kinematic_hardening=1e3)]
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    if force:
        load = _ramp(times, programme, 25.0)
        return Case(V, facets, cells, models, times, [dd.Dirichlet(1, 0.0)],
                    [dd.Traction(2, lambda t: np.array([0.0, load(t), 0.0]))])
    return Case(V, facets, cells, models, times, [dd.Dirichlet(1, 0.0), dd.Dirichlet(2, _ramp(times, programme, 0.02),
                                                                                   component=1)], [])


def bar(cell: dmesh.CellType) -> Case:
    msh = dmesh.create_box(MPI.COMM_WORLD, [np.zeros(3), np.array([2.0, 1.0, 1.0])], [8, 4, 4], cell)
    facets = dd.tag_facets(msh, {1: lambda x: np.isclose(x[0], 0.0), 2: lambda x: np.isclose(x[0], 2.0),
                           3: lambda x: np.isclose(x[1], 0.0), 4: lambda x: np.isclose(x[2], 0.0)}, overlap="first")
    cells = dd.tag_cells(msh, {2: lambda x: (x[0] - 1.0) ** 2 + (x[1] - 0.5) ** 2 + (x[2] - 0.5) ** 2 < 0.12}, default=1)
    programme = np.array([0.25, 0.5, 0.75, 1.0, 0.6, 0.3, 0.6, 1.0, 1.3])
    times = np.arange(1.0, programme.size + 1)
    dirichlet = [dd.Dirichlet(1, 0.0, component=0), dd.Dirichlet(3, 0.0, component=1), dd.Dirichlet(4, 0.0, component=2),
                 dd.Dirichlet(2, _ramp(times, programme, 6e-3), component=0)]
    return Case(fem.functionspace(msh, ("Lagrange", 1, (3,))), facets, cells, _j2(), times, dirichlet, [])


def plate(cell: dmesh.CellType, diagonal: dmesh.DiagonalType = dmesh.DiagonalType.right, weak_E: float = 2.0e5,
          pull: float = 6e-3) -> Case:
    kw = {"diagonal": diagonal} if cell == dmesh.CellType.triangle else {}
    msh = dmesh.create_rectangle(MPI.COMM_WORLD, [np.zeros(2), np.array([2.0, 1.0])], [20, 10], cell, **kw)
    facets = dd.tag_facets(msh, {1: lambda x: np.isclose(x[0], 0.0), 2: lambda x: np.isclose(x[0], 2.0)},
                           overlap="first")
    cells = dd.tag_cells(msh, {2: lambda x: (x[0] - 1.0) ** 2 + (x[1] - 0.5) ** 2 < 0.09}, default=1)
    programme = np.array([0.25, 0.5, 0.75, 1.0, 0.5, 0.0, -0.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.3])
    times = np.arange(1.0, programme.size + 1)
    dirichlet = [dd.Dirichlet(1, 0.0, component=0),
                 dd.Dirichlet(lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0), 0.0, component=1),
                 dd.Dirichlet(2, _ramp(times, programme, pull), component=0)]
    return Case(fem.functionspace(msh, ("Lagrange", 1, (2,))), facets, cells, _j2(weak_E), times, dirichlet, [])


def plate_dp(cell: dmesh.CellType) -> Case:
    msh = dmesh.create_rectangle(MPI.COMM_WORLD, [np.zeros(2), np.array([1.0, 2.0])], [8, 16], cell)
    facets = dd.tag_facets(msh, {1: lambda x: np.isclose(x[1], 0.0), 2: lambda x: np.isclose(x[1], 2.0),
                           3: lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], 1.0)}, overlap="first")
    cells = dd.tag_cells(msh, {2: lambda x: np.abs(x[1] - 1.0 - 0.8 * (x[0] - 0.5)) < 0.15}, default=1)
    programme = np.array([0.1, 0.2, 0.35, 0.5, 0.4, 0.3, 0.5, 0.7, 1.0])
    times = np.arange(1.0, programme.size + 1)
    dirichlet = [dd.Dirichlet(1, 0.0, component=1),
                 dd.Dirichlet(lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0), 0.0, component=0),
                 dd.Dirichlet(2, _ramp(times, programme, -0.12), component=1)]
    return Case(fem.functionspace(msh, ("Lagrange", 1, (2,))), facets, cells,
                [DruckerPrager(), DruckerPrager(friction_angle=30.0)], times, dirichlet, [dd.Pressure(3, 100.0)],
                isotropic_stress(100.0))


CASES: dict[str, Callable[[], Case]] = {
    "cantilever": lambda: cantilever(False),
    "cantilever-force": lambda: cantilever(True),
    "bar-hex": lambda: bar(dmesh.CellType.hexahedron),
    "bar-tet": lambda: bar(dmesh.CellType.tetrahedron),
    "plate-quad": lambda: plate(dmesh.CellType.quadrilateral),
    "plate-tri": lambda: plate(dmesh.CellType.triangle),
    "plate-crossed": lambda: plate(dmesh.CellType.triangle, dmesh.DiagonalType.crossed),
    "plate-tri-soft": lambda: plate(dmesh.CellType.triangle, weak_E=1.5e5),
    "plate-tri-deep": lambda: plate(dmesh.CellType.triangle, pull=4.8e-2),
    "plate-crossed-deep": lambda: plate(dmesh.CellType.triangle, dmesh.DiagonalType.crossed, pull=4.8e-2),
    "plate-dp-quad": lambda: plate_dp(dmesh.CellType.quadrilateral),
    "plate-dp-tri": lambda: plate_dp(dmesh.CellType.triangle),
}


def run(name: str, fractions: list[float]) -> list[dict]:
    case = CASES[name]()
    t0 = time.perf_counter()
    fe = dd.ConstitutiveFE(case.V, case.models, case.dirichlet, case.loads, facet_tags=case.facets,
                           cell_tags=case.cells, region_tags=[1, 2], initial_stress=case.initial_stress, max_halvings=4)
    eps0 = fe.strain.copy()
    strain, stress = [], []
    for t in case.times:
        fe.solve(t)
        strain.append(fe.strain - eps0)
        stress.append(fe.stress.copy())
    t_fe = time.perf_counter() - t0
    paths, region = global_strain_paths(fe.points, strain)   # all ranks' points, global order
    sig0 = np.zeros(6) if case.initial_stress is None else case.initial_stress
    metric = dd.Metric(case.models[0].elastic_stiffness(fe.points.ncomp))
    print(f"\n{name}: {fe.points.n_global} points, Newton FE {t_fe:.2f} s", flush=True)
    rows = []
    for frac in fractions:
        sets = [strain_path_data(m, paths[region == r], sig0,
                                 max(1, round(frac * int((region == r).sum()))) * (case.times.size + 1), seed=r)
                for r, m in enumerate(case.models)]
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            regions = [dd.Region(ds, metric, tag=tag) for ds, tag in zip(sets, (1, 2))]
            problem = dd.DDProblem(case.V, regions, case.dirichlet, case.loads, facet_tags=case.facets,
                                   cell_tags=case.cells, history=dd.Admissibility(), initial_state=[0, 0])
            solver = dd.DDSolver(problem)
            errors, iterations, converged, D = [], [], [], []
            for t, ref in zip(case.times, stress):
                info = solver.solve_step(t)
                errors.append(dd.relative_l2_point_error(problem, solver.sig, ref))
                iterations.append(info.iterations)
                converged.append(info.converged)
                D.append(problem.projection.energies(solver.state)[1])
        t_dd = time.perf_counter() - t0
        D = np.array(D)
        comm = problem.points.comm
        scale = max(float(comm.allreduce(np.abs(D).max(initial=0.0), op=MPI.MAX)), 1e-300)
        decreases = int(comm.allreduce(int(np.count_nonzero(np.diff(D, axis=0) < -D_DECREASE * scale))))
        row = {"case": name, "fraction": frac, "N": sum(len(s) for s in sets), "stress_error": errors,
               "iterations": iterations, "converged": converged, "d_decrease_count": decreases,
               "ratio_dd_over_fe": t_dd / t_fe, "warnings": sorted({str(w.message)[:160] for w in caught})}
        rows.append(row)
        print(f"  fraction {frac:g} (N = {row['N']}): stress error max {max(errors):.2e}, final {errors[-1]:.2e}; "
              f"{sum(iterations)} iterations ({converged.count(False)} steps not converged); D decreases "
              f"{decreases}; DD/FE {row['ratio_dd_over_fe']:.2f}", flush=True)
    return rows


def main() -> None:
    if MPI.COMM_WORLD.rank != 0:   # rank 0 reports; the others compute
        sys.stdout = sys.stderr = open(os.devnull, "w")
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--fractions", default="1,0.3", help="data: fractions of the points' own paths")
    args = ap.parse_args()
    names = args.cases.split(",")
    bad = sorted(set(names) - set(CASES))
    if bad:
        raise SystemExit(f"unknown case(s) {bad}; choose from {sorted(CASES)}")
    fractions = [float(f) for f in args.fractions.split(",")]
    t_jit = compile_kernels()
    rows = [row for name in names for row in run(name, fractions)]
    if args.json and MPI.COMM_WORLD.rank == 0:
        print(json.dumps({"benchmark": "dd_untuned", "kernels_s": t_jit, "results": rows}, indent=1))


if __name__ == "__main__":
    main()
