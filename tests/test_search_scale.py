"""Approximate early iterations with an exact end of every load step, and the float32 tree,
in DD solves (ddfenics.method.projection, ``approximate`` and ``single``)."""

import numpy as np
import pytest
from support import tagged_box, triaxial_bcs, vector_space

from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric
from ddfenics.method.projection import Region
from ddfenics.solve.problem import DDProblem
from ddfenics.solve.solver import DDSolver

E, NU, H, P0 = 100.0, 0.3, 2.3, 10.0
METRIC = Metric.isotropic(E, NU)
TIMES = [0.3, 0.6, 1.0]


def _data(n: int = 3000) -> MaterialDataSet:
    e = np.random.default_rng(7).uniform(-0.2, 0.05, size=(n, 6))
    s = e @ METRIC.C.T
    return MaterialDataSet(e, s * (1.0 + 0.4 * np.linalg.norm(e, axis=1, keepdims=True) / 0.3))   # nonlinear


def _solve(**options):
    msh, ft = tagged_box((3, 3, 5), (1.0, 1.0, H))
    bcs, loads = triaxial_bcs(H, lambda t: 0.15 * t, P0)
    data = _data()
    pb = DDProblem(vector_space(msh), [Region(data, METRIC)], bcs, loads, facet_tags=ft, **options)
    calls = []
    project = pb.projection.project

    def counted(*args):
        calls.append(pb.projection._approximate_calls)
        return project(*args)

    pb.projection.project = counted
    s = DDSolver(pb, seed=3)
    ends = []
    for t in TIMES:
        info = s.solve_step(t)
        z = METRIC.whiten(s.eps, s.sig)
        d = np.sqrt(((z[:, None, :] - METRIC.whiten(data.strain, data.stress)[None]) ** 2).sum(axis=2))
        ends.append((info, s.index.copy(), d.argmin(axis=1), d.min(axis=1), s.distance))
    return ends, calls


def test_approximate_steps_end_at_the_exact_fixed_point():
    """With approximate searches (eps = 1) first, every load step ends where the exact search
    moves nothing: each point's data point is the brute-force nearest of its final mechanical
    state (distance to 1e-12). The approximate searches did run (and the exact ones after
    them in every step), and the float32 tree (``search_single``) gives the float64 tree's
    solve, step by step (iterations, assignments)."""
    ends, calls = _solve(search_approximate=1.0)
    for info, index, nearest, d_min, d in ends:
        assert info.converged
        assert np.array_equal(index, nearest)
        assert np.allclose(d, d_min, rtol=1e-12, atol=0)
    assert calls.count(1) == len(TIMES) and -1 in calls     # each step: approximate, then exact
    exact, _ = _solve()
    single, _ = _solve(search_single=True)
    for a, b in zip(exact, single):
        assert a[0].iterations == b[0].iterations and np.array_equal(a[1], b[1])


def test_approximate_needs_the_plain_projection():
    msh, ft = tagged_box((1, 1, 1), (1.0, 1.0, H))
    bcs, loads = triaxial_bcs(H, lambda t: 0.15 * t, P0)
    from ddfenics.method.convex import LocalConvex
    with pytest.raises(ValueError, match="search_approximate and search_single"):
        DDProblem(vector_space(msh), [Region(_data(10), METRIC)], bcs, loads, facet_tags=ft,
                  local_convex=LocalConvex(4), search_approximate=1.0)
