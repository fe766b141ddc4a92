"""History-dependent problems in plane strain (2D): the Newton FE reference
(ddfenics.materials.fe.ConstitutiveFE), ideal data along its strain paths
(ddfenics.materials.ideal_data.strain_path_data) and history DD with the library's defaults.

Tolerances. (a) A homogeneous test is represented exactly by bilinear quadrilaterals, so every
FE point follows the material driver's mixed-control path to the Newton tolerance: 1e-8
relative (observed ~1e-14). (b) Ideal data are the model along the points' own FE strain
paths: the same states to round-off, 1e-10 relative. (c) With every point's own path in the
data the FE solution is a DD solution of global distance 0: the stress error against FE at
every step 1e-8 (observed 1e-11 to 1e-15), and D never falls.
"""

from __future__ import annotations

import numpy as np
import pytest
from dolfinx import fem, mesh
from mpi4py import MPI

from support import BOTTOM, TOP, tagged_rectangle, vector_space

import ddfenics as dd
from ddfenics.data.loading_path import LoadingPath
from ddfenics.materials import drive
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.ideal_data import global_strain_paths, strain_path_data
from ddfenics.materials.j2 import J2Plasticity

MODEL = J2Plasticity(yield_stress=250.0, isotropic_hardening=3e3, kinematic_hardening=3e3)


def test_plane_strain_fe_equals_the_material_driver():
    """Plane strain, bottom on rollers, the top pulled up to 0.5 % strain and back by a tenth of
    it (yield, then elastic unloading): sigma_xx = sigma_xy = 0 everywhere, and every FE point follows
    the driver along (eps_yy controlled, sigma_xx and sigma_xy held), energies included; the
    top reaction is sigma_yy times the width, and the model's states stay 3D."""
    H, W = 2.0, 1.0
    msh, ft = tagged_rectangle((2, 4), (W, H))
    heights = [0.0025, 0.005, 0.0075, 0.01, 0.009]
    dirichlet = [dd.Dirichlet(BOTTOM, 0.0, component=1),
                 dd.Dirichlet(lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0), 0.0, component=0),
                 dd.Dirichlet(TOP, lambda t: heights[int(round(t)) - 1], component=1)]
    fe = ConstitutiveFE(vector_space(msh), MODEL, dirichlet, facet_tags=ft)
    inc = np.zeros((len(heights), 3))
    inc[:, 1] = np.diff(np.concatenate([[0.0], heights])) / H
    ref = drive(MODEL, LoadingPath(inc, np.array([True, False, True])))
    sig_scale, eps_scale = np.abs(ref.stress).max(), np.abs(ref.strain).max()
    e_scale = np.abs(ref.free_energy).max() + np.abs(ref.dissipation).max()
    for k in range(1, len(heights) + 1):
        step = fe.solve(k)
        assert fe.strain.shape == (fe.points.M, 3) and fe.states[0].stress.shape[1] == 6
        assert np.abs(fe.stress - ref.stress[k]).max() <= 1e-8 * sig_scale
        assert np.abs(fe.strain - ref.strain[k]).max() <= 1e-8 * eps_scale
        assert np.abs(fe.free_energy - ref.free_energy[k]).max() <= 1e-8 * e_scale
        assert np.abs(fe.dissipation - ref.dissipation[k]).max() <= 1e-8 * e_scale
        assert step.reactions[2] == pytest.approx(ref.stress[k, 1] * W, rel=1e-8)
    assert ref.dissipation[4] > 0 and ref.dissipation[5] == pytest.approx(ref.dissipation[4], rel=1e-12)
    W_ext, stored = fe.energy_balance
    assert W_ext == pytest.approx(stored, rel=1e-8)


def test_constitutive_fe_refuses_a_space_of_the_wrong_shape():
    msh, ft = tagged_rectangle((2, 2))
    with pytest.raises(ValueError, match="vector displacement space of the mesh's dimension"):
        ConstitutiveFE(fem.functionspace(msh, ("Lagrange", 1)), MODEL, [dd.Dirichlet(BOTTOM, 0.0)], facet_tags=ft)


