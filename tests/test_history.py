"""History-dependent DD (paper §2.2): the admissible set of eq. (16)-(17), load-unload-reload."""

import numpy as np
import pytest

from support import BOTTOM, LATERAL, TOP, tagged_box, vector_space

from ddfenics.method import admissible, admissible_sets
from ddfenics.method.admissible import Admissibility, AdmissibleProjection, StateColumns
from ddfenics.fem.bcs import Dirichlet, Pressure
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.data.loading_path import LoadingPath
from ddfenics.materials import DruckerPrager, DruckerPragerOracle
from ddfenics.materials.driver import isotropic_stress
from ddfenics.method.metric import Metric
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from ddfenics.data.response import ResponsePath
from ddfenics.output.results import DDResults
from ddfenics.solve.run import run_dd
from ddfenics.sampling.expansion import expand
from ddfenics.sampling.experiments import control_mask
from ddfenics.solve.solver import DDSolver
from ddfenics.cases.triaxial_loading import rigid_body_pins

P0, H = 100.0, 2.3
MODEL = DruckerPrager()
METRIC = Metric(MODEL.elastic_stiffness(6))
ORACLE = DruckerPragerOracle(MODEL, initial_stress=isotropic_stress(P0))
TRIAXIAL = control_mask("zz")
DE = 5e-4  # data resolution in eps_zz


def _path(deps_zz):
    inc = np.zeros((len(deps_zz), 6))
    inc[:, 2] = deps_zz
    return LoadingPath(inc, TRIAXIAL)


def _data():
    """Drained triaxial responses: monotonic to 4 %, and three load-unload-reload cycles."""
    paths = [np.full(80, -DE)]
    for j in (1, 2, 3):
        paths.append(np.concatenate([np.full(20 * j, -DE), np.full(10, DE), np.full(20, -DE)]))
    responses = [ORACLE.run(_path(p)) for p in paths]
    first = responses[0]
    ds = MaterialDataSet(first.strain, first.stress, first.free_energy, first.dissipation, np.zeros(first.n_states),
                         np.arange(first.n_states))
    for k, r in enumerate(responses[1:], start=1):
        ds = ds.appended(r.strain, r.stress, r.free_energy, r.dissipation, np.zeros(r.n_states), np.arange(r.n_states),
                         source="drucker_prager", path=k)
    return ds


@pytest.mark.parametrize("mode", ["balance", "second_law"])
@pytest.mark.parametrize("scale", ["transition", "state"])
def test_admissible_candidates_match_the_broadcasting_rule(mode, scale):
    """Admissibility.admissible_candidates (candidates as indices into the data set, as the
    constrained search has them) gives the same answer as Admissibility.admissible on the
    gathered candidates, broadcast (n, 1) against (n, k), on transitions whose energy
    residuals straddle the tolerance."""
    rng = np.random.default_rng(7)
    n, k, N = 300, 24, 2000
    strain, stress = rng.normal(size=(N, 6)), rng.normal(size=(N, 6))
    free_energy, dissipation = rng.normal(size=N), np.abs(rng.normal(size=N))
    ds = MaterialDataSet(strain, stress, free_energy=free_energy, dissipation=dissipation)
    e_n, s_n = rng.normal(size=(n, 6)), rng.normal(size=(n, 6))
    A_n, D_n = rng.normal(size=n), np.abs(rng.normal(size=n))
    cand = rng.integers(0, N, size=(n, k))
    rule = Admissibility(mode, energy_tolerance=1.0, scale=scale)   # about half the transitions admissible
    want = rule.admissible(e_n[:, None], s_n[:, None], A_n[:, None], D_n[:, None], ds.strain[cand],
                           ds.stress[cand], ds.free_energy[cand], ds.dissipation[cand], 1e-9)
    got = rule.admissible_candidates(e_n, s_n, A_n, D_n, ds, cand, 1e-9)
    assert 0.2 < want.mean() < 0.8
    assert np.array_equal(got, want)
    # a block of candidates shared by every row (the listing of admissible sets)
    block = rng.choice(N, size=500, replace=False)
    want = rule.admissible(e_n[:, None], s_n[:, None], A_n[:, None], D_n[:, None], ds.strain[block][None],
                           ds.stress[block][None], ds.free_energy[block][None], ds.dissipation[block][None], 1e-9)
    assert 0.2 < want.mean() < 0.8
    columns = StateColumns.of(ds, block)
    assert np.array_equal(rule.admissible_block(e_n, s_n, A_n, D_n, columns, 1e-9), want)
    assert np.array_equal(rule.admissible_block(e_n, s_n, A_n, D_n, columns, 1e-9, start=120), want[:, 120:])
    with pytest.raises(ValueError, match="must index the 2000 data points"):
        rule.admissible_candidates(e_n, s_n, A_n, D_n, ds, cand - 1, 1e-9)


