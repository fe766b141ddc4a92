"""History-dependent DD under unloading and reloading (paper §2.2, Fig. 2), against Newton FE.

A unit block with a weaker inclusion, J2 plasticity with linear isotropic and kinematic
hardening (:class:`ddfenics.materials.j2.J2Plasticity`), the bottom clamped and the top
sheared: loaded into plasticity in 4 steps, unloaded elastically to 40 % in 2, reloaded to
the old peak in 2 (every point back at its peak state: a closed elastic loop) and past it in
2. The reference is :class:`ddfenics.materials.fe.ConstitutiveFE` with the same models; the
data are ideal (:func:`ddfenics.materials.ideal_data.strain_path_data`), the models'
responses along all or some of the Gauss points' own FE strain paths (bench/dd_cyclic.py
is the full benchmark).
"""

import warnings

import numpy as np
import pytest
from dolfinx import fem
from mpi4py import MPI

import ddfenics as dd
from ddfenics.materials.fe import ConstitutiveFE, NewtonConvergenceError
from ddfenics.materials.ideal_data import global_strain_paths, strain_path_data
from ddfenics.method.admissible import AdmissibleProjection
from ddfenics.materials import isotropic_stress
from ddfenics.materials.j2 import J2Plasticity
import ddfenics.solve.solver as solver_module
from ddfenics.solve.solver import ConvergenceWarning
from meshes import create_box
from meshes.tags import BOTTOM, TOP

PEAK = 3e-3
PROGRAMME = np.concatenate([np.linspace(0, PEAK, 5)[1:], [0.7 * PEAK, 0.4 * PEAK, 0.7 * PEAK, PEAK],
                            [1.15 * PEAK, 1.3 * PEAK]])
TIMES = np.arange(1.0, len(PROGRAMME) + 1)
MODELS = [J2Plasticity(yield_stress=250.0, isotropic_hardening=2e3, kinematic_hardening=8e3),
          J2Plasticity(yield_stress=150.0, isotropic_hardening=2e3, kinematic_hardening=8e3)]
METRIC = dd.Metric(MODELS[0].elastic_stiffness(6))
#: the old peak is step 8 (index 7); steps 5-8 are elastic in the FE solution
PAST_PEAK = slice(8, None)


def _shear(t: float) -> float:
    return float(np.interp(t, np.concatenate([[0.0], TIMES]), np.concatenate([[0.0], PROGRAMME])))


@pytest.fixture(scope="module")
def block():
    return _block()


def _block():
    """(V, facet tags, cell tags, the FE strain paths (points, steps, 6) and regions of all
    ranks' points in the global order, this rank's FE stresses per step)."""
    msh, _, ft = create_box(MPI.COMM_WORLD, lx=1.0, ly=1.0, lz=1.0, nx=4, ny=4, nz=4)
    ct = dd.tag_cells(msh, {2: lambda x: (np.abs(x[0]) < 0.25) & (np.abs(x[1]) < 0.25) & (np.abs(x[2] - 0.5) < 0.25)},
                      default=1)
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    pb0 = _problem(V, ft, ct, [dd.MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))] * 2)
    fe = ConstitutiveFE.from_problem(pb0, MODELS)
    strains, stresses, dissipation = [], [], []
    for t in TIMES:
        fe.solve(t)
        strains.append(fe.strain.copy())
        stresses.append(fe.stress.copy())
        dissipation.append(pb0.points.integral(fe.dissipation))
    D = np.array(dissipation)
    assert D[3] > 0 and np.allclose(D[4:8], D[3], rtol=1e-9, atol=0), "steps 5-8 are elastic"
    paths, region = global_strain_paths(pb0.points, strains)   # all ranks' points, global order
    return V, ft, ct, paths, stresses, region


def _problem(V, ft, ct, sets, **kw) -> dd.DDProblem:
    regions = [dd.Region(ds, METRIC, tag=tag, name=name) for ds, tag, name in zip(sets, (1, 2), ("outside", "inside"))]
    return dd.DDProblem(V, regions, [dd.Dirichlet(BOTTOM, 0.0), dd.Dirichlet(TOP, _shear, component=0),
                                     dd.Dirichlet(TOP, 0.0, component=1), dd.Dirichlet(TOP, 0.0, component=2)],
                        facet_tags=ft, cell_tags=ct, initial_state=[0, 0], **({"history": dd.Admissibility()} | kw))