def test_strain_path_data_refuses_other_components():
    with pytest.raises(ValueError, match="6 \\(3D\\) or 3 \\(plane strain\\)"):
        strain_path_data(MODEL, np.zeros((2, 3, 4)), np.zeros(6), 10)


WEAK_DISC = J2Plasticity(E=3e5, yield_stress=150.0, isotropic_hardening=3e3, kinematic_hardening=3e3)


def plate(cell: mesh.CellType = mesh.CellType.quadrilateral, cells_xy: tuple[int, int] = (8, 4),
          disc: float = 0.1, programme: np.ndarray = np.array([0.5, 1.0, 0.6, 0.3, 1.0, 1.3]) * 6e-3,
          weak: J2Plasticity = WEAK_DISC):
    """A 2 x 1 plate in plane strain with a weaker disc (radius squared ``disc``, model
    ``weak``; the default: stiffer too) on ``cell`` cells (triangles: one diagonal), its right
    edge displaced by ``programme`` (one value per load step; the default pulls, unloads and
    pulls on), and its Newton FE solution: (V, facet tags, cell tags, Dirichlet conditions,
    models, load times, all ranks' strain paths in global order, their regions, the FE stresses
    and dissipations per step)."""
    kw = {"diagonal": mesh.DiagonalType.right} if cell == mesh.CellType.triangle else {}
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[0.0, 0.0], [2.0, 1.0]], list(cells_xy), cell, **kw)
    facets = dd.tag_facets(msh, {1: lambda x: np.isclose(x[0], 0.0), 2: lambda x: np.isclose(x[0], 2.0)})
    cells = dd.tag_cells(msh, {2: lambda x: (x[0] - 1.0) ** 2 + (x[1] - 0.5) ** 2 < disc}, default=1)
    V = vector_space(msh)
    times = np.arange(1.0, programme.size + 1)
    dirichlet = [dd.Dirichlet(1, 0.0, component=0),
                 dd.Dirichlet(lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0), 0.0, component=1),
                 dd.Dirichlet(2, lambda t: float(np.interp(t, np.concatenate([[0.0], times]),
                                                           np.concatenate([[0.0], programme]))), component=0)]
    models = [MODEL, weak]
    fe = ConstitutiveFE(V, models, dirichlet, facet_tags=facets, cell_tags=cells, region_tags=[1, 2])
    strain, stress, D_fe = [], [], []
    for t in times:
        fe.solve(t)
        strain.append(fe.strain.copy())
        stress.append(fe.stress.copy())
        D_fe.append(fe.dissipation.copy())
    paths, region = global_strain_paths(fe.points, strain)   # all ranks' points, global order
    return V, facets, cells, dirichlet, models, times, paths, region, stress, D_fe


def plate_problem(V, facets, cells, dirichlet, sets) -> dd.DDProblem:
    """The plate's history DD problem with data ``sets`` (outside, inclusion)."""
    metric = dd.Metric(MODEL.elastic_stiffness(3))
    regions = [dd.Region(ds, metric, tag=tag) for ds, tag in zip(sets, (1, 2))]
    return dd.DDProblem(V, regions, dirichlet, facet_tags=facets, cell_tags=cells, history=dd.Admissibility(),
                        initial_state=[0, 0])


def test_plane_strain_history_dd_with_every_path_is_exact():
    """The plate (:func:`plate`): the ideal data of every Gauss point's own path hold the FE
    states, and history DD with the defaults gives the FE stresses at every step, D never
    falling."""
    V, facets, cells, dirichlet, models, times, paths, region, stress, D_fe = plate()
    assert max(D.max() for D in D_fe) > 0          # the inclusion yields
    sets = [strain_path_data(m, paths[region == r], np.zeros(6), int((region == r).sum()) * (times.size + 1), seed=r)
            for r, m in enumerate(models)]
    problem = plate_problem(V, facets, cells, dirichlet, sets)
    # (b) every FE state of the last step is a data state of the last step, to round-off
    for r, ds in enumerate(sets):
        mine = np.flatnonzero(problem.points.region == r)
        last = ds.step == times.size
        d = np.abs(stress[-1][mine][:, None] - ds.stress[last][None]).max(axis=2)
        assert d.min(axis=1).max() <= 1e-10 * np.abs(ds.stress).max()
    solver = dd.DDSolver(problem)
    D_prev = np.zeros(problem.points.M)
    for t, ref in zip(times, stress):
        info = solver.solve_step(t)
        assert info.converged
        assert dd.relative_l2_point_error(problem, solver.sig, ref) <= 1e-8, t
        D = problem.projection.energies(solver.state)[1]
        assert np.all(D >= D_prev - 1e-12 * max(np.abs(D).max(), 1e-300)), t
        D_prev = D