def test_admissibility_rules():
    rule = Admissibility()
    e0, s0 = np.zeros(6), isotropic_stress(P0)
    # elastic step (no dissipation, balance exact), unloading onto a less dissipated state, jump
    de = np.array([0, 0, -1e-3, 0, 0, 0])
    C = METRIC.C
    s1 = s0 + C @ de
    A0 = 0.5 * s0 @ np.linalg.solve(C, s0)
    A1 = A0 + 0.5 * (s0 + s1) @ de
    ok = lambda e, s, A, D, mode="balance", An=A0, Dn=0.0: bool(Admissibility(mode).admissible(
        e0, s0, np.array(An), np.array(Dn), e, s, np.array(A), np.array(D), 1e-12))
    assert ok(de, s1, A1, 0.0)                                # elastic: balance exact
    assert ok(e0, s0, A0, 0.0)                                # staying is admissible
    assert not ok(de, s1, A1, 0.0, Dn=1.0)                    # dissipation would decrease
    # a D below D_n by round-off (data of another partition, issue 37) is no decrease; by 1e-9, it is
    assert ok(de, s1, A1, 1.0 - 1e-15, Dn=1.0) and not ok(de, s1, A1, 1.0 - 1e-9, Dn=1.0)
    assert not ok(de, s1, A1 - 0.5, 0.0)                      # creates 0.5 of dissipation it does not record
    assert ok(de, s1, A1 - 0.5, 0.5)                          # ... unless it records it
    assert ok(de, s1, A1 - 0.5, 0.0, mode="second_law")       # relaxed: any non-negative dissipation
    assert not ok(de, s1, A1 + 0.5, 0.0, mode="second_law")   # ... but no energy creation
    with pytest.raises(ValueError, match="mode"):
        Admissibility("strict")
    assert rule.energy_tolerance > 0


@pytest.mark.parametrize("scale, ratio", [("transition", -0.25), ("state", -0.4 / 1.7), ("dissipation", -0.4 / 0.6),
                                          (None, -0.4 / 0.6)])
def test_balance_residual_is_the_quantity_tau_e_bounds(scale, ratio):
    """r / s of eq. (16) by hand for a 1-D transition from A_n = 0.1 (W = 1, dA = 0.5, dD = 0.1:
    r = -0.4; s = 1.6 moved, 1.7 with the state's energy, 0.6 dissipated; direct calls take
    the dissipation scale), zero for an elastic step, and ``admissible`` is ``|r / s| <= tau_E``."""
    z = np.zeros(1)
    rule = Admissibility(scale=scale)
    r = rule.balance_residual(z, z, 0.1, 0.0, np.ones(1), 2.0 * np.ones(1), 0.6, 0.1)
    assert r == pytest.approx(ratio, rel=1e-14)
    for tau, expected in ((1.01 * abs(ratio), True), (0.99 * abs(ratio), False)):
        assert bool(Admissibility(energy_tolerance=tau, scale=scale).admissible(
            z, z, 0.1, 0.0, np.ones(1), 2.0 * np.ones(1), 0.6, 0.1, 0.0)) is expected
    e0, s0, de = np.zeros(6), isotropic_stress(P0), np.array([0, 0, -1e-3, 0, 0, 0])
    s1 = s0 + METRIC.C @ de
    A0 = 0.5 * s0 @ np.linalg.solve(METRIC.C, s0)
    A1 = A0 + 0.5 * (s0 + s1) @ de
    elastic = Admissibility(scale="transition").balance_residual(e0, s0, A0, 0.0, de, s1, A1, 0.0)
    assert abs(elastic) < 1e-12
    # r is round-off: admissible on every scale once s_0 (1e-12 of the energies) exceeds it
    assert bool(Admissibility(energy_tolerance=1e-3, scale=scale).admissible(e0, s0, A0, 0.0, de, s1, A1, 0.0,
                                                                             1e-12 * A0))


@pytest.mark.parametrize("mode", ["balance", "second_law"])
def test_an_elastic_transition_stays_admissible_whatever_the_round_off_of_its_data(mode):
    """An elastic transition balances exactly (the mid-point rule is exact for a quadratic A),
    so its residual is the data's round-off. A peak state revisited after an elastic loop
    carries its first visit's A, off by 2.5e-13 of A (issue 37); from it, the elastic state of
    another path (dD = 0, dissipation scale: s = |W - dA| + s_0) was held to tau_E s_0 and
    rejected when the residual fell on the wrong side of it. Off by 1e-12 of A it is admitted
    (before the allowance e_0 = BALANCE_ROUND_OFF (|A_n| + |A| + |W|) it was not: r = 1e-13 of
    A against tau_E s_0 = 5e-14 of A); a candidate holding 1e-6 of A more than the transition
    supplies creates energy, a real imbalance that both modes still reject."""
    rng = np.random.default_rng(3)
    C = METRIC.C
    eps_n, eps = 1e-3 * rng.standard_normal(6), 1e-3 * rng.standard_normal(6)
    sig_n, sig = C @ eps_n, C @ eps
    A_n, A = 0.5 * eps_n @ sig_n, 0.5 * eps @ sig
    s0 = 1e-12 * max(A_n, A)
    rule = Admissibility(mode, scale="dissipation")
    assert abs(rule.balance_residual(eps_n, sig_n, A_n, 0.0, eps, sig, A, 0.0, s0)) < 1e-2   # elastic: W = dA
    for off in (1e-12, -1e-12):   # the revisit's A, either side
        assert bool(rule.admissible(eps_n, sig_n, A_n * (1 + off), 0.0, eps, sig, A, 0.0, s0)), off
    # a real imbalance: the candidate holds 1e-6 of A more than the transition supplies
    assert bool(rule.admissible(eps_n, sig_n, A_n, 0.0, eps, sig, A * (1 + 1e-6), 0.0, s0)) is False
    assert admissible.BALANCE_ROUND_OFF <= 1e-9


