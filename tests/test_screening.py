"""Exactness of the search shortcuts (issue 13): screening proven-unchanged points, and a
projection holding one copy of the data.

Screening (DataProjection(screening=True)) skips the points whose nearest data point the
triangle inequality proves unchanged; every result must be the plain search's: the same data
indices and tie moves, the same distances to round-off, over iterations and load steps.
"""

import tracemalloc

import numpy as np
import pytest
from support import tagged_box, triaxial_bcs, triaxial_exact, vector_space

from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric
from ddfenics.solve.problem import DDProblem
from ddfenics.method import screening
from ddfenics.method.projection import DataProjection, Region
from ddfenics.solve.solver import DDSolver

E, NU, H, P0 = 100.0, 0.3, 2.0, 10.0
METRIC = Metric.isotropic(E, NU)


def _random_regions(rng):
    """Two regions of random elastic-ish data, with duplicated points and exact copies of
    states under another index (ties the screening must leave to the search)."""
    out = []
    for n in (400, 3000):
        e = rng.uniform(-1, 1, size=(n, 6))
        s = e @ METRIC.C.T + rng.normal(scale=5.0, size=(n, 6))
        e, s = np.vstack([e, e[:50]]), np.vstack([s, s[:50]])    # duplicates
        out.append(Region(MaterialDataSet(e, s), METRIC, tag=len(out)))
    return out


def _plain_and_screened(seed: int, M: int = 2000):
    """Random two-region data, a region per point, and the projections without and with
    screening over them: (rng, regions, point_region, plain, screened)."""
    rng = np.random.default_rng(seed)
    regions = _random_regions(rng)
    point_region = rng.integers(0, 2, M)
    return (rng, regions, point_region, DataProjection(regions, point_region, screening=False),
            DataProjection(regions, point_region, screening=True))


@pytest.mark.parametrize("warm_start", [True, False])
def test_screening_gives_the_plain_search_on_random_data(warm_start):
    rng, regions, point_region, plain, fast = _plain_and_screened(7)
    M = point_region.size
    # queries converging geometrically to a limit, some of them exactly on data points
    # and on midpoints between two data points (ties)
    limit_e, limit_s = rng.uniform(-1, 1, size=(M, 6)), rng.uniform(-100, 100, size=(M, 6))
    for p in range(0, M, 7):
        ds = regions[point_region[p]].dataset
        a, b = rng.integers(0, len(ds), 2)
        limit_e[p] = 0.5 * (ds.strain[a] + ds.strain[b])
        limit_s[p] = 0.5 * (ds.stress[a] + ds.stress[b])
    dir_e, dir_s = rng.normal(size=(M, 6)), rng.normal(scale=100.0, size=(M, 6))
    state_plain = state_fast = None
    searched = []
    for it in range(12):
        f = 0.4 ** it if it < 11 else 0.0
        eps, sig = limit_e + f * dir_e, limit_s + f * dir_s
        a, da, ta = plain.project(eps, sig, state_plain, warm_start)
        b, db, tb = fast.project(eps, sig, state_fast, warm_start)
        assert np.array_equal(a.index, b.index) and np.array_equal(ta, tb), it
        assert np.allclose(da, db, rtol=1e-13, atol=0.0), it
        state_plain, state_fast = a, b
        searched.append(fast.searched)
    assert searched[0] == M and min(searched[1:]) < M // 3, searched     # the screening did skip points


@pytest.mark.parametrize("slots", [1, 2])
def test_screening_remembers_the_search_of_two_iterations_before(slots, monkeypatch):
    """Queries that alternate between two places (the accelerated iteration near a fixed point
    of sparse data, ddfenics.method.screening): every answer is the plain search's, and with
    the last two searches remembered (SLOTS = 2, the default) each query from the fourth on is
    proven by the search of two calls before (the first call, without a current assignment,
    learns nothing), while one slot proves almost none."""
    monkeypatch.setattr(screening, "SLOTS", slots)
    rng, regions, point_region, plain, fast = _plain_and_screened(3)
    M = point_region.size
    ends = [(rng.uniform(-1, 1, size=(M, 6)), rng.uniform(-100, 100, size=(M, 6))) for _ in range(2)]
    state_plain = state_fast = None
    searched = []
    for it in range(8):
        e, s = ends[it % 2]
        eps, sig = e + 1e-9 * rng.normal(size=(M, 6)), s + 1e-7 * rng.normal(size=(M, 6))
        a, da, ta = plain.project(eps, sig, state_plain)
        b, db, tb = fast.project(eps, sig, state_fast)
        assert np.array_equal(a.index, b.index) and np.array_equal(ta, tb), it
        assert np.allclose(da, db, rtol=1e-13, atol=0.0), it
        state_plain, state_fast = a, b
        searched.append(fast.searched)
    if slots == 2:
        assert searched[:3] == [M] * 3 and max(searched[3:]) < M // 10, searched
    else:
        assert min(searched) > M // 2, searched


