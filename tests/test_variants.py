"""Solver variants against the plain Kirchdoerfer-Ortiz scheme (issue 8): accelerated update,
metric from data, local convex-combination search, random restarts.

The measured comparisons use the shear-compression box of test_dd_solver.py with random
linear elastic data; bench/variants.py runs the full study (docs/benchmarks.md).
"""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from dolfinx import fem
from scipy.optimize import minimize

from support import BOTTOM, TOP, tagged_box, vector_space

from ddfenics.method.accelerated import shifted_state
from ddfenics.method.admissible import Admissibility
from ddfenics.fem.bcs import Dirichlet, Traction
from ddfenics.method.convex import RIDGE, LocalConvex, simplex_combination, simplex_least_squares
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric, metric_from_data, transversely_isotropic_stiffness
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from ddfenics.solve.reference import LinearElasticFE, relative_l2_displacement_error, relative_l2_point_error
from ddfenics.solve.solver import ConvergenceWarning, DDSolver

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"
E, NU = 100.0, 0.3
METRIC = Metric.isotropic(E, NU)


class Box:
    """The shear-compression box of test_dd_solver.py and its linear elastic FE solution."""

    def __init__(self, C: np.ndarray = METRIC.C) -> None:
        self.msh, self.ft = tagged_box((3, 3, 6))
        self.V = vector_space(self.msh)
        self.bcs = [Dirichlet(BOTTOM, 0.0)]
        self.loads = [Traction(TOP, lambda t: t * np.array([3.0, 0.0, -5.0]))]
        self.fe = LinearElasticFE(self.problem(MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))), C)
        _, self.sig_fe = self.fe.solve(1.0)
        self.eps_fe = self.fe.eps
        self.C = C

    def problem(self, data: MaterialDataSet, metric: Metric = METRIC, **kw) -> DDProblem:
        return DDProblem(self.V, [Region(data, metric)], self.bcs, self.loads, facet_tags=self.ft, **kw)

    def data(self, N: int, seed: int, noise: float = 0.0) -> MaterialDataSet:
        lo, hi = self.eps_fe.min(axis=0), self.eps_fe.max(axis=0)
        rng = np.random.default_rng(seed)
        e = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(N, 6))
        s = e @ self.C.T
        return MaterialDataSet(e, s + noise * s.std(axis=0) * rng.standard_normal(s.shape))

    def errors(self, pb: DDProblem, solver: DDSolver) -> tuple[float, float]:
        return (relative_l2_displacement_error(pb.constraint.u, self.fe.u),
                relative_l2_point_error(pb, solver.sig, self.sig_fe))


@pytest.fixture(scope="module")
def box():
    return Box()


def _run(box: Box, data: MaterialDataSet, metric: Metric = METRIC, problem_kw=None, **solver_kw):
    pb = box.problem(data, metric, **(problem_kw or {}))
    s = DDSolver(pb, max_iterations=500, **solver_kw)
    info = s.solve_step(1.0)
    assert info.converged
    return pb, s, info


def _check_consistent_pair(pb: DDProblem, s: DDSolver, info) -> None:
    """z = P_C(y) for the reported material state y, and the reported distance is d(z, y)."""
    eps, sig = pb.constraint.project(s.eps_star, s.sig_star)
    assert np.allclose(eps, s.eps, rtol=0, atol=1e-12 * np.abs(eps).max())
    assert np.allclose(sig, s.sig, rtol=0, atol=1e-12 * np.abs(sig).max())
    d = np.sqrt(METRIC.local_distance_sq(s.eps, s.sig, s.eps_star, s.sig_star))
    assert np.allclose(d, s.distance, rtol=1e-10, atol=1e-14)
    assert info.global_distance == pytest.approx(np.sqrt(pb.points.integral(d**2)), rel=1e-12)