def _triaxial_problem(ds: MaterialDataSet, ea: np.ndarray, history: bool, **options) -> DDProblem:
    """The box under lateral pressure P0, its top displaced to axial strain ``ea[t - 1]`` at
    step t; history-dependent (from data point 0) or not; ``options`` for DDProblem."""
    msh, ft = tagged_box((2, 2, 2), (1.0, 1.0, H))
    bcs = [Dirichlet(BOTTOM, 0.0, 2), Dirichlet(TOP, lambda t: -ea[int(round(t)) - 1] * H, 2),
           *rigid_body_pins()]
    kw = dict(history=Admissibility(), initial_state=[0]) if history else {}
    return DDProblem(vector_space(msh), [Region(ds, METRIC)], bcs, [Pressure(LATERAL, P0)], facet_tags=ft,
                     **kw, **options)


def _run(history):
    ds = _data()
    # axial strain schedule: load to 2 %, unload to 1.5 %, reload to 3 % (steps of 0.1 %)
    ea = np.concatenate([np.arange(1, 21), 20 - np.arange(1, 6), 15 + np.arange(1, 16)]) * 1e-3
    pb = _triaxial_problem(ds, ea, history)
    s = DDSolver(pb, initial="current" if history else np.zeros(pb.points.M, dtype=int))
    out = {"sig": [], "D": [], "eps": []}
    for t in range(1, len(ea) + 1):
        info = s.solve_step(float(t))
        assert info.converged
        out["sig"].append(s.sig_star.mean(axis=0))
        out["eps"].append(s.eps_star.mean(axis=0))
        out["D"].append(ds.dissipation[s.index].mean())
    # the oracle along the same history, at the data's resolution (0.1 % steps in two)
    fine = DruckerPragerOracle(MODEL, initial_stress=isotropic_stress(P0), substeps=2)
    ref = fine.run(_path(np.diff(np.concatenate([[0.0], -ea]))))
    return {k: np.array(v) for k, v in out.items()}, ref, ea


def test_load_unload_reload_is_told_apart():
    """With the admissible set, unloading follows the elastic branch at constant dissipation
    and reloading picks up the loading path again; the DD material response equals the
    oracle's own response along the same strain history. Without it, unloading slides back
    down the loading path (dissipation decreases)."""
    dd, ref, ea = _run(history=True)
    D = dd["D"]
    assert np.all(np.diff(D) >= -1e-12)                      # second law along the DD history
    unload = slice(20, 25)
    assert np.ptp(D[19:25]) < 1e-12 and D[19] > 0             # constant during unloading
    assert D[-1] > D[19] * 1.2                               # dissipating again after reloading past 2 %
    err = np.abs(dd["sig"] - ref.stress[1:]).max() / np.abs(ref.stress).max()
    assert err < 1e-10, err                                  # the data hold these exact states
    plain, _, _ = _run(history=False)
    assert plain["D"][unload].min() < D[19] - 0.1 * D[19]     # the plain search unloads along the loading path
    assert np.abs(plain["sig"] - ref.stress[1:]).max() / np.abs(ref.stress).max() > 1e-2


def test_own_path_is_followed_across_several_data_increments():
    """A DD step spanning several data increments across the onset of yield misses the
    mid-point balance (1.4 % here); the state is still reachable along its own path."""
    ds = _data()
    cur, nxt = 8, 10  # 0.4 % -> 0.5 % on the monotonic path, yield in between
    args = (ds.strain[cur], ds.stress[cur], ds.free_energy[cur], ds.dissipation[cur],
            ds.strain[nxt], ds.stress[nxt], ds.free_energy[nxt], ds.dissipation[nxt], 1e-12)
    assert not Admissibility(energy_tolerance=1e-2, scale="transition").admissible(*args)
    M = 3
    for follow in (True, False):
        proj = AdmissibleProjection([Region(ds, METRIC)], np.zeros(M, dtype=int), np.full(M, cur),
                                    Admissibility(follow_paths=follow, energy_tolerance=1e-2, scale="transition"))
        idx, d, _ = proj.project(np.tile(ds.strain[nxt], (M, 1)), np.tile(ds.stress[nxt], (M, 1)))
        # the target itself (distance 0) only when the own path may be followed
        assert np.all(d < 1e-12) == follow


