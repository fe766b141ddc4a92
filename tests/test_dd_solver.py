"""The staggered DD solver on dolfinx (paper §2.1, eq. 9-14)."""

import warnings

import numpy as np
import pytest
from dolfinx import mesh

from support import BOTTOM, LATERAL, TOP, tagged_box, tagged_rectangle, triaxial_bcs, triaxial_exact, vector_space

from ddfenics.fem.bcs import Dirichlet, Pressure, Traction
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric, isotropic_stiffness
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from ddfenics.solve.reference import LinearElasticFE, relative_l2_displacement_error, relative_l2_point_error
from ddfenics.solve.solver import ConvergenceWarning, DDSolver

E, NU, P0, H = 100.0, 0.3, 10.0, 2.3
METRIC = Metric.isotropic(E, NU)


def _exact_triaxial_data(times, n_noise=300, seed=0):
    """Exact triaxial states of every step, plus random elastic states elsewhere."""
    states = [triaxial_exact(E, NU, P0, -0.15 * t) for t in times]
    rng = np.random.default_rng(seed)
    noise = rng.uniform(-0.2, 0.2, size=(n_noise, 6))
    eps = np.vstack([s[0] for s in states] + [noise])
    return MaterialDataSet(eps, np.vstack([s[1] for s in states] + [noise @ METRIC.C.T]))


@pytest.mark.parametrize("cell, degree", [(mesh.CellType.hexahedron, 1), (mesh.CellType.tetrahedron, 1),
                                          (mesh.CellType.tetrahedron, 2)])
@pytest.mark.parametrize("initial", ["random", "elastic"])
def test_homogeneous_triaxial_is_reproduced_to_roundoff(cell, degree, initial):
    """Confining pressure + axial displacement; the data set holds the exact state of every
    step among 300 other elastic states: DD finds it at every point, global distance ~0."""
    msh, ft = tagged_box((3, 3, 5), (1.0, 1.0, H), cell)
    V = vector_space(msh, degree)
    times = np.linspace(0.2, 1.0, 5)
    bcs, loads = triaxial_bcs(H, lambda t: 0.15 * t, P0)
    pb = DDProblem(V, [Region(_exact_triaxial_data(times), METRIC)], bcs, loads, facet_tags=ft)
    solver = DDSolver(pb, seed=3, initial=initial)
    for t in times:
        info = solver.solve_step(t)
        eps_x, sig_x = triaxial_exact(E, NU, P0, -0.15 * t)
        assert info.converged
        assert info.global_distance < 1e-9 * np.linalg.norm(sig_x)
        assert np.abs(solver.eps - eps_x).max() < 1e-11
        assert np.abs(solver.sig - sig_x).max() < 1e-9 * P0
        assert np.array_equal(solver.eps_star, np.broadcast_to(eps_x, solver.eps_star.shape))
        # the top reaction equals sig_zz times the area of the top face
        assert info.reactions[1] == pytest.approx(sig_x[2] * 1.0, rel=1e-9)


def test_ties_are_broken_consistently():
    """Displacement-driven steps with the elastic metric put z at exactly equal distance from
    the previous and the next data state. Left to round-off (tie_tolerance=0) the points split
    into a mixed local fixed point; the consistent rule keeps the state homogeneous and exact."""
    msh, ft = tagged_box((3, 3, 5), (1.0, 1.0, H))
    times = [0.2, 0.4, 0.6]
    bcs, loads = triaxial_bcs(H, lambda t: 0.15 * t, P0)
    data = _exact_triaxial_data(times, n_noise=0)
    out = {}
    for tol in (0.0, 1e-8):
        pb = DDProblem(vector_space(msh), [Region(data, METRIC)], bcs, loads, facet_tags=ft, tie_tolerance=tol)
        s = DDSolver(pb, seed=4)
        out[tol] = [s.solve_step(t).global_distance for t in times]
    assert max(out[1e-8]) < 1e-9
    assert max(out[0.0]) > 1e-3


