"""Random-path sampling and the data-efficiency search (ddfenics.sampling.random_paths,
ddfenics.sampling.efficiency)."""

import numpy as np
import pytest

from ddfenics.sampling.efficiency import points_needed
from ddfenics.sampling.random_paths import mixed_control_paths, random_strain_paths


def test_random_strain_paths_are_monotonic_ramps_to_uniform_points_of_the_box():
    lo, hi = np.array([-0.1, -0.1, -0.2, 0.0, -0.05, 0.0]), np.array([0.1, 0.1, 0.0, 0.0, 0.05, 0.02])
    p = random_strain_paths(2000, 10, lo, hi, seed=3)
    assert p.shape == (2000, 10, 6)
    final = p[:, -1]
    np.testing.assert_allclose(p, np.arange(1, 11)[None, :, None] / 10 * final[:, None, :], rtol=1e-12, atol=1e-15)
    assert np.all(final >= lo) and np.all(final <= hi)
    # uniform: mean (lo + hi) / 2 and variance (hi - lo)^2 / 12, per component (2000 samples: 4 sigma)
    sd = (hi - lo) / np.sqrt(12)
    assert np.all(np.abs(final.mean(axis=0) - (lo + hi) / 2) <= 4 * sd / np.sqrt(2000) + 1e-15)
    np.testing.assert_allclose(final.std(axis=0), sd, rtol=0.05, atol=1e-15)
    np.testing.assert_array_equal(p, random_strain_paths(2000, 10, lo, hi, seed=3))
    assert not np.array_equal(p, random_strain_paths(2000, 10, lo, hi, seed=4))


@pytest.mark.parametrize("args", [(0, 10, [0.0], [1.0]), (5, 0, [0.0], [1.0]), (5, 10, [0.0, 0.0], [1.0]),
                                  (5, 10, [1.0], [0.0])])
def test_random_strain_paths_refuse_bad_input(args):
    with pytest.raises(ValueError):
        random_strain_paths(*args)


def test_mixed_control_paths_are_straight_paths_to_a_latin_hypercube_of_the_box():
    """Every component's end points fall one in each of the n equal strata of [lo, hi] (the Latin
    hypercube property), the increments are equal, the control is the given mask."""
    lo, hi = np.array([-0.1, -5.0, -0.2, 0.0, -1.0, 0.0]), np.array([0.1, 5.0, 0.0, 0.0, 1.0, 2.0])
    mask = np.array([True, True, False, True, True, True])
    paths = mixed_control_paths(50, 4, lo, hi, mask, seed=1, metadata={"region": "r"})
    final = np.array([p.increments.sum(axis=0) for p in paths])
    for p in paths:
        assert p.n_increments == 4 and np.array_equal(p.stress_controlled, np.broadcast_to(mask, (4, 6)))
        np.testing.assert_allclose(p.increments, np.broadcast_to(p.increments[0], (4, 6)), rtol=1e-15, atol=0)
        assert p.metadata["region"] == "r" and p.metadata["baseline"] == "mixed-control LHS"
    assert np.all(final >= lo - 1e-15) and np.all(final <= hi + 1e-15)
    for i in np.flatnonzero(hi > lo):
        strata = np.floor((final[:, i] - lo[i]) / (hi[i] - lo[i]) * 50 - 1e-9).astype(int)
        assert sorted(strata.tolist()) == list(range(50))
    again = mixed_control_paths(50, 4, lo, hi, mask, seed=1)
    assert all(np.array_equal(a.increments, b.increments) for a, b in zip(paths, again))
    with pytest.raises(ValueError, match="stress_controlled must have 6 entries"):
        mixed_control_paths(5, 4, lo, hi, mask[:3])


def test_points_needed_finds_the_first_size_reaching_the_target():
    calls = []

    def run(n):   # error 10 / n: reaches 0.01 at n >= 1000
        calls.append(n)
        return {"database_size": n, "err": 10.0 / n}

    eff = points_needed(0.01, 100, run, error_key="err", max_size=10**5)
    assert calls == [100, 200, 400, 800, 1600]
    assert eff.points_needed == 1600 and eff.ratio == 16.0 and eff.ratio_lower_bound == 16.0
    assert [r["database_size"] for r in eff.runs] == calls


def test_points_needed_runs_the_sizes_beyond_the_first_that_reaches_the_target():
    calls = []

    def run(n):
        calls.append(n)
        return {"database_size": n, "err": 10.0 / n}

    eff = points_needed(0.01, 100, run, error_key="err", max_size=5000, beyond=2)
    assert calls == [100, 200, 400, 800, 1600, 3200] and eff.points_needed == 1600   # 6400 > max_size
    eff = points_needed(0.01, 100, run, error_key="err", max_size=10**5, beyond=1)
    assert eff.points_needed == 1600 and [r["database_size"] for r in eff.runs][-2:] == [1600, 3200]
    with pytest.raises(ValueError, match="beyond must be a non-negative integer"):
        points_needed(0.01, 100, run, error_key="err", max_size=10**5, beyond=-1)


def test_points_needed_reports_a_lower_bound_when_never_reached():
    eff = points_needed(1e-9, 100, lambda n: {"database_size": n, "err": 1.0}, error_key="err", max_size=1000)
    assert eff.points_needed is None and eff.ratio is None
    assert eff.ratio_lower_bound == 8.0   # 800 was the largest size tried (1600 > max_size)
    assert eff.as_dict()["ratio_lower_bound"] == 8.0


def test_points_needed_validates():
    with pytest.raises(ValueError):
        points_needed(0.1, 0, lambda n: {}, error_key="err", max_size=10)
    with pytest.raises(ValueError):
        points_needed(0.1, 10, lambda n: {}, error_key="err", max_size=100, factor=1.0)
    with pytest.raises(KeyError, match="err"):
        points_needed(0.1, 10, lambda n: {"database_size": n}, error_key="err", max_size=100)