@pytest.mark.parametrize("step, follow", [(30, True), (45, False)])
def test_every_path_from_a_shared_state_is_followed_up_to_its_first_reversal(step, follow):
    """Paths that start at the same (consolidated) state: a point at that state may follow
    any of them, however coarse its first step (the balance rule alone would refuse), but
    only as far as the path goes without a load reversal: path 2 loads for 40 steps and then
    unloads, so its step 30 (1.5 % on the loading stretch) is reachable along the path and
    its step 45 (in the unloading) is not (the state is neither admissible by the rule nor on
    the stretch the point is loaded along)."""

    ds = _data()
    starts = np.flatnonzero(ds.step == 0)           # every path's consolidated state
    assert len(starts) == 4 and np.allclose(ds.stress[starts], ds.stress[starts[0]])
    target = np.flatnonzero((ds.path_id == ds.path_id[starts[2]]) & (ds.step == step))[0]
    rule = Admissibility(energy_tolerance=1e-3, scale="transition")
    args = [a[starts[0]] for a in (ds.strain, ds.stress, ds.free_energy, ds.dissipation)]
    assert not rule.admissible(*args, ds.strain[target], ds.stress[target], ds.free_energy[target],
                               ds.dissipation[target], 1e-12)
    proj = AdmissibleProjection([Region(ds, METRIC)], np.zeros(2, dtype=int), np.full(2, starts[0]), rule)
    _, d, _ = proj.project(np.tile(ds.strain[target], (2, 1)), np.tile(ds.stress[target], (2, 1)))
    assert np.all(d < 1e-12) == follow
    if not follow:
        assert np.all(d > 1e-6)


def test_run_dd_starts_history_problems_from_their_initial_states(tmp_path):
    """Suspect (b) of the convergence issue: ``run_dd`` forwards every solver option and
    keeps the solver's defaults, so a history-dependent problem starts from its initial
    (consolidated) material states, as :class:`DDSolver` does, not from a random assignment."""
    pb = _triaxial_problem(_data(), np.arange(1, 4) * 1e-3, history=True)
    direct = DDSolver(pb)
    expected = [direct.solve_step(float(t)) and direct.index.copy() for t in (1, 2, 3)]
    res = DDResults(run_dd(pb, [1.0, 2.0, 3.0], tmp_path / "run", paraview=False, log=None))
    for k, idx in enumerate(expected):
        assert np.array_equal(res.field("index", k), idx)
    with pytest.raises(TypeError):
        run_dd(pb, [1.0], tmp_path / "bad", paraview=False, log=None, tolerance=1.0)


def _expanded_with_a_new_path():
    """The data of :func:`_data` and a new lower-scale path from the consolidated state (data
    point 0) whose recorded energies do not balance its work (as DEM energies need not at the
    data's resolution): only the path itself can make its states reachable."""

    ds = _data()
    de = np.array([0.0, 0.0, -2e-3, 0.0, 0.0, 0.0])
    steps = np.arange(4)[:, None]
    eps = ds.strain[0] + steps * de
    sig = ds.stress[0] + steps * (0.5 * METRIC.C @ de)
    A = ds.free_energy[0] + 0.1 * steps[:, 0]
    D = np.array([0.0, 40.0, 80.0, 120.0])
    new, report = expand(ds, [ResponsePath(eps, sig, A, D)], METRIC, which="all", iteration=1)
    return ds, new, report, (eps, sig)


def test_a_new_path_is_added_whole_and_followed_from_the_consolidated_state():
    """Suspect (a) of the convergence issue: the start of a new path is the consolidated
    state, already data point 0. It must stay in the path, or a point at the consolidated
    state cannot follow the new path (the balance of eq. 16 rejects its first transition)."""
    ds, new, report, (eps, sig) = _expanded_with_a_new_path()
    assert report.n_added == 4 and len(new) == len(ds) + 4
    assert np.array_equal(new.step[len(ds):], np.arange(4))
    rerun = ResponsePath(new.strain[len(ds):], new.stress[len(ds):], new.free_energy[len(ds):],
                         new.dissipation[len(ds):])
    again, rep2 = expand(new, [rerun], METRIC, which="all")
    assert (rep2.n_added, rep2.n_duplicates, len(again)) == (0, 4, len(new))   # the same path again: skipped
    proj = AdmissibleProjection([Region(new, METRIC)], np.zeros(1, int), np.zeros(1, int),
                                Admissibility(energy_tolerance=1e-3))
    states, dist, _ = proj.project(eps[1:2], sig[1:2])
    assert states.index[0] == len(ds) + 1 and dist[0] < 1e-9
    strict = AdmissibleProjection([Region(new, METRIC)], np.zeros(1, int), np.zeros(1, int),
                                  Admissibility(energy_tolerance=1e-3, follow_paths=False))
    assert strict.project(eps[1:2], sig[1:2])[0].index[0] != len(ds) + 1    # the balance alone rejects it


def test_expansion_and_search_agree_on_the_same_state():
    """Suspect (c): one definition of "the same material state" (ddfenics.method.states). A state
    equal to the consolidated one up to round-off in its dissipation is a duplicate for the
    expansion exactly when the search groups it with data point 0."""
    ds = _data()
    e = max(np.abs(ds.free_energy).max(), np.abs(ds.dissipation).max())
    for dD, same in ((1e-14 * e, True), (1e-6 * e, False)):
        start = (ds.strain[:1], ds.stress[:1], ds.free_energy[:1])
        r = ResponsePath(np.repeat(start[0], 2, 0), np.repeat(start[1], 2, 0), np.repeat(start[2], 2),
                         np.array([0.0, dD]))
        new, rep = expand(ds, [r], METRIC, which="last")
        assert rep.n_duplicates == int(same)
        probe = ds.appended(r.strain[1:], r.stress[1:], r.free_energy[1:], r.dissipation[1:], [99], [1])
        proj = AdmissibleProjection([Region(probe, METRIC)], np.zeros(1, int), np.zeros(1, int))
        assert (proj._group[0][len(ds)] == proj._group[0][0]) == same