def test_random_start_is_reproducible():
    msh, ft = tagged_box((3, 3, 5), (1.0, 1.0, H))
    rng = np.random.default_rng(0)
    e = rng.uniform(-0.05, 0.05, size=(3000, 6))
    bcs = [Dirichlet(BOTTOM, 0.0)]
    loads = [Traction(TOP, [3.0, 0.0, -5.0])]
    pb = DDProblem(vector_space(msh), [Region(MaterialDataSet(e, e @ METRIC.C.T), METRIC)], bcs, loads,
                   facet_tags=ft)
    pts = pb.points
    r4 = pb.projection.random_assignment(pts.global_index, pts.n_global, 4)
    assert np.array_equal(r4, pb.projection.random_assignment(pts.global_index, pts.n_global, 4))
    assert not np.array_equal(r4, pb.projection.random_assignment(pts.global_index, pts.n_global, 5))
    a, b = DDSolver(pb, seed=4), DDSolver(pb, seed=4)
    ia, ib = a.solve_step(1.0), b.solve_step(1.0)
    assert np.array_equal(a.index, b.index) and ia.global_distance == ib.global_distance


def test_projection_is_equilibrated_and_meets_the_dirichlet_data():
    """After P_C (eq. 10-13), whatever the material state: sum w B^T sig = f at free dofs and
    u equals the prescribed values on the Dirichlet boundary."""
    msh, ft = tagged_box((3, 3, 6))
    V = vector_space(msh)
    rng = np.random.default_rng(5)
    data = MaterialDataSet(rng.normal(scale=0.05, size=(50, 6)), rng.normal(scale=5.0, size=(50, 6)))
    bcs = [Dirichlet(BOTTOM, 0.0), Dirichlet(TOP, lambda t: [0.01 * t, 0.0, -0.05 * t])]
    loads = [Pressure(LATERAL, lambda t: 3.0 * t), Traction(TOP, [1.0, 0.5, 0.0])]
    pb = DDProblem(V, [Region(data, METRIC)], bcs, loads, facet_tags=ft)
    cs, pts = pb.constraint, pb.points
    cs.set_time(0.7)
    idx = pb.projection.random_assignment(pts.global_index, pts.n_global, seed=1)
    eps_star, sig_star = pb.projection.states(idx)
    eps, sig = cs.project(eps_star, sig_star)
    r_star = np.linalg.norm(cs.residual(sig_star))
    assert r_star > 1.0  # the data state itself is far from equilibrium
    assert np.linalg.norm(cs.residual(sig)) < 1e-10 * r_star
    top = msh.geometry.x[:, 2] > H - 1e-12
    x = V.tabulate_dof_coordinates()
    uv = cs.u.x.array.reshape(-1, 3)[: len(x)]
    on_top = np.isclose(x[:, 2], H)
    assert top.any() and np.allclose(uv[on_top], [0.007, 0.0, -0.035], atol=1e-14)
    assert np.allclose(uv[np.isclose(x[:, 2], 0.0)], 0.0, atol=1e-14)


def _shear_compression(N, seed=0, degree=1):
    msh, ft = tagged_box((3, 3, 6))
    V = vector_space(msh, degree)
    bcs = [Dirichlet(BOTTOM, 0.0)]
    loads = [Traction(TOP, lambda t: t * np.array([3.0, 0.0, -5.0]))]
    empty = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))
    pb0 = DDProblem(V, [Region(empty, METRIC)], bcs, loads, facet_tags=ft)
    fe = LinearElasticFE(pb0, METRIC.C)
    _, sig_fe = fe.solve(1.0)
    eps_fe = fe.eps
    lo, hi = eps_fe.min(axis=0), eps_fe.max(axis=0)
    pad = 0.1 * (hi - lo)
    out = []
    for n in N:
        e = np.random.default_rng(seed).uniform(lo - pad, hi + pad, size=(n, 6))
        pb = DDProblem(V, [Region(MaterialDataSet(e, e @ METRIC.C.T), METRIC)], bcs, loads, facet_tags=ft)
        s = DDSolver(pb, max_iterations=500)
        info = s.solve_step(1.0)
        assert info.converged
        out.append((relative_l2_displacement_error(pb.constraint.u, fe.u),
                    relative_l2_point_error(pb, s.sig, sig_fe), info.global_distance))
    return np.array(out)