def cst_plate(pull: float = 1.5e-3):
    """:func:`plate` on constant-strain triangles (one diagonal) with a weaker disc of the
    same elasticity, its right edge pulled by ``pull`` a step in four steps. With the default
    pull step 1 is elastic and homogeneous: every point ends at one state, which all the data
    paths share, and step 2, the first plastic one, starts from it; with 1.2e-2 step 1 goes deep
    into plasticity from the virgin state, which the paths share too."""
    return plate(mesh.CellType.triangle, (20, 10), 0.09, pull * np.arange(1.0, 5.0),
                 J2Plasticity(yield_stress=150.0, isotropic_hardening=3e3, kinematic_hardening=3e3))


@pytest.mark.parametrize("pull, scale, exact", [(1.5e-3, None, True), (1.5e-3, 1.0, False), (1.2e-2, None, True),
                                                 (1.2e-2, 0.5, False)])
def test_a_crowded_first_plastic_step_on_triangles_is_exact(pull, scale, exact):
    """The CST plate (:func:`cst_plate`) with every point's own path in the data: its first
    plastic step starts the whole body from a shared state (the homogeneous elastic state of
    step 1, or with the larger pull the virgin state). In one pass under C
    (``crowded_metric_scale=1``) the accelerated iteration stops at a spurious fixed point
    (measured: global distance 0.015 where the data hold one of 0, stress error 1.3e-2), and
    the deep first step does so under 0.5 C too (2e-2); the default two passes, the first
    under 0.25 C (ddfenics.solve.solver, crowded steps), give the FE stresses at every step (c)."""
    V, facets, cells, dirichlet, models, times, paths, region, stress, _ = cst_plate(pull)
    sets = [strain_path_data(m, paths[region == r], np.zeros(6), int((region == r).sum()) * (times.size + 1), seed=r)
            for r, m in enumerate(models)]
    problem = plate_problem(V, facets, cells, dirichlet, sets)
    solver = dd.DDSolver(problem) if scale is None else dd.DDSolver(problem, crowded_metric_scale=scale)
    errors, softened = [], []
    for t, ref in zip(times, stress):
        info = solver.solve_step(t)
        assert info.converged
        errors.append(dd.relative_l2_point_error(problem, solver.sig, ref))
        softened.append(info.softened)
    crowded = 0 if pull > 2e-3 else 1   # the first plastic step
    if exact:
        assert max(errors) <= 1e-8, errors
        assert softened[crowded] > 0 and not any(softened[crowded + 1:]), softened
    else:
        assert max(errors) > 1e-3, errors
        assert (softened[crowded] > 0) == (scale < 1.0)


def test_crowded_metric_scale_is_validated():
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[0.0, 0.0], [1.0, 1.0]], [2, 2], mesh.CellType.quadrilateral)
    ds = strain_path_data(MODEL, np.zeros((1, 2, 3)), np.zeros(6), 3)
    problem = dd.DDProblem(vector_space(msh), [dd.Region(ds, dd.Metric(MODEL.elastic_stiffness(3)))],
                           [dd.Dirichlet(lambda x: np.isclose(x[0], 0.0), 0.0)], history=dd.Admissibility(),
                           initial_state=[0])
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="crowded_metric_scale must lie in"):
            dd.DDSolver(problem, crowded_metric_scale=bad)
    with pytest.raises(ValueError, match="crowded_metric_scale=0.5 is an option of history problems"):
        dd.DDSolver(problem, crowded_metric_scale=0.5, predictor="none")