def test_history_interpolation_is_the_meaning_of_interpolation_k():
    from ddfenics.method.convex import HISTORY_TOLERANCE, LocalConvex, history_interpolation

    assert history_interpolation(0) is None
    assert history_interpolation(8) == LocalConvex(8, tolerance=HISTORY_TOLERANCE)
    with pytest.raises(ValueError, match="-1"):
        history_interpolation(-1)


def test_shifted_candidates_are_validated_and_for_history_data_only():
    from ddfenics.method.convex import LocalConvex, LocalConvexProjection, history_interpolation
    from ddfenics.method.projection import Region

    assert history_interpolation(8, shifted_candidates=0.5).shifted_candidates == 0.5
    with pytest.raises(ValueError, match="k >= 2"):
        history_interpolation(0, shifted_candidates=0.5)
    assert LocalConvex(8, shifted_candidates=2.0).shifted_candidates == 2.0
    for bad in (-0.1, 2.9):
        with pytest.raises(ValueError, match="shifted_candidates must lie in"):
            LocalConvex(8, shifted_candidates=bad)
    ds = MaterialDataSet(np.eye(6), np.eye(6))
    with pytest.raises(ValueError, match="history-dependent"):
        LocalConvexProjection([Region(ds, Metric(np.eye(6)))], np.zeros(3, dtype=int),
                              LocalConvex(4, shifted_candidates=0.5))


def test_shifted_candidates_are_refused_with_the_accelerated_update():
    """The accelerated update already searches from the shifted point: shifting the hull's
    candidates again is refused with a named error; the plain update takes them."""
    from ddfenics.method.convex import history_interpolation

    pb = _triaxial_problem(_data(), np.arange(1, 4) * 1e-3, True,
                           local_convex=history_interpolation(4, shifted_candidates=0.5))
    with pytest.raises(ValueError, match="shifted_candidates=0.5.*update='plain'"):
        DDSolver(pb, update="accelerated")
    assert DDSolver(pb, update="plain").update == "plain"


def test_shift_factor_defaults_and_bounds():
    """The accelerated update's shift factor (ddfenics.method.accelerated, point 5): 2 for history
    data, 1/2 without; a shift with the plain update, or outside (0, 2 sqrt 2) where some mode
    of the iteration diverges, is refused with a named error."""
    from ddfenics.method.accelerated import HISTORY_SHIFT, SHIFT

    pb = _triaxial_problem(_data(), np.arange(1, 4) * 1e-3, True)
    assert DDSolver(pb, update="accelerated").shift == HISTORY_SHIFT == 2.0
    assert DDSolver(pb, update="accelerated", shift=0.5).shift == 0.5
    with pytest.raises(ValueError, match="shift=1.0 is the factor of the accelerated update"):
        DDSolver(pb, update="plain", shift=1.0)
    for bad in (0.0, -1.0, 2.9):
        with pytest.raises(ValueError, match="shift must lie in"):
            DDSolver(pb, update="accelerated", shift=bad)
    elastic = _triaxial_problem(_data(), np.arange(1, 4) * 1e-3, False)
    assert DDSolver(elastic, update="accelerated").shift == SHIFT == 0.5