def test_dd_converges_to_the_fe_solution_as_the_data_set_is_refined(record_property):
    """Random linear elastic data over the strain box of the FE solution; N x10 each time,
    errors averaged over three data seeds. They fall about as N^(-1/6) (the 6-D rate): we
    require a 1.2x fall per decade of the mean errors and of the global distance."""
    N = [300, 3000, 30000]
    err = np.mean([_shear_compression(N, seed=s) for s in range(3)], axis=0)
    rate_u = -np.polyfit(np.log10(N), np.log10(err[:, 0]), 1)[0]
    rate_s = -np.polyfit(np.log10(N), np.log10(err[:, 1]), 1)[0]
    record_property("displacement_errors", err[:, 0].tolist())
    record_property("stress_errors", err[:, 1].tolist())
    record_property("observed_rates_per_decade", [float(rate_u), float(rate_s)])
    print(f"\nDD vs FE: N={N} u-error={err[:, 0]} sig-error={err[:, 1]} "
          f"rates (log10 slope) u={rate_u:.3f} sig={rate_s:.3f}")
    assert np.all(err[1:, 0] < err[:-1, 0] / 1.2)
    assert np.all(err[1:, 1] < err[:-1, 1] / 1.2)
    assert np.all(err[1:, 2] < err[:-1, 2] / 1.2)  # the global distance falls too
    assert err[-1, 0] < 0.1


def test_plane_strain_2d():
    """Plane strain (3 components): homogeneous uniaxial compression reproduced exactly."""
    msh, ft = tagged_rectangle()
    V = vector_space(msh)
    C = isotropic_stiffness(E, NU, gdim=2)
    # uniaxial compression along y with free lateral faces: sig = [0, s, 0]
    s_yy = -4.0
    eps = np.linalg.solve(C, [0.0, s_yy, 0.0])
    rng = np.random.default_rng(0)
    noise = rng.normal(scale=0.05, size=(100, 3))
    data = MaterialDataSet(np.vstack([eps, noise]), np.vstack([C @ eps, noise @ C.T]))
    bcs = [Dirichlet(BOTTOM, 0.0, 1), Dirichlet(lambda x: np.isclose(x[0], 0) & np.isclose(x[1], 0), 0.0, 0),
           Dirichlet(TOP, eps[1] * 2.0, 1)]
    pb = DDProblem(V, [Region(data, Metric(C))], bcs, facet_tags=ft)
    s = DDSolver(pb)
    info = s.solve_step(1.0)
    assert info.converged and info.global_distance < 1e-10
    assert np.allclose(s.sig, [0.0, s_yy, 0.0], atol=1e-10)


def test_two_regions_search_only_their_own_data():
    """Region-restricted data sets (D = D_1 x D_2): each point is assigned from its region."""
    msh, ft = tagged_box((3, 3, 6))
    tdim = msh.topology.dim
    cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
    mid = mesh.compute_midpoints(msh, tdim, cells)
    ct = mesh.meshtags(msh, tdim, cells, np.where(mid[:, 2] > H / 2, 2, 1).astype(np.int32))
    V = vector_space(msh)
    times = [0.5, 1.0]
    stiff = Metric.isotropic(2 * E, NU)
    d1 = _exact_triaxial_data(times, seed=1)
    d2 = MaterialDataSet(d1.strain, d1.strain @ stiff.C.T)
    bcs, loads = triaxial_bcs(H, lambda t: 0.05 * t, P0)
    pb = DDProblem(V, [Region(d1, METRIC, tag=1, name="soft"), Region(d2, stiff, tag=2, name="stiff")],
                   bcs, loads, facet_tags=ft, cell_tags=ct)
    s = DDSolver(pb)
    s.solve_step(1.0)
    pts = pb.points
    # points of region 2 carry stiff stresses, region 1 soft ones
    for r, (reg, C) in enumerate([(d1, METRIC.C), (d2, stiff.C)]):
        sel = pts.region == r
        assert np.allclose(s.sig_star[sel], s.eps_star[sel] @ C.T, atol=1e-10)
    assert (pts.region == 0).any() and (pts.region == 1).any()


def test_iteration_limit_warns():
    msh, ft = tagged_box((3, 3, 6))
    rng = np.random.default_rng(0)
    e = rng.uniform(-0.1, 0.1, size=(5000, 6))
    bcs = [Dirichlet(BOTTOM, 0.0)]
    loads = [Traction(TOP, [3.0, 0.0, -5.0])]
    pb = DDProblem(vector_space(msh), [Region(MaterialDataSet(e, e @ METRIC.C.T), METRIC)], bcs, loads,
                   facet_tags=ft)
    with pytest.warns(ConvergenceWarning, match="not converged"):
        info = DDSolver(pb, max_iterations=2).solve_step(1.0)
    assert not info.converged and info.iterations == 2


