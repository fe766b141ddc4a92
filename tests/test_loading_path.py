"""LoadingPath.quantised: paths that differ by round-off become the same request (issue 37)."""

import numpy as np
import pytest

from ddfenics.data.loading_path import QUANTUM_DIGITS, LoadingPath


def _mixed_path(rng: np.random.Generator) -> LoadingPath:
    """eps_zz controlled (increments ~1e-3), the other components stress-controlled (~1e2,
    with round-off noise where the stress is held), 12 increments."""
    inc = np.zeros((12, 6))
    inc[:, 2] = -1e-3 * rng.uniform(0.5, 1.5, 12)
    inc[:, :2] = 1e2 * rng.uniform(-1, 1, (12, 2))
    inc[:, 3:] = 1e-13 * rng.standard_normal((12, 3))
    mask = np.ones(6, dtype=bool)
    mask[2] = False
    return LoadingPath(inc, mask, initial_strain=1e-4 * rng.standard_normal(6),
                       initial_stress=-1e2 * rng.uniform(0.9, 1.1, 6), metadata={"cluster": 3})


def test_round_off_of_a_path_leaves_its_quantised_values_alone():
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(200):
        path = _mixed_path(rng)
        noisy = LoadingPath(path.increments * (1 + 1e-14 * rng.standard_normal(path.increments.shape)),
                            path.stress_controlled, path.initial_strain * (1 + 1e-14),
                            path.initial_stress * (1 - 1e-14), metadata=path.metadata)
        a, b = path.quantised(), noisy.quantised()
        hits += a.to_dict() == b.to_dict()
    assert hits == 200          # 200 paths x 96 values, ~1e-6 chance per value to straddle the grid


def test_quantised_values_lie_within_half_a_step_of_their_kind():
    path = _mixed_path(np.random.default_rng(3))
    q = path.quantised()
    strain, stress = ~path.stress_controlled, path.stress_controlled
    for kind, top in ((strain, 1e-3), (stress, 1e2)):
        step = 10.0 ** (np.floor(np.log10(np.abs(path.increments[kind]).max())) - QUANTUM_DIGITS + 1)
        assert step <= top * 10.0 ** (1 - QUANTUM_DIGITS) * 1.5
        assert np.abs(q.increments[kind] - path.increments[kind]).max() <= 0.5 * step * (1 + 1e-9)
    # the strain increments keep their own grid (not the stresses' 1e-6), the held stresses'
    # round-off (1e-13) falls to 0 on the stresses' grid
    assert np.all(q.increments[:, 2] != 0)
    assert np.all(q.increments[:, 3:] == 0)
    assert np.allclose(q.initial_strain, path.initial_strain, rtol=0, atol=1e-4 * 1e-7)
    assert q.metadata == path.metadata and q.metadata is not path.metadata
    assert np.array_equal(q.stress_controlled, path.stress_controlled)


def test_quantised_checks_its_digits():
    path = _mixed_path(np.random.default_rng(0))
    with pytest.raises(ValueError, match="digits"):
        path.quantised(0)
    assert path.quantised(15).to_dict() != path.quantised(3).to_dict()