# ---------------------------------------------------------------------- accelerated update
def test_accelerated_shift_stays_in_the_constraint_set_and_quarters_the_error(box):
    """The derivation of ddfenics.method.accelerated, checked on exact elastic data with the metric as
    stiffness: z~ is compatible (the strain of u + eta/2) and equilibrated, and the manifold
    projections of the search points are z_s + (y - z_s)/2 (plain), z_s + (y - z_s)/4
    (accelerated, a = 1/2) and z_s - (y - z_s)/2 (a = 2) at every point, to round-off (1e-9
    relative)."""
    pb = box.problem(box.data(300, 0))
    cs, pts = pb.constraint, pb.points
    cs.set_time(1.0)
    y = pb.projection.states(pb.projection.random_assignment(pts.global_index, pts.n_global, 3))
    eps, sig = cs.project(*y)
    eps_t, sig_t = shifted_state(eps, sig, *y, [METRIC], pts.region)
    eps_2, sig_2 = shifted_state(eps, sig, *y, [METRIC], pts.region, factor=2.0)
    w = fem.Function(box.V)
    w.x.array[:] = cs.u.x.array + 0.5 * cs.eta.x.array
    assert np.allclose(eps_t, pts.evaluate(pts.strain_expression(w)), rtol=0, atol=1e-12 * np.abs(eps_t).max())
    r_star = np.linalg.norm(cs.residual(y[1]))
    assert np.linalg.norm(cs.residual(sig_t)) < 1e-10 * r_star
    on_manifold = lambda e, s: 0.5 * (e + s @ METRIC.C_inv.T)   # strain of P_Delta(e, s)
    scale = np.abs(y[0] - box.eps_fe).max()
    # point 5: rho(a) = (1 - a)/2 on the elastic manifold (phi = 45 degrees), a = 0, 1/2, 2
    for (e, s), rho in (((eps, sig), 0.5), ((eps_t, sig_t), 0.25), ((eps_2, sig_2), -0.5)):
        assert np.abs(on_manifold(e, s) - box.eps_fe - rho * (y[0] - box.eps_fe)).max() < 1e-9 * scale


def test_accelerated_update_lowers_the_error(box):
    """N = 3000, data seeds 0-2: mean displacement error at most 0.7x, stress error at most
    0.85x the plain scheme's, no more iterations on average (measured about 0.4x, 0.65x,
    and 5 against 6 iterations); the distance reported is the true d(z, y)."""
    out = {"plain": [], "accelerated": []}
    for seed in range(3):
        data = box.data(3000, seed)
        for update in out:
            pb, s, info = _run(box, data, update=update)
            out[update].append(box.errors(pb, s) + (info.iterations,))
            if update == "accelerated":
                _check_consistent_pair(pb, s, info)
    plain, acc = np.mean(out["plain"], axis=0), np.mean(out["accelerated"], axis=0)
    print(f"\nplain u/sig error/iterations {plain}, accelerated {acc}")
    assert acc[0] <= 0.7 * plain[0]
    assert acc[1] <= 0.85 * plain[1]
    assert acc[2] <= plain[2]


def test_accelerated_update_falls_back_to_plain_when_it_cycles(box, monkeypatch):
    """A metric 4x stiffer than the data (E = 400 against 100), N = 3000: without the
    fall-back the accelerated assignment still changes after 300 iterations (it cycles); with
    it the step converges within 80 iterations and keeps a displacement error at most 0.5x the
    plain scheme's (measured 0.12 against 0.58, 45 iterations against 24)."""
    import ddfenics.solve.solver

    data = box.data(3000, 0)
    stiff = Metric.isotropic(4 * E, NU)
    pb, s, plain = _run(box, data, stiff)
    u_plain = box.errors(pb, s)[0]
    pb, s, acc = _run(box, data, stiff, update="accelerated")
    assert acc.iterations <= 80 and box.errors(pb, s)[0] <= 0.5 * u_plain
    monkeypatch.setattr(ddfenics.method.accelerated, "PATIENCE", ddfenics.method.accelerated.Patience(10**9))
    with pytest.warns(ConvergenceWarning, match="not converged"):
        DDSolver(box.problem(data, stiff), max_iterations=300, update="accelerated").solve_step(1.0)