def test_times_must_be_finite_and_may_decrease_or_be_negative():
    """Before: t = NaN with constant loads gave a "converged" step recorded at t = nan. Now a
    time that is not a finite number is refused, naming it, before any step is solved; times
    that decrease or are negative are load steps like any other (docs: DDSolver.run), here
    each reproduced exactly from the exact triaxial states among the data."""
    msh, ft = tagged_box((2, 2, 3), (1.0, 1.0, H))
    bcs, loads = triaxial_bcs(H, lambda t: 0.15 * t, P0)
    order = [0.6, 1.0, 0.2, -0.2, 0.6]
    pb = DDProblem(vector_space(msh), [Region(_exact_triaxial_data(sorted(set(order)), n_noise=50), METRIC)],
                   bcs, loads, facet_tags=ft)
    solver = DDSolver(pb, seed=1)
    for times, msg in (([0.5, np.nan], r"^times\[1\] must be finite, got nan"),
                       ([np.inf], r"^times\[0\] must be finite, got inf"),
                       ([0.5, "a"], r"^times\[1\] must be a number, got 'a'")):
        with pytest.raises(ValueError, match=msg):
            solver.run(times)
    with pytest.raises(ValueError, match=r"^t must be finite, got nan"):
        solver.solve_step(float("nan"))
    assert solver.steps == []
    history = solver.run(order)
    assert [info.t for info in history] == order
    for info in history:
        eps_x, sig_x = triaxial_exact(E, NU, P0, -0.15 * info.t)
        assert info.converged and info.global_distance < 1e-9 * np.linalg.norm(sig_x)
    assert np.abs(solver.sig - triaxial_exact(E, NU, P0, -0.15 * 0.6)[1]).max() < 1e-9 * P0


