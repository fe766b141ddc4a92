"""The consistency check of a DD solution (ddfenics.sampling.consistency, issue 33 item 1):
exact where the DD stresses are the oracle's, the relative L2 of a known perturbation
otherwise, a fixed sample, and its record in the sampling loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from ddfenics.materials import DruckerPragerOracle
from ddfenics.materials.j2 import J2Plasticity
from ddfenics.materials.oracle import ModelOracle
from ddfenics.data.loading_path import LoadingPath
from ddfenics.sampling.consistency import ConsistencyCheck, consistency_error


@dataclass
class FakeResults:
    """The part of a DDResults file the check reads: element fields per step, regions."""

    eps: np.ndarray            # (steps, cells, 6)
    sig: np.ndarray
    cell_region: np.ndarray
    region_names: list
    initial_eps: np.ndarray | None = None
    initial_sig: np.ndarray | None = None
    path: str = "fake.h5"

    @property
    def n_steps(self) -> int:
        return self.eps.shape[0]

    def cell_field(self, name):
        return {"eps": self.eps, "sig": self.sig}[name]

    def cell_average(self, values):   # one point per cell
        return values


def _responses(oracle, paths_eps, start_eps, start_sig):
    """The oracle's stresses along strain paths (cells, steps, 6) under full strain control."""
    out = []
    for e0, s0, e in zip(start_eps, start_sig, paths_eps):
        p = LoadingPath.from_states(np.vstack([e0, e]), np.vstack([s0, np.zeros_like(e)]), np.zeros(6, bool))
        out.append(oracle.run(p).stress[1:])
    return np.array(out)


def _j2_results(n_cells=12, steps=6, seed=1):
    oracle = ModelOracle(J2Plasticity(yield_stress=250.0, isotropic_hardening=2e3, kinematic_hardening=8e3))
    rng = np.random.default_rng(seed)
    eps = np.cumsum(rng.normal(0, 6e-4, (n_cells, steps, 6)), axis=1)   # plastic, with turns
    zero = np.zeros((n_cells, 6))
    sig = _responses(oracle, eps, zero, zero)
    res = FakeResults(eps.transpose(1, 0, 2).copy(), sig.transpose(1, 0, 2).copy(), np.zeros(n_cells, int), ["m"])
    return res, oracle


def test_the_oracles_own_responses_are_consistent_and_a_perturbation_is_measured():
    res, oracle = _j2_results()
    exact = consistency_error(res, {"m": oracle}, sample_size=12)
    assert exact.error < 1e-12 and max(exact.per_step) < 1e-12 and exact.n_experiments == 12
    delta = 0.01
    res.sig = res.sig * (1 + delta)                  # sig_dd = (1 + delta) sig_o: e = delta exactly
    off = consistency_error(res, {"m": oracle}, sample_size=12)
    assert off.error == pytest.approx(delta, rel=1e-9)
    assert off.per_region["m"]["error"] == pytest.approx(delta, rel=1e-9)
    assert all(e == pytest.approx(delta, rel=1e-9) for e in off.per_step)
    rec = off.record()
    assert rec["consistency_error"] == off.error and rec["consistency_experiments"] == 12


def test_the_sample_is_fixed_and_holds_the_named_cells():
    res, oracle = _j2_results(n_cells=40)
    res.cell_region = np.arange(40) % 2
    res.region_names = ["a", "b"]
    check = ConsistencyCheck(sample_size=5, seed=3)
    first = check.sample(res, "a", cells=[2, 4])
    assert np.array_equal(first, check.sample(res, "a", cells=[2, 4]))
    assert {2, 4} <= set(first.tolist()) and 5 <= first.size <= 7 and np.all(first % 2 == 0)
    assert not np.array_equal(first, ConsistencyCheck(sample_size=5, seed=4).sample(res, "a", cells=[2, 4]))
    with pytest.raises(ValueError, match=r"cells \[3\] are not in region 'a'"):
        check.sample(res, "a", cells=[3])
    with pytest.raises(ValueError, match="oracles for regions \\['c'\\]"):
        check.run(res, {"c": oracle})
    with pytest.raises(ValueError, match="sample_size must be a non-negative integer"):
        ConsistencyCheck(sample_size=-1)


def test_paths_start_at_the_stored_initial_state():
    """History data: the oracle's paths start at the initial (consolidated) state; the DD
    stresses along the consolidated oracle's own responses are consistent."""
    oracle = DruckerPragerOracle()
    sig0 = np.array([-100.0, -100.0, -100.0, 0, 0, 0])
    e0 = oracle.run(LoadingPath.from_states(np.zeros((2, 6)), np.vstack([np.zeros(6), np.zeros(6)]),
                                            np.zeros(6, bool))).strain[0]
    n, steps = 6, 5
    inc = np.zeros((n, steps, 6))
    inc[:, :, 2] = -np.linspace(1, 2, n)[:, None] * 1e-3
    eps = e0 + np.cumsum(inc, axis=1)
    start = np.broadcast_to(e0, (n, 6))
    sig = _responses(oracle, eps, start, np.broadcast_to(sig0, (n, 6)))
    res = FakeResults(eps.transpose(1, 0, 2).copy(), sig.transpose(1, 0, 2).copy(), np.zeros(n, int), ["m"],
                      initial_eps=start.copy(), initial_sig=np.broadcast_to(sig0, (n, 6)).copy())
    assert consistency_error(res, {"m": oracle}, sample_size=n).error < 1e-10
