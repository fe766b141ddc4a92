"""Steps whose dissipation would fall are refined (materials.mandel_points.refined_step): D
never decreases, other steps are untouched, refined steps approach the finely integrated path."""

from __future__ import annotations

import numpy as np
import pytest

from ddfenics.materials import DruckerPrager, isotropic_stress
from ddfenics.materials.j2 import J2Plasticity
from ddfenics.materials.mandel_points import dissipation_falls

MODELS = {
    "drucker_prager": (dict(cohesion=5.0, hardening=800.0), DruckerPrager, 100.0, 2e-3),
    "j2": (dict(E=2e5, nu=0.3, yield_stress=250.0, isotropic_hardening=2e4, kinematic_hardening=1e3),
           J2Plasticity, 50.0, 6e-3),
}


def coarse_steps(name: str, n: int = 3000, seed: int = 7):
    """Both variants of a model, points pre-loaded plastically, and coarse reversing steps
    (the pre-load reversed and more) from there."""
    kw, cls, p0, scale = MODELS[name]
    single, refined = cls(**kw, refine=False), cls(**kw)
    rng = np.random.default_rng(seed)
    st0 = single.initial_state(n, isotropic_stress(p0))
    load = rng.normal(0.0, scale, (n, 6))
    _, _, st1 = single.update(st0.strain + load, st0)
    eps2 = st1.strain - rng.uniform(0.5, 2.0, (n, 1)) * load
    return single, refined, st1, eps2


def fine(model, state, eps, substeps: int = 512):
    """The straight strain path integrated in ``substeps`` equal one-step updates."""
    for k in range(1, substeps + 1):
        sig, _, state = model.update(state.strain + (eps - state.strain) / (substeps - k + 1), state)
    return sig, state


@pytest.mark.parametrize("name", sorted(MODELS))
def test_dissipation_never_falls_and_other_steps_are_untouched(name):
    single, refined, st1, eps2 = coarse_steps(name)
    s1, T1, one = single.update(eps2, st1)
    s2, T2, two = refined.update(eps2, st1)
    falls = dissipation_falls(st1, one)
    assert falls.sum() > 100, falls.sum()                     # the case is a real test
    assert not dissipation_falls(st1, two).any()
    assert np.all(two.dissipation >= st1.dissipation)
    keep = ~falls
    assert np.array_equal(s1[keep], s2[keep]) and np.array_equal(T1[keep], T2[keep])
    assert np.array_equal(one.dissipation[keep], two.dissipation[keep])
    # a function of (state, strain): repeated updates agree exactly
    s3, _, again = refined.update(eps2, st1)
    assert np.array_equal(s2, s3) and np.array_equal(two.dissipation, again.dissipation)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_refined_steps_approach_the_finely_integrated_path(name):
    single, refined, st1, eps2 = coarse_steps(name, n=600)
    _, _, one = single.update(eps2, st1)
    falls = dissipation_falls(st1, one)
    s_fine, st_fine = fine(single, st1, eps2)
    s2, _, two = refined.update(eps2, st1)
    # these reversals end on the stress of the fine path already (to 1e-9); the dissipation
    # of the single step falls, the refined one approaches the fine path's
    err = np.linalg.norm(s2[falls] - s_fine[falls], axis=1) / np.linalg.norm(s_fine[falls], axis=1)
    assert err.max() < 1e-9, err.max()
    dD_fine = st_fine.dissipation[falls] - st1.dissipation[falls]
    assert np.all(dD_fine >= 0)
    assert (np.median(np.abs(two.dissipation[falls] - st_fine.dissipation[falls]))
            < 0.5 * np.median(np.abs(one.dissipation[falls] - st_fine.dissipation[falls])))


def test_refine_is_in_the_repr_only_when_off():
    assert "refine" not in repr(DruckerPrager())
    assert "refine=False" in repr(J2Plasticity(refine=False))