def _run(block, fraction: float, problem_kw=None, solver_kw=None, *, near_copies: int = 0, n_steps: int | None = None,
         noise: float = 1e-8):
    """(stress errors per step, StepInfo per step, dissipation of the material states per
    step (M,) with the initial states first, caught warnings). ``near_copies``: that many
    copies of the data whose stresses differ by ``noise`` relative (as paths that run side by
    side give; 0: twins, as mirror-symmetric points give), each a path of its own;
    ``n_steps``: the first steps only."""
    V, ft, ct, paths, stresses, region = block   # paths and regions of all ranks' points
    sets = []
    rng = np.random.default_rng(3)
    for r in (0, 1):
        own = paths[region == r]
        n_paths = max(1, int(round(fraction * len(own))))
        ds = base = strain_path_data(MODELS[r], own, np.zeros(6), n_paths * (len(TIMES) + 1), seed=r)
        for c in range(near_copies):
            sig = base.stress * (1.0 + noise * rng.standard_normal(base.stress.shape))
            ds = ds.appended(base.strain, sig, base.free_energy, base.dissipation,
                             base.path_id + (c + 1) * (base.path_id.max() + 1), base.step)
        sets.append(ds)
    pb = _problem(V, ft, ct, sets, **(problem_kw or {}))
    solver = dd.DDSolver(pb, **(solver_kw or {}))
    errors, infos = [], []
    D = [pb.projection.energies(pb.projection.from_index(np.zeros(pb.points.M, dtype=np.int64)))[1]]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for t, ref in zip(TIMES[:n_steps], stresses):
            infos.append(solver.solve_step(t))
            errors.append(dd.relative_l2_point_error(pb, solver.sig, ref))
            D.append(pb.projection.energies(solver.state)[1])
    return np.array(errors), infos, np.array(D), caught


def test_a_state_after_a_closed_loop_continues_its_own_history(block):
    """With every point's own path in the data, the defaults reproduce FE at every step to
    1e-3, past the old peak included. After the closed elastic loop each point's state
    equals its peak state, a state with two successors on its own path (the unloading step
    and the reloading step past the peak); the committed state continues its own history,
    the later visit (before the fix: 0.048 from the first step past the peak, the inclusion
    back on the unloading branch)."""
    errors, infos, _, caught = _run(block, 1.0)
    assert np.all(errors < 1e-3), errors
    assert errors[PAST_PEAK].max() < 1e-6, errors
    assert all(i.converged for i in infos) and not caught


def test_twin_paths_through_a_closed_loop(block):
    """Every path twice (two points with the same history, as symmetric points have): each
    state is shared by two paths, and the peak state by two visits of each. The prediction
    at a shared state takes the successors of the visits that continue the points' history,
    so the unloading starts on the unloading branch: FE to 1e-10 at every step (before the
    fix: the successors of the later visits, past the peak, were candidates too, and the
    paper mesh's block, whose symmetric points are such twins, was 5e-3 off during the
    unloading)."""
    errors, infos, _, _ = _run(block, 1.0, near_copies=1, noise=0.0)
    assert np.all(errors < 1e-10), errors
    assert all(i.converged for i in infos)


def test_a_shared_state_predicts_the_successor_of_the_continuing_visit():
    """Two twin paths (the same states, two path ids) load to a peak, unload, reload to the
    same peak and go on. A point committed at the first visit of the peak is at a state of
    two paths, visited twice by each: the prediction takes the successors of the visits that
    continue its history (the unloading), even when the mechanical state lies nearer the
    successor of the later visit (past the peak); before the fix that one was a candidate."""
    model = MODELS[0]
    s = np.concatenate([np.linspace(0, 1, 5), [0.6, 0.2, 0.6, 1.0, 1.2, 1.4]]) * 3e-3
    path = np.outer(s, [0, 0, 0, 0, 1, 0])                       # simple shear, Mandel xz
    one = strain_path_data(model, path[None], np.zeros(6), len(s) + 1)
    twins = one.appended(one.strain, one.stress, one.free_energy, one.dissipation, one.path_id, one.step)
    proj = AdmissibleProjection([dd.Region(twins, METRIC)], np.zeros(2, dtype=int), np.zeros(2, dtype=int),
                                dd.Admissibility())
    peak = np.flatnonzero((twins.path_id == twins.path_id[0]) & (twins.step == 5))[0]
    past = np.flatnonzero((twins.path_id == twins.path_id[0]) & (twins.step == 10))[0]
    assert np.allclose(twins.stress[peak], twins.stress[past - 1])       # the peak is visited twice
    committed = proj.from_index(np.full(2, peak))
    beyond = (np.tile(twins.strain[past], (2, 1)), np.tile(twins.stress[past], (2, 1)))
    predicted = proj.predict(committed, lambda: beyond)
    assert np.all(twins.step[predicted.index] == 6), twins.step[predicted.index]