def test_the_safeguard_falls_back_in_a_cycle():
    """The Patience rule: records of the step keep the accelerated update, unless most of the
    points that moved are back at their state of two iterations before (a cycle: the step
    keeps setting records by round-off or a few per cent while the same points alternate);
    without the cycle test (cycle = 1) only the records count."""
    from ddfenics.method.accelerated import Patience
    from ddfenics.solve.solver import _Safeguard

    cycling, records = _Safeguard(True, Patience(3, 0.75)), _Safeguard(True, Patience(3))
    for guard in (cycling, records):
        for step in (1.0, 0.9, 0.8, 0.7):    # converging: few points back
            guard.update(step, 100, 30)
        assert guard.accelerate and guard.watches_cycles == (guard is cycling)
    cycling.update(0.69, 100, 90)
    cycling.update(0.6, 100, 10)             # a record out of the cycle resets the count
    for step in (0.59, 0.58):
        cycling.update(step, 100, 90)
    assert cycling.accelerate
    cycling.update(0.57, 100, 90)            # three in a row
    assert not cycling.accelerate and not cycling.watches_cycles
    for step in (0.69, 0.68, 0.67):
        records.update(step, 100, 90)
    assert records.accelerate
    for step in (0.67, 0.68, 0.67):          # no record for three iterations
        records.update(step, 100, 10)
    assert not records.accelerate


def test_accelerated_update_on_the_cylinder_triaxial():
    """The README triaxial (coarse cylinder, 20000 random elastic states, 6 load steps with a
    force- then displacement-controlled platen): the accelerated update lowers the stress error
    to at most 0.6x and the global distance to at most 0.8x, but not the displacement error,
    which stays within 1.5x (measured 0.39x, 0.67x and 1.18x): one reason it is not the
    default."""
    from mpi4py import MPI

    from ddfenics.fem.fem_utils import tagged_area
    from ddfenics.solve.reference import ErrorHistory
    from ddfenics.cases.triaxial_loading import TriaxialTest
    from meshes import COARSE, create_cylinder

    msh, _, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z)
    V = vector_space(msh)
    test = TriaxialTest(height=2.3, top_area=tagged_area(msh, ft, 2), p0=10.0, eps_a_max=0.15, n_axial=5)
    bcs, loads = test.conditions()
    eps = np.random.default_rng(0).uniform(-0.2, 0.05, size=(20000, 6))
    data = MaterialDataSet(eps, eps @ METRIC.C.T)
    make = lambda: DDProblem(V, [Region(data, METRIC)], bcs, loads, facet_tags=ft)
    fe = LinearElasticFE(make(), METRIC.C)
    ref = []
    for t in test.times():
        sig = fe.solve(t)[1]
        ref.append((fe.u.x.array.copy(), sig))
    out = {}
    for update in ("plain", "accelerated"):
        pb = make()
        errors = ErrorHistory(pb, lambda step: ref[step])
        infos = DDSolver(pb, update=update).run(test.times(), writers=[errors])
        assert all(i.converged for i in infos)
        out[update] = errors.summary() | {"distance": np.sqrt(np.mean([i.global_distance**2 for i in infos]))}
    p, a = out["plain"], out["accelerated"]
    print(f"\ncylinder: plain {p['displacement_error']:.4f}/{p['stress_error']:.4f}/{p['distance']:.4f}, "
          f"accelerated {a['displacement_error']:.4f}/{a['stress_error']:.4f}/{a['distance']:.4f}")
    assert a["stress_error"] <= 0.6 * p["stress_error"]
    assert a["distance"] <= 0.8 * p["distance"]
    assert a["displacement_error"] <= 1.5 * p["displacement_error"]