def test_the_listing_block_admits_what_the_candidate_search_admits():
    """The rule and the paths through each point's support over a block of states shared by
    all points (the listing, AdmissibleProjection._reachable_block: one pass per distinct
    support, per-path lookups of a shared state's passages) admit exactly the states the
    candidate search admits (_reachable, transition by transition), for points at the state
    every path starts from, at states several paths share, and on their own paths."""
    ds = _data()
    rng = np.random.default_rng(3)
    M = 60
    cur = np.concatenate([np.zeros(20, dtype=int), rng.integers(0, len(ds), size=M - 20)])
    proj = AdmissibleProjection([Region(ds, METRIC)], np.zeros(M, dtype=int), cur, Admissibility())
    assert proj._entries[0].shared[cur[:20]].all()   # the consolidated state: every path's first
    sel = np.arange(M)
    for start in (0, len(proj._tables[0].index) // 2):
        states = proj._tables[0].index[start:]
        got = proj._reachable_block(0, sel, start)
        want = proj._reachable(0, sel, np.broadcast_to(states, (M, states.size)).copy(), False)
        assert 0.05 < want.mean() < 0.95 and np.array_equal(got, want), start


def _scattered_history_data(rng: np.random.Generator, N: int, noise: float) -> MaterialDataSet:
    """N data points scattered about the elastic law (stress noise ``noise``) with random free
    energies and dissipations: no paths, most transitions between them inadmissible."""
    strain = rng.normal(scale=1e-2, size=(N, 6))
    stress = strain @ METRIC.C.T + rng.normal(scale=noise, size=(N, 6))
    A, D = rng.normal(size=N), np.abs(rng.normal(size=N))
    return MaterialDataSet(strain, stress, free_energy=A, dissipation=D)


def test_screened_points_keep_the_answer_of_the_search():
    """Queries that move a little from one call to the next (the iterations of a load step):
    the nearest admissible search with screening returns, at every call, exactly the states of
    a search without it (a brute force over the admissible set), and proves a part of the points
    without searching them; a new committed state forgets what it learnt."""
    rng = np.random.default_rng(5)
    N, M = 3000, 400
    ds = _scattered_history_data(rng, N, 20.0)
    strain, stress = ds.strain, ds.stress
    rule = Admissibility(energy_tolerance=0.5, follow_paths=False)
    cur = rng.integers(0, N, size=M)
    screened, plain = (AdmissibleProjection([Region(ds, METRIC)], np.zeros(M, dtype=int), cur, rule, screening=on)
                       for on in (True, False))
    eps = strain[cur] + rng.normal(scale=3e-3, size=(M, 6))
    sig = stress[cur] + rng.normal(scale=20.0, size=(M, 6))
    proven, states = [], None
    for it in range(6):
        eps = eps + rng.normal(scale=2e-4, size=(M, 6))
        sig = sig + rng.normal(scale=1.0, size=(M, 6))
        states, d, _ = screened.project(eps, sig, states)
        want, d_want, _ = plain.project(eps, sig, states)
        assert np.array_equal(states.neighbours[:, 0], want.neighbours[:, 0]) and np.array_equal(d, d_want), it
        proven.append(screened.stats["proven"])
    # the first call learns the step, the second the gaps that the next ones prove with
    assert proven[0] == 0 and min(proven[2:]) > M // 4, proven
    screened.advance(states)
    screened.project(eps, sig, states)
    assert screened.stats["proven"] == 0


def test_screened_points_alternating_between_two_queries_are_proven():
    """Queries that alternate between two places within a load step (the accelerated
    iteration's cycles near its fixed point): the screened nearest admissible search returns
    the unscreened one's states at every call, and from the fourth call on proves most points
    by the search of two calls before (ddfenics.method.screening; the first search, with no
    last step of the query to reach past its bound by, learns no useful gap)."""
    rng = np.random.default_rng(8)
    N, M = 3000, 400
    ds = _scattered_history_data(rng, N, 20.0)
    rule = Admissibility(energy_tolerance=0.5, follow_paths=False)
    cur = rng.integers(0, N, size=M)
    screened, plain = (AdmissibleProjection([Region(ds, METRIC)], np.zeros(M, dtype=int), cur, rule, screening=on)
                       for on in (True, False))
    ends = [(ds.strain[cur] + rng.normal(scale=3e-3, size=(M, 6)), ds.stress[cur] + rng.normal(scale=20.0, size=(M, 6)))
            for _ in range(2)]
    proven, states = [], None
    for it in range(7):
        eps, sig = ends[it % 2]
        eps, sig = eps + 1e-9 * rng.normal(size=(M, 6)), sig + 1e-6 * rng.normal(size=(M, 6))
        states, d, _ = screened.project(eps, sig, states)
        want, d_want, _ = plain.project(eps, sig, states)
        assert np.array_equal(states.neighbours[:, 0], want.neighbours[:, 0]) and np.array_equal(d, d_want), it
        proven.append(screened.stats["proven"])
    assert proven[:2] == [0, 0] and min(proven[3:]) > M // 2, proven


def _admissible_matrix(rule: Admissibility, ds: MaterialDataSet, cur: np.ndarray) -> np.ndarray:
    """(M, N) brute force of the admissible sets: whether data point j is admissible from the
    committed data point ``cur[i]`` under ``rule`` (staying always is)."""
    s0 = 1e-12 * max(np.abs(ds.free_energy).max(), ds.dissipation.max())
    adm = rule.admissible(ds.strain[cur][:, None], ds.stress[cur][:, None], ds.free_energy[cur][:, None],
                          ds.dissipation[cur][:, None], ds.strain[None], ds.stress[None], ds.free_energy[None],
                          ds.dissipation[None], s0)
    adm[np.arange(cur.size), cur] = True    # staying is always admissible
    return adm


@pytest.mark.parametrize("lists", ["listed", "full", "large"])
def test_the_widening_search_finds_the_nearest_admissible_point_far_away(lists, monkeypatch):
    """Most data points inadmissible: the tree's first candidates hold no admissible one, the
    points' admissible sets are listed (AdmissibleSets), and the search still returns the
    nearest admissible data point of every query, that of a brute-force search over the whole
    set; searched again, the listed points give the same answer from their lists. With the
    lists full after a few points ("full"), the others widen the tree's candidates up to k_max
    and are then answered by a scan of the data within their bound, with the same answer. With
    every set counted large ("large", admissible.LARGE_LIST = 0) a second tree round of 4 k0
    answers some points before any is listed, with the same answer."""
    if lists == "full":
        monkeypatch.setattr(admissible_sets, "LIST_ENTRIES", 500)
    if lists == "large":
        monkeypatch.setattr(admissible, "LARGE_LIST", 0)
    rng = np.random.default_rng(11)
    N, M = 4000, 300
    ds = _scattered_history_data(rng, N, 50.0)
    strain, stress = ds.strain, ds.stress
    rule = Admissibility(energy_tolerance=0.05, follow_paths=False)
    cur = rng.integers(0, N, size=M)
    proj = AdmissibleProjection([Region(ds, METRIC)], np.zeros(M, dtype=int), cur, rule, k0=8,
                                k_max=64 if lists == "full" else N)
    eps = strain[cur] + rng.normal(scale=1e-2, size=(M, 6))
    sig = stress[cur] + rng.normal(scale=50.0, size=(M, 6))
    adm = _admissible_matrix(rule, ds, cur)
    assert adm.mean() < 0.05

    def brute_force(eps, sig):
        dist = np.sqrt(((METRIC.whiten(eps, sig)[:, None] - METRIC.whiten(strain, stress)[None]) ** 2).sum(axis=2))
        dist[~adm] = np.inf
        return dist.argmin(axis=1), dist.min(axis=1)

    states, d, _ = proj.project(eps, sig)
    best, d_best = brute_force(eps, sig)
    assert np.array_equal(states.neighbours[:, 0], best)
    assert np.allclose(d, d_best, rtol=1e-12)
    if lists == "full":
        assert 0 < proj.stats["listed"] < M // 4 and proj.stats["widened"] > 0 and proj.stats["scanned"] > 0
        assert proj.stats["capped"] == 0, proj.stats
        return
    if lists == "large":
        # the second round answered some of the points that its absence lists (> M // 4)
        assert proj.stats["widened"] > 0 and 0 < proj.stats["listed"] < M // 4, proj.stats
        assert proj.stats["capped"] == 0 and proj.stats["scanned"] == 0, proj.stats
        return
    assert proj.stats["listed"] > M // 4 and proj.stats["widened"] == 0 and proj.stats["capped"] == 0, proj.stats
    again, d_again, _ = proj.project(eps, sig, states)
    assert np.array_equal(again.neighbours[:, 0], states.neighbours[:, 0]) and np.array_equal(d_again, d)
    assert proj.stats["listed"] > M // 4 and proj.stats["rounds"] <= 1, proj.stats
    # queries away from the ones the lists were made about (their anchors): the same answers
    for scale in (0.05, 0.5):
        eps2 = eps + rng.normal(scale=scale * 1e-2, size=(M, 6))
        sig2 = sig + rng.normal(scale=scale * 50.0, size=(M, 6))
        moved, d2, _ = proj.project(eps2, sig2, states)
        best, d_best = brute_force(eps2, sig2)
        assert np.array_equal(moved.neighbours[:, 0], best) and np.allclose(d2, d_best, rtol=1e-12), scale


@pytest.mark.parametrize("gain", [1e-15, 0.5])
def test_the_polish_must_gain_more_than_round_off(monkeypatch, gain):
    """A step with interpolated states is polished onto single data points only if that
    lowers the global distance by more than round-off (solver.ROUND_OFF): on single
    data points both answers are the same states, and which one won depended on the last
    bits of the solves, which the parallel MUMPS solve varies from run to run (issue 37: 1
    or 2 DD iterations at the band cylinder's last step on 2 ranks)."""
    from dataclasses import replace

    import ddfenics.solve.solver as solver_module
    from ddfenics.method.convex import history_interpolation

    ea = np.array([1e-3, 2e-3])
    pb = _triaxial_problem(_data(), ea, True, local_convex=history_interpolation(8))
    solver = DDSolver(pb)
    step_pass = []
    iterate = solver_module.DDSolver._iterate

    def polish_gains(self, state, projection=None, **kw):
        """The polish's pass with a global distance ``gain`` (relative) below the step's."""
        p = iterate(self, state, projection, **kw)
        if projection is None:
            step_pass.append(p)
            return p
        return replace(p, converged=True, global_distance=step_pass[-1].global_distance * (1.0 - gain))

    monkeypatch.setattr(solver_module.DDSolver, "_iterate", polish_gains)
    info = solver.solve_step(1.0)
    assert step_pass[-1].global_distance > 0
    assert info.polished == (gain > 1e-12)


def test_data_points_as_near_as_round_off_go_to_the_lowest_index():
    """Two data points of one strain and stress and different dissipation (one state reached
    in one coarse step and in several fine ones, as the homogeneous case's data hold it) are
    equally near every query: the nearest admissible point is the lower data index, not the
    one that round-off of the query (or of the data, 1e-15) puts nearer (issue 37)."""
    e1 = np.array([0.0, 0.0, -1e-3, 0.0, 0.0, 0.0])
    s1 = METRIC.C @ e1
    W = 0.5 * s1 @ e1
    far = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])

    def nearest(factor: float, query: np.ndarray) -> int:
        """The nearest admissible data point of (e1, query) when row 2 has the stress factor x s1."""
        stress = np.array([np.zeros(6), s1, factor * s1, METRIC.C @ far])
        ds = MaterialDataSet(np.array([np.zeros(6), e1, e1, far]), stress, np.array([0.0, W, W - 0.5, 0.0]),
                             np.array([0.0, 0.0, 0.5, 0.0]), np.array([0, 0, 1, 2]), np.array([0, 1, 1, 0]))
        proj = AdmissibleProjection([Region(ds, METRIC)], np.zeros(1, dtype=int), np.zeros(1, dtype=int),
                                    Admissibility("second_law", follow_paths=False), k0=2)
        return int(proj.project(e1[None], query[None])[0].index[0])

    for query in (s1, s1 * (1.0 - 1e-16), s1 * (1.0 + 1e-16)):
        assert nearest(1.0 - 2e-16, query) == 1                  # row 2 nearer by round-off
    assert nearest(1.0 - 1e-6, s1 * (1.0 - 1e-6)) == 2           # nearer beyond round-off