@pytest.mark.parametrize("configuration", ["nearest", pytest.param("interpolated", marks=pytest.mark.slow)])
def test_dissipation_never_decreases_at_any_material_point(block, configuration):   # interpolated: 8 s, test-all
    """eq. (17): D never decreases along a point's material states, for nearest data points
    and for interpolated states, whose combination must itself be admissible (before the
    fix: every run with interpolated states had point-steps where D fell)."""
    kw = ({}, {}) if configuration == "nearest" else \
        ({"local_convex": dd.history_interpolation(8)}, {"update": "accelerated"})
    _, _, D, _ = _run(block, 0.3, *kw)
    tol = 1e-12 * np.abs(D).max()
    assert D.max() > 0
    assert np.count_nonzero(np.diff(D, axis=0) < -tol) == 0


@pytest.mark.slow   # 8 s (make test-all): its capped run takes 200 iterations a step
def test_steps_end_when_only_near_ties_move(block, monkeypatch):
    """30 % of the paths and three copies of them whose stresses differ by 1e-8, plain updates
    (the accelerated update falls back to them): every step ends well before the iteration limit, where the iteration capped at 200 iterations ends
    (global distance and stress error to 1e-8 over the loading steps); before the fix every
    step hit the cap, 20 to 330 points hopping between the copies while the global distance
    stayed constant to 11 digits. (With the transition scale of eq. 16: with the dissipation
    scale, the nearest-point default, these copies do not hop.)"""
    # one pass a step (crowded_metric_scale=1): the rule under test ends a pass, and a capped
    # crowded step would spend its cap over two passes
    plain = {"update": "plain", "crowded_metric_scale": 1.0}
    transition = {"history": dd.Admissibility(scale="transition")}
    errors, infos, _, caught = _run(block, 0.3, transition, plain, near_copies=3, n_steps=4)
    assert all(i.converged for i in infos) and not [w for w in caught if w.category is ConvergenceWarning]
    assert max(i.iterations for i in infos) <= 30, [i.iterations for i in infos]
    monkeypatch.setattr(solver_module, "STALL", 10**9)
    capped_errors, capped, _, caught = _run(block, 0.3, transition, plain, near_copies=3, n_steps=4)
    assert all(i.iterations == 200 and not i.converged for i in capped)   # the hopping goes on
    gd, gd_capped = (np.array([i.global_distance for i in x]) for x in (infos, capped))
    assert np.allclose(gd, gd_capped, rtol=1e-3, atol=0) and np.allclose(errors, capped_errors, rtol=1e-2, atol=0)


def test_no_spurious_dissipation_while_fe_unloads_elastically(block):
    """30 % of the paths: while FE unloads and reloads elastically (steps 5-8), the DD states
    (nearest admissible points) add at most 0.5 % of the D at the peak (0.11 % measured); with
    the transition scale of eq. (16) points unload onto neighbouring paths of higher D, which
    the balance admits within tau_E of the elastic energy moved: 1.2 % (the block's points
    are of equal volume, so sums over the points are the integrals' proportions)."""
    _, _, D, _ = _run(block, 0.3)
    _, _, D_transition, _ = _run(block, 0.3, {"history": dd.Admissibility(scale="transition")})
    added, added_transition = ((d[8].sum() - d[4].sum()) / d[4].sum() for d in (D, D_transition))
    assert 0 <= added <= 5e-3 and added_transition > 1e-2, (added, added_transition)


def test_the_error_falls_as_the_data_grow(block):
    """The final stress error falls strictly from 10 % to 30 % to 100 % of the paths."""
    finals = [_run(block, f)[0][-1] for f in (0.1, 0.3, 1.0)]
    assert finals[0] > finals[1] > finals[2], finals