def test_user_errors_are_clear():
    msh, ft = tagged_box((2, 2, 2))
    V = vector_space(msh)
    ds = MaterialDataSet(np.zeros((2, 6)), np.zeros((2, 6)))
    reg = Region(ds, METRIC)
    with pytest.raises(ValueError, match="no facet carries tag 9"):
        DDProblem(V, [reg], [Dirichlet(9, 0.0)], facet_tags=ft)
    with pytest.raises(ValueError, match="no facet_tags were given"):
        DDProblem(V, [reg], [Dirichlet(BOTTOM, 0.0)])
    with pytest.raises(ValueError, match="selects no degree of freedom"):
        DDProblem(V, [reg], [Dirichlet(lambda x: x[0] > 10, 0.0, 0)], facet_tags=ft)
    with pytest.raises(ValueError, match="component 3 out of range"):
        DDProblem(V, [reg], [Dirichlet(BOTTOM, 0.0, 3)], facet_tags=ft)
    with pytest.raises(ValueError, match="boundary value has shape"):
        DDProblem(V, [reg], [Dirichlet(BOTTOM, [0.0, 1.0])], facet_tags=ft)
    with pytest.raises(ValueError, match="needs 6-component"):
        DDProblem(V, [Region(MaterialDataSet(np.zeros((2, 3)), np.zeros((2, 3))), Metric.isotropic(E, NU, 2))])
    with pytest.raises(ValueError, match="need cell_tags"):
        DDProblem(V, [Region(ds, METRIC, tag=1), Region(ds, METRIC, tag=2)])
    with pytest.raises(ValueError, match="vector Lagrange"):
        from dolfinx import fem
        DDProblem(fem.functionspace(msh, ("Lagrange", 1)), [reg])
    with pytest.raises(ValueError, match="the data set is empty"):
        Region(MaterialDataSet(np.zeros((0, 6)), np.zeros((0, 6))), METRIC)
    with pytest.raises(TypeError, match="must be a Traction, Pressure or BodyForce"):
        DDProblem(V, [reg], loads=[Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
    with pytest.raises(ValueError, match="unknown linear_solver"):
        DDProblem(V, [reg], linear_solver="umfpack")
    pb = DDProblem(V, [reg], [Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
    with pytest.raises(ValueError, match="initial assignment must have shape"):
        DDSolver(pb, initial=np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="out of range"):
        DDSolver(pb, initial=np.full(pb.points.M, 5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DDSolver(pb).solve_step(0.0)


@pytest.mark.parametrize("solver", ["mumps-cholesky", "cg-gamg"])
def test_linear_solver_options_give_the_same_solution(solver):
    msh, ft = tagged_box((3, 3, 6))
    V = vector_space(msh)
    rng = np.random.default_rng(2)
    e = rng.uniform(-0.05, 0.05, size=(2000, 6))
    data = MaterialDataSet(e, e @ METRIC.C.T)
    bcs = [Dirichlet(BOTTOM, 0.0)]
    loads = [Traction(TOP, [1.0, 0.0, -2.0])]
    ref = DDSolver(DDProblem(V, [Region(data, METRIC)], bcs, loads, facet_tags=ft))
    ref.solve_step(1.0)
    alt = DDSolver(DDProblem(V, [Region(data, METRIC)], bcs, loads, facet_tags=ft, linear_solver=solver))
    alt.solve_step(1.0)
    assert np.array_equal(ref.index, alt.index)
    assert np.allclose(ref.sig, alt.sig, atol=1e-8)


def test_cylinder_triaxial_with_platen_is_exact():
    """The paper's test on the O-grid cylinder: isotropic compression (top platen force-
    controlled at -p A), then axial compression (platen displacement-controlled from where
    the isotropic stage left it); the data holds the exact states among 300 others."""
    import ufl
    from dolfinx import fem
    from mpi4py import MPI

    from meshes import COARSE, create_cylinder
    from ddfenics.cases.triaxial_loading import TriaxialTest

    msh, _, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z)
    area = msh.comm.allreduce(fem.assemble_scalar(fem.form(1.0 * ufl.Measure("ds", msh, subdomain_data=ft)(2))))
    test = TriaxialTest(H, area, P0, eps_a_max=0.15, n_isotropic=2, n_axial=3)
    exact = [test.exact_elastic(E, NU, t) for t in test.times()]
    rng = np.random.default_rng(1)
    noise = rng.uniform(-0.2, 0.2, size=(300, 6))
    data = MaterialDataSet(np.vstack([e for e, _ in exact] + [noise]), np.vstack([s for _, s in exact] + [noise @ METRIC.C.T]))
    bcs, loads = test.conditions()
    pb = DDProblem(vector_space(msh), [Region(data, METRIC)], bcs, loads, facet_tags=ft)
    solver = DDSolver(pb, seed=2)
    for t, (eps_x, sig_x) in zip(test.times(), exact):
        info = solver.solve_step(t)
        assert info.converged and info.global_distance < 1e-10
        assert np.abs(solver.sig - sig_x).max() < 1e-10 * P0
        assert np.abs(solver.eps - eps_x).max() < 1e-12
        # platen: its reaction is its force (isotropic) or sig_zz A (axial); its position eps_zz H
        assert info.reactions[test.platen_index] == pytest.approx(sig_x[2] * area, rel=1e-10)
        assert info.platens[0] == pytest.approx(eps_x[2] * H, rel=1e-10)
        if t <= 1.0:
            assert info.reactions[test.platen_index] == pytest.approx(-test.pressure(t) * area, rel=1e-10)


def test_linear_elastic_reference_with_platen_matches_the_analytic_triaxial_state():
    """The FE reference itself: isotropic stage with a force-controlled platen, then axial
    displacement from where it stopped; homogeneous exact answer at every step."""
    msh, ft = tagged_box((3, 3, 5), (1.0, 1.0, H))
    from ddfenics.cases.triaxial_loading import TriaxialTest

    test = TriaxialTest(H, 1.0, P0, n_isotropic=2, n_axial=3)
    bcs, loads = test.conditions()
    pb = DDProblem(vector_space(msh), [Region(MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6))), METRIC)],
                   bcs, loads, facet_tags=ft)
    fe = LinearElasticFE(pb, METRIC.C)
    for t in test.times():
        _, sig = fe.solve(t)
        eps = fe.eps
        eps_x, sig_x = test.exact_elastic(E, NU, t)
        assert np.abs(eps - eps_x).max() < 1e-13 and np.abs(sig - sig_x).max() < 1e-11


def test_data_points_as_near_as_round_off_go_to_the_lower_index():
    """Two data points equally near a query up to round-off (a grid about the exact solution):
    the nearer is the lower data index, whichever round-off of the query (the partition of an
    MPI run changes it) puts nearer; one nearer by more than round-off still wins (issue 37)."""
    from ddfenics.method.projection import DataProjection

    e = np.array([1e-3, 0.0, 0.0, 0.0, 0.0, 0.0])
    eps = np.array([e, -e, 10 * e])
    proj = DataProjection([Region(MaterialDataSet(eps, eps @ METRIC.C.T), METRIC)], np.zeros(1, dtype=int))
    current = proj.from_index(np.array([2]))
    for shift in (0.0, 1e-14, -1e-14):
        q = (shift * e)[None]
        assert proj.project(q, q @ METRIC.C.T, current)[0].index.tolist() == [0]
    q = (-1e-6 * e)[None]
    assert proj.project(q, q @ METRIC.C.T, current)[0].index.tolist() == [1]