# ---------------------------------------------------------------------- metric from data
def test_metric_from_data_recovers_the_stiffness_and_stays_spd():
    rng = np.random.default_rng(0)
    e = rng.uniform(-0.1, 0.1, size=(200, 6))
    C = METRIC.C
    for method in ("lstsq", "covariance"):
        assert np.abs(metric_from_data(MaterialDataSet(e, e @ C.T + 3.0), method).C - C).max() < 1e-10 * C.max()
    # plane strain
    C2 = Metric.isotropic(E, NU, gdim=2).C
    e2 = rng.normal(size=(50, 3))
    assert np.allclose(metric_from_data(MaterialDataSet(e2, e2 @ C2.T), "covariance").C, C2, rtol=1e-10)
    # stress blind to one strain direction: the least-squares fit is singular, clipped to SPD
    P = np.eye(6)
    P[5, 5] = 0.0
    m = metric_from_data(MaterialDataSet(e, e @ (P @ C @ P).T), "lstsq", eigenvalue_floor=1e-3)
    w = np.linalg.eigvalsh(m.C)
    assert w.min() == pytest.approx(1e-3 * w.max(), rel=1e-9)


def test_metric_from_data_errors_are_clear():
    rng = np.random.default_rng(1)
    e = rng.uniform(-0.1, 0.1, size=(100, 6))
    flat = e.copy()
    flat[:, 4] = 0.0   # no data along one strain component
    with pytest.raises(ValueError, match="strain data are degenerate: their covariance has rank 5 of 6"):
        metric_from_data(MaterialDataSet(flat, flat @ METRIC.C.T))
    s = e @ METRIC.C.T
    s[:, 3:] = 0.0
    with pytest.raises(ValueError, match="stress data are degenerate: their covariance has rank 3 of 6"):
        metric_from_data(MaterialDataSet(e, s), "covariance")
    with pytest.raises(ValueError, match="no positive eigenvalue"):
        metric_from_data(MaterialDataSet(e, -e @ METRIC.C.T))
    with pytest.raises(ValueError, match="at least 7 data points"):
        metric_from_data(MaterialDataSet(e[:6], e[:6]))
    with pytest.raises(ValueError, match="unknown metric method 'optimal'"):
        metric_from_data(MaterialDataSet(e, e), "optimal")
    with pytest.raises(ValueError, match="eigenvalue_floor"):
        metric_from_data(MaterialDataSet(e, e), eigenvalue_floor=0.0)


def test_metric_from_data_beats_a_wrong_guess():
    """Data from a transversely isotropic law (E_z = 2.5 E_x) with 2 % stress noise, N = 3000;
    the plain scheme with the isotropic guess against the metrics estimated from the data:
    stress error at most 0.5x, global distance at most 0.7x, iterations no more (measured
    0.70 -> 0.23, 0.49 -> 0.28, 11 -> 7). The displacement error is not better here (0.008 ->
    0.05; see docs/benchmarks.md)."""
    box = Box(transversely_isotropic_stiffness(E, 2.5 * E, NU, 30.0))
    data = box.data(3000, 0, noise=0.02)
    pb, s, guess = _run(box, data)
    ref = box.errors(pb, s)
    for method in ("lstsq", "covariance"):
        m = metric_from_data(data, method)
        assert np.abs(m.C - box.C).max() < 0.02 * box.C.max()
        pb, s, info = _run(box, data, m)
        err = box.errors(pb, s)
        assert err[1] <= 0.5 * ref[1]
        assert info.global_distance <= 0.7 * guess.global_distance
        assert info.iterations <= guess.iterations