@pytest.mark.mpi
@pytest.mark.slow   # 8 s each (make test-all); tests/test_mpi.py and test_variants.py run MPI agreement in make test
@pytest.mark.parametrize("geometry", ["block", "band", "block-interpolated", "plate"])
def test_two_ranks_give_the_serial_answer(tmp_path, geometry):
    """Issue 37: the defaults under mpiexec -n 2, 30 % of the paths (the data drawn from all
    ranks' paths in the global order; the shared-state prediction from global means, ties to
    the lowest index): the same iterations and data indices at every step as in one process,
    global distances and reactions to 1e-10 (1e-9). The J2 block, and the band cylinder loaded and
    reversed, whose data (from the FE paths of each partition) differ by round-off: a
    transition whose D falls by round-off was admissible on one partition and not on the
    other (iterations 12 against 13 at step 7) until the second law allowed round-off. And the
    block with interpolated states (k = 8, accelerated), whose combinations' second law
    dropped its constraint where round-off put every candidate below D_n, on one partition
    and not on the other, until the floor allowed D_n its round-off. And the plane-strain
    plate (tests/test_plane_strain_history.py)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from ddfenics.output.results import DDResults

    here = Path(__file__).parent
    mpiexec = Path(sys.executable).parent / "mpiexec"
    if not mpiexec.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(here), str(here.parent)])}
    for n in (1, 2):
        p = subprocess.run([str(mpiexec), "-n", str(n), sys.executable, str(here / "mpi_cyclic_case.py"),
                            str(tmp_path / f"{n}.h5"), geometry], env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
    a, b = DDResults(tmp_path / "1.h5"), DDResults(tmp_path / "2.h5")
    assert a.complete and b.complete and a.n_steps == b.n_steps
    assert np.array_equal(a.iterations, b.iterations)
    # (a global distance of round-off, 1e-15 at the band's elastic first step, agrees below 1e-12)
    assert np.allclose(a.global_distance, b.global_distance, rtol=1e-10, atol=1e-12)
    assert np.allclose(a.reactions, b.reactions, rtol=1e-9, atol=1e-9)
    assert np.array_equal(a.field("index"), b.field("index"))


def _band_reversal():
    """The band cylinder of bench/dd_cyclic.py (coarse mesh) compressed to 2 % axial strain in
    6 steps and reversed towards extension: step 8 reverses the loading in one plastic step,
    step 9 enters extension, where the sand reaches the cone's apex."""
    from ddfenics.materials import DruckerPrager
    from ddfenics.cases.triaxial_loading import rigid_body_pins
    from meshes import BandSpec, create_cylinder
    from meshes.tags import BAND, LATERAL, OUTSIDE

    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=0.3, h_z=0.28, band=BandSpec())
    prog = np.concatenate([np.linspace(0.0, 0.02, 7)[1:], np.linspace(0.02, -0.002, 9)[1:5]])
    times = np.arange(1.0, len(prog) + 1)

    def strain(t):
        return float(np.interp(t, np.concatenate([[0.0], times]), np.concatenate([[0.0], prog])))

    def models(refine=True):
        return [DruckerPrager(friction_angle=35.0, refine=refine), DruckerPrager(friction_angle=30.0, refine=refine)]

    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    metric = dd.Metric(models()[0].elastic_stiffness(6))

    def problem(sets):
        regions = [dd.Region(ds, metric, tag=t, name=n) for ds, t, n in zip(sets, (OUTSIDE, BAND), ("outside", "inside"))]
        return dd.DDProblem(V, regions, [dd.Dirichlet(BOTTOM, 0.0, component=2),
                                         dd.Dirichlet(TOP, lambda t: -2.3 * strain(t), component=2), *rigid_body_pins()],
                            [dd.Pressure(LATERAL, 100.0)], facet_tags=ft, cell_tags=ct, history=dd.Admissibility(),
                            initial_state=[0, 0])
    return times, models, problem