@pytest.mark.parametrize("allowance", ["default", "none"])
def test_the_second_law_of_a_combination_survives_the_round_off_of_its_floor(allowance, monkeypatch):
    """An interpolated committed state on two data points of equal D = 0.1 (weights 0.18, 1 - 0.18:
    their combined D_n is 0.1 + 1 ulp): every candidate's D lies below D_n by round-off or more,
    and a third, nearer one (D = 0.09) is admissible. Without the round-off allowance of the
    floor (COMBINED_D_ROUND_OFF = 0) the simplex drops the constraint as infeasible and D falls
    (to 0.0966); with it, D stays at D_n to 1e-12 of the largest D."""
    from ddfenics.method.convex import LocalConvex
    from ddfenics.method.states import MaterialStates
    if allowance == "none":
        monkeypatch.setattr(admissible, "COMBINED_D_ROUND_OFF", 0.0)
    e = np.zeros((6, 6))
    s = np.zeros((6, 6))
    e[1, 2], e[3, 2], e[5, 2] = -0.10, -0.11, -0.105       # a, b, c at step 1 of paths 0, 1, 2
    s[1, 2], s[3, 2], s[5, 2] = -1.00, -1.05, -1.02
    s[1, 0] = s[3, 1] = -0.2
    D = np.array([0.0, 0.1, 0.0, 0.1, 0.0, 0.09])
    data = MaterialDataSet(e, s, free_energy=np.zeros(6), dissipation=D, path_id=np.repeat([0, 1, 2], 2),
                           step=np.tile([0, 1], 3))
    # a loose rule, so that the three data points are admissible candidates of the combination
    rule = Admissibility(mode="second_law", energy_tolerance=2.0, follow_paths=False)
    proj = AdmissibleProjection([Region(data, METRIC)], np.zeros(1, dtype=int), np.zeros(1, dtype=int), rule,
                                local_convex=LocalConvex(2, tolerance=1e-3))
    w = np.array([[0.18, 1 - 0.18]])                          # summing to 1 within round-off
    committed = MaterialStates(np.array([[1, 3]]), w, w @ e[[1, 3]], w @ s[[1, 3]])
    proj.advance(committed)
    D_n = proj.energies(committed)[1][0]
    assert D_n > 0.1                                           # the round-off of the combination
    states, _, _ = proj.project(e[[5]] * 1.001, s[[5]] * 1.001, committed)
    fall = D_n - proj.energies(states)[1][0]
    if allowance == "none":
        assert fall > 1e-3, fall
    else:
        assert fall <= 1e-12 * D.max(), fall