# ---------------------------------------------------------------------- convex combinations
def _kkt_violation(A: np.ndarray, w: np.ndarray, valid: np.ndarray) -> float:
    """Largest violation of the simplex KKT conditions, relative to max |a_i|^2."""
    G = np.einsum("mid,mjd->mij", A, A)
    g = np.einsum("mij,mj->mi", G, w)
    nu = (w * g).sum(axis=1, keepdims=True)
    scale = np.einsum("mii->mi", G).max(axis=1, keepdims=True)
    dual = np.where(valid, np.minimum(g - nu, 0.0), 0.0)           # (G w)_i >= nu for all i
    slack = np.where(w > 1e-12, np.abs(g - nu), 0.0)               # = nu on the support
    return float(max(np.abs(dual / scale).max(), (slack / scale).max()))


def test_simplex_least_squares_is_exact():
    """Random problems (general, degenerate like elastic data, with invalid candidates and
    warm starts): feasible weights meeting the KKT conditions to the ridge (2 x RIDGE), and
    objectives equal to SLSQP's to 1e-8 on a sample."""
    rng = np.random.default_rng(0)
    M, k = 3000, 10
    A = rng.normal(size=(M, k, 12)) + rng.normal(size=(M, 1, 12))
    B = rng.normal(size=(M, k, 6))
    cases = [(A, np.ones((M, k), bool), None),
             (np.concatenate([B, B], axis=2) - 0.3 * rng.normal(size=(M, 1, 12)), np.ones((M, k), bool), None)]
    valid = rng.random((M, k)) < 0.7
    valid[:, 0] = True
    start = rng.random((M, k)) * valid
    cases.append((A, valid, start / start.sum(axis=1, keepdims=True)))
    for A_, valid_, start_ in cases:
        w, unfinished = simplex_least_squares(A_, valid_, start_)
        assert not unfinished.any()
        assert w.min() >= 0 and np.abs(w.sum(axis=1) - 1).max() < 1e-12 and not w[~valid_].any()
        assert _kkt_violation(A_, w, valid_) < 2 * RIDGE
        for m in range(10):
            G = A_[m][valid_[m]] @ A_[m][valid_[m]].T
            r = minimize(lambda x: x @ G @ x, np.full(len(G), 1 / len(G)), jac=lambda x: 2 * G @ x,
                         bounds=[(0, None)] * len(G), constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1}],
                         method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000})
            f = float(np.sum((w[m] @ A_[m]) ** 2))
            assert f <= r.fun + 1e-8 * np.trace(G)


def test_simplex_combination_reads_the_candidates_in_place():
    """simplex_combination(points, cand, z) (the admissible search's form: candidates as
    indices, repeated across problems) solves the same problems as simplex_least_squares on
    the gathered differences points[cand] - z, to round-off, with the same warm starts."""
    rng = np.random.default_rng(5)
    points, M, k = rng.normal(size=(500, 12)), 800, 12
    cand = rng.integers(0, len(points), size=(M, k))
    z = points[cand[:, 0]] + 0.3 * rng.normal(size=(M, 12))
    valid = rng.random((M, k)) < 0.8
    valid[:, 0] = True
    start = rng.random((M, k)) * valid
    start /= start.sum(axis=1, keepdims=True)
    w, unfinished = simplex_combination(points, cand, z, valid, start)
    w_ref, _ = simplex_least_squares(points[cand] - z[:, None, :], valid, start)
    assert not unfinished.any() and not w[~valid].any()
    f = ((np.einsum("mk,mkd->md", w, points[cand]) - z) ** 2).sum(axis=1)
    f_ref = ((np.einsum("mk,mkd->md", w_ref, points[cand]) - z) ** 2).sum(axis=1)
    assert np.allclose(f, f_ref, rtol=1e-9, atol=1e-12)
    assert _kkt_violation(points[cand] - z[:, None, :], w, valid) < 2 * RIDGE
    # indices are read unchecked by the compiled loop: the wrapper refuses bad ones by name
    with pytest.raises(ValueError, match="must index the 500 points"):
        simplex_combination(points, np.where(cand == cand.max(), len(points), cand), z, valid, start)
    with pytest.raises(ValueError, match="z must be"):
        simplex_combination(points, cand, z[:-1], valid, start)