def _ddsolve(screening, data, times, seed):
    msh, ft = tagged_box((3, 3, 5), (1.0, 1.0, H))
    bcs, loads = triaxial_bcs(H, lambda t: 0.15 * t, P0)
    pb = DDProblem(vector_space(msh), [Region(data, METRIC)], bcs, loads, facet_tags=ft, search_screening=screening)
    record, project = [], pb.projection.project

    def recorded(*args):
        out = project(*args)
        record.append((out[0].index.copy(), out[2].copy(), out[1].copy()))
        return out

    pb.projection.project = recorded
    s = DDSolver(pb, seed=seed)
    return [(i.iterations, i.global_distance) for i in (s.solve_step(t) for t in times)], record


@pytest.mark.parametrize("noise", [0, 2000])
def test_screened_dd_iterations_are_the_plain_ones(noise):
    """Every search of a DD solve over three load steps, with data holding the exact
    (tied, noise = 0) states or among random elastic states: identical with and without
    screening."""
    times = [0.2, 0.4, 0.6]
    states = [triaxial_exact(E, NU, P0, -0.15 * t) for t in times]
    rng = np.random.default_rng(1)
    e = np.vstack([st[0] for st in states] + [rng.uniform(-0.2, 0.2, size=(noise, 6))])
    sig = np.vstack([st[1] for st in states] + [e[len(times):] @ METRIC.C.T])
    data = MaterialDataSet(e, sig)
    steps_a, rec_a = _ddsolve(False, data, times, seed=4)
    steps_b, rec_b = _ddsolve(True, data, times, seed=4)
    assert [s[0] for s in steps_a] == [s[0] for s in steps_b] and len(rec_a) == len(rec_b)
    assert np.allclose([s[1] for s in steps_a], [s[1] for s in steps_b], rtol=1e-12, atol=1e-300)
    for (ia, ta, da), (ib, tb, db) in zip(rec_a, rec_b):
        assert np.array_equal(ia, ib) and np.array_equal(ta, tb)
        assert np.allclose(da, db, rtol=1e-12, atol=1e-14)


def test_projection_holds_one_copy_of_the_data():
    """Building the projection of 4e5 distinct 12-D whitened points allocates (numpy arrays,
    traced) no more than 1.5 copies of them: the tree's rotated points, made block by
    block, plus index arrays; no whitened, rotated and tree copies side by side."""
    n = 400_000
    rng = np.random.default_rng(0)
    e = rng.uniform(-1, 1, size=(n, 6))
    data = MaterialDataSet(e, e @ METRIC.C.T + rng.normal(size=(n, 6)))
    whitened_mb = n * 12 * 8 / 2**20
    tracemalloc.start()
    try:
        proj = DataProjection([Region(data, METRIC)], np.zeros(10, dtype=np.int64))
        peak = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    assert peak < 1.5 * whitened_mb, f"peak {peak:.0f} MB for {whitened_mb:.0f} MB of whitened data"
    q = rng.uniform(-1, 1, size=(5, 6))
    z = METRIC.whiten(q, q @ METRIC.C.T)
    d, i = proj._nearest(0, z)
    brute = np.sqrt(((z[:, None, :] - METRIC.whiten(data.strain, data.stress)[None]) ** 2).sum(axis=2))
    assert np.array_equal(i, brute.argmin(axis=1)) and np.allclose(d, brute.min(axis=1), rtol=1e-12)


def test_candidate_lists_prove_the_k_nearest_admissible_points():
    """CandidateLists (the interpolated history search, ddfenics.method.candidates): a list kept from
    the m nearest data points of q answers a moved query z only when the triangle inequality
    proves it, and then gives exactly the k nearest admissible points of z (brute force), in
    distance order; a query moved far is not proven."""
    from ddfenics.method.candidates import CandidateLists

    rng = np.random.default_rng(3)
    n_data, n, dim, k, m = 3000, 400, 12, 8, 32
    data = rng.normal(size=(n_data, dim))
    admissible = rng.random((n, n_data)) < 0.5     # per point, fixed within a load step
    q = rng.normal(size=(n, dim))

    def brute(z, width):
        d = np.sqrt(((data[None] - z[:, None]) ** 2).sum(axis=2))
        order = np.argsort(d, axis=1, kind="stable")[:, :width]
        return np.take_along_axis(d, order, axis=1), order

    lists = CandidateLists(n, dim, 4 * k)
    d, i = brute(q, m)
    rows = np.arange(n)
    adm = np.take_along_axis(admissible, i, axis=1)
    lists.keep(rows, q, d, i, adm, np.ones(n, dtype=bool))
    shares = []
    for step in (0.0, 0.01, 0.05, 0.2, 3.0):
        z = q + step * rng.normal(size=(n, dim))
        proven, known = lists.recall(z, data, k)
        dz = np.sqrt(((data[None] - z[:, None]) ** 2).sum(axis=2))
        dz[~admissible] = np.inf
        truth = np.argsort(dz, axis=1, kind="stable")[:, :k]
        assert np.array_equal(known, truth[proven]), step
        shares.append(proven.mean())
    assert shares[0] == 1.0 and 0.0 < shares[2] < 1.0 and shares[-1] == 0.0, shares
    # a round that did not answer its rows (cut before k admissible points) proves nothing
    lists.keep(rows, q, d, i, adm, np.zeros(n, dtype=bool))
    assert not lists.recall(q, data, k)[0].any()
    with pytest.raises(ValueError, match="exceeds the width"):
        lists.recall(q, data, 4 * k + 1)