def test_a_load_reversal_is_exact_with_every_path_and_never_lowers_d():
    """Step 8 reverses in one plastic step, whose mid-point dissipation (eq. 16) falls unless
    the model refines it; step 9 stalls full Newton updates (residual 0.92 after 40
    iterations) unless they are backtracked. With both, the FE solution needs no halving, D
    never falls, and DD on the responses along every point's own path is exact at every step."""
    times, models, problem = _band_reversal()
    dummy = dd.MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))
    pb0 = problem([dummy, dummy])
    sig0 = isotropic_stress(100.0)
    with pytest.raises(NewtonConvergenceError, match="t = 8 -> 9"):
        stalled = ConstitutiveFE.from_problem(pb0, models(), initial_stress=sig0, line_search=0, max_iterations=40)
        for t in times:
            stalled.solve(t)
    single = ConstitutiveFE.from_problem(pb0, models(refine=False), initial_stress=sig0)
    fe = ConstitutiveFE.from_problem(pb0, models(), initial_stress=sig0)
    strains, stresses, D, D_single = [], [], [fe.dissipation], [single.dissipation]
    for t in times:
        assert fe.solve(t).halvings == 0
        single.solve(t)
        strains.append(fe.strain - fe.initial_strain)
        stresses.append(fe.stress)
        D.append(fe.dissipation)
        D_single.append(single.dissipation)
    assert (np.diff(D_single, axis=0) < -1e-12 * np.max(D_single)).sum() > 50    # without refinement
    assert np.all(np.diff(D, axis=0) >= 0)
    paths, region = global_strain_paths(pb0.points, strains)
    sets = [strain_path_data(models()[r], paths[region == r], sig0, int((region == r).sum()) * (len(times) + 1))
            for r in (0, 1)]
    pb = problem(sets)
    solver = dd.DDSolver(pb)
    D_dd = [pb.projection.energies(pb.projection.from_index(np.zeros(pb.points.M, dtype=np.int64)))[1]]
    for t, ref in zip(times, stresses):
        assert solver.solve_step(t).converged
        assert dd.relative_l2_point_error(pb, solver.sig, ref) <= 1e-9
        D_dd.append(pb.projection.energies(solver.state)[1])
    assert np.all(np.diff(D_dd, axis=0) >= -1e-12 * np.max(D_dd))


def test_revisits_are_the_pairs_of_one_path_at_one_state():
    """admissible._revisits against all pairs by brute force: paths with closed elastic loops
    (revisits), stretches of constant D longer than REVISIT_RUN (the tree branch) and paths
    that cross one another's states (never pairs)."""
    from ddfenics.method.admissible import REVISIT_RUN, _revisits
    from ddfenics.method.states import StateKey

    rng = np.random.default_rng(5)
    rows = []
    for p in range(40):
        n_steps = 2 * REVISIT_RUN if p % 10 == 0 else 12
        eps = np.cumsum(rng.normal(0, 1e-3, (n_steps, 6)), axis=0)
        D = np.repeat(np.cumsum(rng.random(n_steps // 4)), 4)[:n_steps] * (p % 10 != 0)
        if p % 3 == 0:   # a closed loop: step 5 back at step 2's state, same D
            eps[5], D[3:6] = eps[2], D[2]
        if p % 7 == 1:   # another path's state (a crossing, not a revisit)
            eps[4], D[4] = rows[-1][0][4], rows[-1][2][4]
        rows.append((eps, eps * 2e5, D, np.full(n_steps, p), np.arange(n_steps)))
    eps, sig, D, pid, step = (np.concatenate([r[i] for r in rows]) for i in range(5))
    ds = dd.MaterialDataSet(eps, sig, 0.5 * (eps * sig).sum(axis=1), D, pid, step)
    key = StateKey.of(ds, METRIC).of_dataset(ds, slice(None))
    radius = 1e-6 * np.sqrt((key**2).sum(axis=1).mean())
    a, b = _revisits(ds, key, radius)
    i, j = np.triu_indices(len(ds), 1)
    near = ((key[i] - key[j]) ** 2).sum(axis=1) <= radius**2
    same = (pid[i] == pid[j]) & (np.abs(D[i] - D[j]) <= 1e-12 * np.abs(D).max())
    want = {(x, y) for x, y in zip(i[near & same], j[near & same])}
    want |= {(y, x) for x, y in want}
    assert len(want) >= 2 * 14 and set(zip(a.tolist(), b.tolist())) == want
    assert np.all(np.diff(a) >= 0)