def test_compile_kernels_compiles_every_loop():
    """ddfenics.jit.compile_kernels leaves every numba loop of the package compiled (a loop it
    missed would compile inside the first timed DD run instead). In a fresh interpreter, so
    that no other test has compiled them first."""
    script = """
import importlib, numba
from ddfenics.jit import compile_kernels
assert compile_kernels() > 0
loops = [o for m in ("convex", "candidates", "admissible", "admissible_sets")
         for o in vars(importlib.import_module("ddfenics.method." + m)).values()
         if isinstance(o, numba.core.registry.CPUDispatcher)]
called = {"_simplex_rows", "_recall_rows", "_keep_rows", "_admissible_rows", "_admissible_block", "_row_distances",
          "_block_followers", "_pairs_within", "_path_followers",
          "_first_admissible", "_hull_candidates", "_heaviest", "_within_rows", "_largest_fall",
          "_append", "_nearest_listed"}                                              # from Python
inner = {"_cholesky", "_solve", "_transition"}                                                         # from those only
assert {o.__name__ for o in loops} == called | inner, [o.__name__ for o in loops]  # new loop: add it
missed = [o.__name__ for o in loops if o.__name__ in called and not o.signatures]
assert not missed, missed
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]


def test_local_convex_search_lowers_the_error(box):
    """k = 8, N = 3000, data seeds 0-2: mean displacement and stress errors at most 0.3x the
    plain scheme's (measured about 0.12x and 0.15x; linear elastic data are the best case: a
    convex combination of data points stays on the linear data manifold). The material state
    is a convex combination (weights >= 0, summing to 1) of its data points, z = P_C(y) and
    the reported distance is d(z, y)."""
    out = {"plain": [], "convex": []}
    for seed in range(3):
        data = box.data(3000, seed)
        pb, s, _ = _run(box, data)
        out["plain"].append(box.errors(pb, s))
        pb, s, info = _run(box, data, problem_kw={"local_convex": LocalConvex(8)})
        out["convex"].append(box.errors(pb, s))
        _check_consistent_pair(pb, s, info)
        st = s.state
        assert st.weights.min() >= 0 and np.allclose(st.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)
        assert np.allclose(s.eps_star, np.einsum("mk,mkc->mc", st.weights, data.strain[st.neighbours]), atol=1e-14)
        assert np.allclose(s.sig_star, np.einsum("mk,mkc->mc", st.weights, data.stress[st.neighbours]), atol=1e-12)
        assert np.array_equal(s.index, st.neighbours[np.arange(pb.points.M), st.weights.argmax(axis=1)])
        assert (st.weights > 0).sum(axis=1).max() > 1   # combinations, not single data points
    plain, convex = np.mean(out["plain"], axis=0), np.mean(out["convex"], axis=0)
    print(f"\nplain u/sig error {plain}, local convex k=8 {convex}")
    assert convex[0] <= 0.3 * plain[0] and convex[1] <= 0.3 * plain[1]


def test_local_convex_state_tolerance_and_later_steps(box):
    """A looser state tolerance stops earlier; the second step starts from the first one's
    combinations and needs fewer iterations; the global distance never increases along a plain
    iteration (checked step by step through max_iterations)."""
    data = box.data(3000, 1)
    its = {}
    for tol in (1e-4, 1e-7):
        _, s, info = _run(box, data, problem_kw={"local_convex": LocalConvex(8, tolerance=tol)})
        its[tol] = info.iterations
        again = s.solve_step(1.0)
        assert again.converged and again.iterations < info.iterations
    assert its[1e-4] < its[1e-7]
    pb = box.problem(data, local_convex=LocalConvex(8))
    dist = []
    for n in (1, 2, 4, 8, 16):
        s = DDSolver(pb, max_iterations=n)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            dist.append(s.solve_step(1.0).global_distance)
    assert all(b <= a * (1 + 1e-12) for a, b in zip(dist, dist[1:]))


# ---------------------------------------------------------------------- restarts
def test_restarts_keep_the_lowest_global_distance(box):
    """restarts=4: the step reports the start of lowest global distance, and its state is that
    of a single run from the winning seed (same assignment, same displacement)."""
    data = box.data(300, 2)
    pb, s, info = _run(box, data, restarts=4, seed=10)
    assert len(info.restarts) == 4
    d = [g for _, g in info.restarts]
    best = int(np.argmin(d))
    assert info.global_distance == min(d) and info.iterations == info.restarts[best][0]
    pb1, s1, info1 = _run(box, data, seed=10 + best)
    assert np.array_equal(s.index, s1.index) and info1.global_distance == info.global_distance
    assert np.allclose(pb.constraint.u.x.array, pb1.constraint.u.x.array, rtol=0, atol=1e-14)
    _check_consistent_pair(pb, s, info)
    # later steps start from the kept assignment: one iteration, no restart
    later = s.solve_step(1.0)
    assert later.iterations == 1 and later.restarts == []


def test_variant_options_are_checked(box):
    data = box.data(50, 0)
    pb = box.problem(data)
    with pytest.raises(ValueError, match="unknown update 'fast'"):
        DDSolver(pb, update="fast")
    with pytest.raises(ValueError, match="restarts must be an integer >= 1"):
        DDSolver(pb, restarts=0)
    with pytest.raises(ValueError, match="restarts=3 needs initial='random'"):
        DDSolver(pb, restarts=3, initial="elastic")
    with pytest.raises(ValueError, match="tolerance must lie in"):
        LocalConvex(8, tolerance=0.0)
    with pytest.raises(ValueError, match="k must lie in"):
        LocalConvex(1)
    for bad in (-0.5, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="distance_fraction must be finite and >= 0"):
            LocalConvex(8, distance_fraction=bad)
    # the radius a state must move: the larger of the two rules
    assert LocalConvex(8, tolerance=1e-3).radius(lambda: 2.0, lambda: 0.5) == pytest.approx(2e-3)
    assert LocalConvex(8, tolerance=1e-3, distance_fraction=1.0).radius(lambda: 2.0, lambda: 0.5) == pytest.approx(0.5)
    assert LocalConvex(8, tolerance=1e-3, distance_fraction=1.0).radius(lambda: 2.0, lambda: 1e-4) == pytest.approx(2e-3)
    with pytest.raises(TypeError, match="local_convex must be a ddfenics.method.convex.LocalConvex"):
        box.problem(data, local_convex=8)
    hist = MaterialDataSet(data.strain, data.stress, np.zeros(50), np.zeros(50))
    pb = box.problem(hist, local_convex=LocalConvex(4), history=Admissibility(), initial_state=[0])
    assert pb.projection.local_convex == LocalConvex(4)   # history data: admissible states interpolated


@pytest.mark.mpi
def test_variants_agree_on_one_and_two_ranks(tmp_path):
    """Accelerated update with 3 restarts, and the local convex search, on a box with a platen
    switching from force to displacement control: serial and 2-rank runs agree."""
    if not MPIEXEC.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(HERE), str(HERE.parent)])}
    out = {}
    for n in (1, 2):
        path = tmp_path / f"ranks{n}.npz"
        cmd = [str(MPIEXEC), "-n", str(n), sys.executable, str(HERE / "mpi_variants_case.py"), str(path)]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
        out[n] = np.load(path)
    a, b = out[1], out[2]
    for key in a.files:
        if key.endswith("iterations") or key.endswith("index"):
            assert np.array_equal(a[key], b[key]), key
        else:
            assert np.allclose(a[key], b[key], rtol=1e-9, atol=1e-12 * np.abs(a[key]).max()), key