def test_hull_candidates_and_heaviest_weights_against_their_definition():
    """The compiled bookkeeping of the combination search (ddfenics.method.admissible): each state
    (group) enters the candidates once, in its first valid column; the start is the iterate's
    weights on its surviving columns, renormalised, or all on column 0 where none survives; the
    heaviest ``width`` candidates come in decreasing weight (ties: the earlier column), their
    weights renormalised and combined. Checked against a direct numpy statement of the rules
    on random rows with many repeated states and ties."""
    from ddfenics.method.admissible import _first_admissible, _heaviest, _hull_candidates

    rng = np.random.default_rng(5)
    n, a, b, k, n_data = 300, 3, 3, 4, 40
    group = rng.integers(0, 12, n_data)                  # few states: many duplicates
    inb, succ = rng.integers(0, n_data, (n, a)), rng.integers(0, n_data, (n, b))
    iw = rng.random((n, a)) * (rng.random((n, a)) < 0.7)
    iw[:, 0] += 1e-3
    iw /= iw.sum(axis=1, keepdims=True)
    iw[:10] = 0.0                                         # no support left: the start falls back
    sw = rng.random((n, b)) * (rng.random((n, b)) < 0.6)
    chosen = np.where(rng.random((n, k)) < 0.8, rng.integers(0, n_data, (n, k)), -1)
    cand, valid, start = _hull_candidates(inb, iw, succ, sw, chosen, group)

    ref_cand = np.concatenate([inb, succ, np.where(chosen >= 0, chosen, inb[:, :1])], axis=1)
    ref_valid = np.concatenate([iw > 0, sw > 0, chosen >= 0], axis=1)
    for row in range(n):
        seen = set()
        for c in range(ref_cand.shape[1]):
            if ref_valid[row, c]:
                g = group[ref_cand[row, c]]
                ref_valid[row, c] = g not in seen
                seen.add(g)
    ref_start = np.where(ref_valid[:, :a], iw, 0.0)
    lost = ref_start.sum(axis=1) <= 0
    ref_start[lost, 0], ref_valid[lost, 0] = 1.0, True
    ref_start /= ref_start.sum(axis=1, keepdims=True)
    assert lost.any() and (~ref_valid).any()            # the rows exercise both rules
    assert np.array_equal(cand, ref_cand) and np.array_equal(valid, ref_valid)
    assert np.allclose(start[:, :a], ref_start, rtol=0, atol=1e-15) and not start[:, a:].any()

    w = np.round(rng.random(cand.shape), 1) * valid       # rounded: ties
    w[:, 0] += 0.05
    width = 5
    strain, stress = rng.normal(size=(n_data, 6)), rng.normal(size=(n_data, 6))
    nb, ww, eps, sig = _heaviest(cand, w, width, strain, stress)
    keep = np.argsort(-w, axis=1, kind="stable")[:, :width]
    ref_w = np.take_along_axis(w, keep, axis=1)
    ref_w /= ref_w.sum(axis=1, keepdims=True)
    assert np.array_equal(nb, np.take_along_axis(cand, keep, axis=1))
    assert np.allclose(ww, ref_w, rtol=1e-14)
    assert np.allclose(eps, np.einsum("mk,mkc->mc", ref_w, strain[nb]), rtol=1e-12, atol=1e-14)
    assert np.allclose(sig, np.einsum("mk,mkc->mc", ref_w, stress[nb]), rtol=1e-12, atol=1e-14)

    adm = rng.random((n, 9)) < 0.3
    ic = rng.integers(0, n_data, (n, 9))
    out = np.full((n + 2, k), 7, dtype=np.int64)
    rows = np.arange(n) + 2
    found = _first_admissible(adm, ic, out, rows)
    assert np.array_equal(found, adm.sum(axis=1)) and (out[:2] == 7).all()
    for row in range(n):
        first = ic[row, adm[row]][:k]
        assert np.array_equal(out[row + 2], np.r_[first, -np.ones(k - first.size, dtype=np.int64)])