def test_the_softened_projection_searches_the_same_admissible_sets_under_the_scaled_metric():
    """AdmissibleProjection.softened(a): the nearest admissible data point under the metric
    a C (a brute force over the admissible set with d^2 = 1/2 (a de.C de + ds.C^-1 ds / a)),
    from the committed states of the projection it was made from, after each advance of that
    projection; other answers than under C (the scale matters); a scale out of range refused."""
    rng = np.random.default_rng(3)
    N, M, a = 2000, 200, 0.35
    ds = _scattered_history_data(rng, N, 20.0)
    strain, stress = ds.strain, ds.stress
    rule = Admissibility(energy_tolerance=0.5, follow_paths=False)
    proj = AdmissibleProjection([Region(ds, METRIC)], np.zeros(M, dtype=int), rng.integers(0, N, size=M), rule)
    soft_metric = Metric(a * METRIC.C)
    differ = 0
    for step in range(2):
        cur = proj.current.index
        adm = _admissible_matrix(rule, ds, cur)
        eps = strain[cur] + rng.normal(scale=1e-2, size=(M, 6))
        sig = stress[cur] + rng.normal(scale=200.0, size=(M, 6))
        soft = proj.softened(a)
        assert soft is proj.softened(a)   # made once per scale
        assert np.array_equal(soft.current.index, cur)
        dist = ((soft_metric.whiten(eps, sig)[:, None] - soft_metric.whiten(strain, stress)[None]) ** 2).sum(axis=2)
        dist[~adm] = np.inf
        states, d, _ = soft.project(eps, sig)
        assert np.array_equal(states.index, dist.argmin(axis=1)), step
        assert np.allclose(d, np.sqrt(dist.min(axis=1)), rtol=1e-12)
        differ += int(np.count_nonzero(states.index != proj.project(eps, sig)[0].index))
        proj.advance(states)
    assert differ > 0
    for bad in (0.0, -1.0, np.inf):
        with pytest.raises(ValueError, match="metric scale must be a positive number"):
            proj.softened(bad)
