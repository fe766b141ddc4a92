"""Drucker-Prager oracle: return mapping, tangent, exact energetics (eq. 16), mixed control."""

from __future__ import annotations

import numpy as np
import pytest

from ddfenics.data.loading_path import LoadingPath
from ddfenics.materials import (DriverConvergenceError, DruckerPrager, DruckerPragerOracle, drive,
                                isotropic_stress)
from ddfenics.materials.drucker_prager import APEX, CONE, ELASTIC, IDENTITY
from ddfenics.data.notation import deviatoric_strain, deviatoric_stress, pressure, volumetric_strain
from ddfenics.oracle import LinearElasticOracle, Oracle
from ddfenics.data.response import ResponsePath

P0 = 100.0
SIG0 = isotropic_stress(P0)
TRIAXIAL = np.array([1, 1, 0, 1, 1, 1], dtype=bool)      # eps_zz controlled, other stresses held


def triaxial(n: int, deps_zz: float | np.ndarray) -> LoadingPath:
    inc = np.zeros((n, 6))
    inc[:, 2] = deps_zz
    return LoadingPath(inc, TRIAXIAL)


def increments(r: ResponsePath) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-row mid-point work, free-energy change and dissipation change."""
    W = 0.5 * np.einsum("ki,ki->k", r.stress[1:] + r.stress[:-1], np.diff(r.strain, axis=0))
    return W, np.diff(r.free_energy), np.diff(r.dissipation)


def plastic_strain(model: DruckerPrager, r: ResponsePath) -> np.ndarray:
    """eps_p = eps - C^{-1} sigma, from the response alone (3D)."""
    return r.strain - np.linalg.solve(model.C, r.stress.T).T


def random_states(model: DruckerPrager, n: int, seed: int, scale: float = 2e-3):
    """Points pre-loaded plastically from the isotropic state, then given a random step."""
    rng = np.random.default_rng(seed)
    st0 = model.initial_state(n, SIG0)
    eps1 = st0.strain + rng.normal(0.0, scale, (n, 6))
    _, _, st1 = model.update(eps1, st0)
    eps2 = eps1 + rng.normal(0.0, scale / 2, (n, 6))
    return st1, eps2


# ---------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("kwargs, match", [
    (dict(E=-1.0), "Young"), (dict(nu=0.5), "Poisson"), (dict(friction_angle=0.0), "friction"),
    (dict(dilatancy_angle=35.0), "dilatancy"), (dict(dilatancy_angle=0.0), "dilatancy"),
    (dict(cohesion=-1.0), "cohesion"), (dict(hardening=-1.0), "hardening"),
    (dict(E=np.nan), "finite")])
def test_invalid_parameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DruckerPrager(**kwargs)


def test_initial_state_outside_the_elastic_domain_is_rejected():
    with pytest.raises(ValueError, match="outside the elastic domain"):
        DruckerPrager().initial_state(1, [-100.0, -100.0, -500.0, 0, 0, 0])
    with pytest.raises(ValueError, match="3D Mandel"):
        DruckerPragerOracle(initial_stress=isotropic_stress(P0, 3))


# ---------------------------------------------------------------------------- return mapping
def test_elastic_range_equals_linear_elasticity():
    """Mixed-control path inside the cone: identical to the linear elastic oracle, D = 0."""
    model = DruckerPrager()
    rng = np.random.default_rng(1)
    inc = rng.normal(0.0, 5e-5, (30, 6))
    mask = rng.random((30, 6)) < 0.5
    inc[mask] = rng.normal(0.0, 2.0, mask.sum())                   # kPa on stress-controlled ones
    eps0 = model.initial_state(1, SIG0).strain[0]
    path = LoadingPath(inc, mask, initial_strain=eps0)
    r = drive(model, path, SIG0)
    ref = LinearElasticOracle(model.E, model.nu).run(path)
    assert np.abs(r.stress - ref.stress).max() <= 1e-10 * P0
    assert np.abs(r.strain - ref.strain).max() <= 1e-12
    assert np.abs(r.free_energy - ref.free_energy).max() <= 1e-12 * ref.free_energy.max()
    assert np.all(r.dissipation == 0.0)


def test_return_mapping_consistency_on_cone_and_apex():
    model = DruckerPrager(cohesion=5.0, hardening=800.0, refine=False)
    st1, eps2 = random_states(model, 4000, seed=2)
    _, _, st2 = model.update(eps2, st1)
    counts = np.bincount(st2.regime, minlength=3)
    assert counts.min() > 100, counts
    f = model.yield_function(st2.stress, st2.plastic_strain)
    scale = np.abs(st2.stress).max(axis=1) + model.k
    plastic = st2.regime != ELASTIC
    assert np.all(np.abs(f[plastic]) <= 1e-12 * scale[plastic])
    assert np.all(f[~plastic] <= 1e-12 * scale[~plastic])
    # apex: relative stress xi = s - X vanishes and p = -k/M
    apex = st2.regime == APEX
    xi = st2.stress + pressure(st2.stress)[:, None] * IDENTITY - model.back_stress(st2)
    assert np.abs(xi[apex]).max() <= 1e-12 * P0
    assert np.abs(pressure(st2.stress[apex]) + model.k / model.M).max() <= 1e-12 * P0
    # cone: plastic flow along dg/dsigma, tr(deps_p) = M_psi * |deps_p|_s  (dilatancy)
    cone = st2.regime == CONE
    dep = st2.plastic_strain[cone] - st1.plastic_strain[cone]
    dlam = deviatoric_strain(dep)
    assert np.allclose(volumetric_strain(dep), model.M_psi * dlam, rtol=1e-10, atol=0)
    # non-plastic points keep their plastic strain exactly
    assert np.array_equal(st2.plastic_strain[~plastic], st1.plastic_strain[~plastic])


@pytest.mark.parametrize("ncomp", [6, 3])
def test_consistent_tangent_matches_finite_differences(ncomp):
    model = DruckerPrager(cohesion=5.0, hardening=800.0, refine=False)
    st1, eps2 = random_states(model, 600, seed=3)
    idx = slice(None) if ncomp == 6 else [0, 1, 5]
    eps2 = eps2[:, idx]            # plane strain: out-of-plane strains held at their state values
    _, T, st2 = model.update(eps2, st1)
    h = 1e-8
    Tfd = np.empty_like(T)
    same = np.ones(len(eps2), dtype=bool)
    for j in range(ncomp):
        d = np.zeros(ncomp)
        d[j] = h
        sp, _, a = model.update(eps2 + d, st1)
        sm, _, b = model.update(eps2 - d, st1)
        Tfd[:, :, j] = (sp - sm) / (2 * h)
        same &= (a.regime == st2.regime) & (b.regime == st2.regime)
    for regime in (ELASTIC, CONE, APEX):
        sel = same & (st2.regime == regime)
        assert sel.sum() > 20, (regime, sel.sum())
        err = np.linalg.norm(T[sel] - Tfd[sel], axis=(1, 2)) / np.linalg.norm(T[sel], axis=(1, 2))
        assert err.max() < 1e-5, (regime, err.max())


def test_model_energy_balance_is_exact_per_update():
    """Identity (*): mid-point work - dA = dD to round-off, for arbitrary (coarse) steps."""
    model = DruckerPrager(cohesion=5.0, hardening=800.0, refine=False)
    st1, eps2 = random_states(model, 4000, seed=4)
    sig2, _, st2 = model.update(eps2, st1)
    W = 0.5 * np.einsum("mi,mi->m", st1.stress + sig2, eps2 - st1.strain)
    dA = st2.free_energy - st1.free_energy
    dD = st2.dissipation - st1.dissipation
    scale = np.maximum.reduce([np.abs(W), np.abs(dA), st1.free_energy, st2.free_energy])
    assert np.all(np.abs(W - dA - dD) <= 1e-13 * scale)
    assert np.all(dD[st2.regime == ELASTIC] == 0.0)


# ---------------------------------------------------------------------------- driver, oracle
def test_drained_triaxial_mixed_control_and_energy_balance():
    model = DruckerPrager()
    r = drive(model, triaxial(150, -1e-3), SIG0)
    eps0 = model.initial_state(1, SIG0).strain[0]
    assert np.abs(r.strain[:, 2] - (eps0[2] - 1e-3 * np.arange(151))).max() <= 1e-15
    assert np.abs(r.stress[:, :2] + P0).max() <= 1e-8 * P0
    assert np.abs(r.stress[:, 3:]).max() <= 1e-8 * P0
    W, dA, dD = increments(r)
    scale = max(np.abs(r.free_energy).max(), r.dissipation.max())
    assert np.abs(W - dA - dD).max() <= 1e-13 * scale                         # per increment
    work = r.diagnostics["external_work"]
    assert np.abs(work - (r.free_energy - r.free_energy[0]) - r.dissipation).max() <= 1e-12 * scale
    assert dD.min() >= 0.0 and r.dissipation[-1] > 0.0
    assert np.array_equal(r.diagnostics["frictional_dissipation"], r.dissipation)
    # substeps: rows still satisfy eq. (16) exactly; the fine sum differs by quadrature error
    r4 = drive(model, triaxial(150, -1e-3), SIG0, substeps=4)
    W4, dA4, dD4 = increments(r4)
    assert np.abs(W4 - dA4 - dD4).max() <= 1e-13 * scale
    fine = r4.diagnostics["frictional_dissipation"][-1]
    assert 0 < abs(fine - r4.dissipation[-1]) <= 1e-3 * fine


@pytest.mark.parametrize("cohesion", [0.0, 10.0])
def test_triaxial_limit_matches_the_mohr_coulomb_compression_meridian(cohesion):
    phi = 35.0
    model = DruckerPrager(friction_angle=phi, dilatancy_angle=10.0, cohesion=cohesion,
                          hardening=0.0)
    r = drive(model, triaxial(80, -1e-3), SIG0)
    s1, s3 = -r.stress[-1, 2], -r.stress[-1, 0]                  # compression-positive
    sphi = np.sin(np.radians(phi))
    expected = s3 * (1 + sphi) / (1 - sphi) + 2 * cohesion * np.cos(np.radians(phi)) / (1 - sphi)
    assert abs(s1 - expected) <= 1e-10 * expected
    # perfect plasticity: the stress stays at the limit
    assert np.abs(r.stress[-20:] - r.stress[-1]).max() <= 1e-9 * expected


def test_hardening_law_and_dilatancy_on_triaxial_path():
    """q = M p + k + H eps_p_s, and tr(d eps_p) = M_psi d eps_p_s > 0 (psi > 0 dilates)."""
    model = DruckerPrager(hardening=2000.0, cohesion=3.0)
    r = drive(model, triaxial(100, -1e-3), SIG0)
    ep = plastic_strain(model, r)
    eps_s = deviatoric_strain(ep)
    plastic = eps_s > 1e-10
    assert plastic.sum() > 80
    q, p = deviatoric_stress(r.stress), pressure(r.stress)
    assert np.abs(q - model.M * p - model.k - model.H * eps_s)[plastic].max() <= 1e-9 * q.max()
    dvol, dshear = np.diff(volumetric_strain(ep)), np.diff(eps_s)
    grow = dshear > 1e-10
    assert np.allclose(dvol[grow], model.M_psi * dshear[grow], rtol=1e-7, atol=0)
    assert np.all(dvol[grow] > 0)
    # a larger dilatancy angle dilates more
    r2 = drive(DruckerPrager(hardening=2000.0, cohesion=3.0, dilatancy_angle=20.0),
               triaxial(100, -1e-3), SIG0)
    ev, ev2 = volumetric_strain(r.strain), volumetric_strain(r2.strain)
    assert ev2[-1] > ev[-1] > ev[0]


def test_simple_shear_like_path_holds_the_other_stresses():
    model = DruckerPrager()
    inc = np.zeros((120, 6))
    inc[:, 4] = 1e-4                                              # Mandel sqrt2 * eps_xz
    r = drive(model, LoadingPath(inc, [1, 1, 1, 1, 0, 1]), SIG0)
    held = np.array([0, 1, 2, 3, 5])
    assert np.abs(r.stress[:, held] - SIG0[held]).max() <= 1e-8 * P0
    assert np.abs(r.strain[:, 4] - 1e-4 * np.arange(121)).max() <= 1e-15
    W, dA, dD = increments(r)
    assert np.abs(W - dA - dD).max() <= 1e-13 * r.dissipation.max()
    assert dD.min() >= 0 and r.dissipation[-1] > 0
    assert np.diff(volumetric_strain(r.strain))[-50:].min() > 0   # dilates under shear


def test_control_mask_changing_midway():
    """xx: stress -> strain control at k=30; zz: strain -> stress control at k=60."""
    model = DruckerPrager()
    n = 90
    inc = np.zeros((n, 6))
    inc[:60, 2] = -2e-4
    inc[60:, 2] = 0.5                                             # unload sigma_zz by 0.5 kPa/step
    mask = np.tile(TRIAXIAL, (n, 1))
    mask[30:, 0] = False
    mask[60:, 2] = True
    r = drive(model, LoadingPath(inc, mask), SIG0)
    assert np.all(r.strain[31:, 0] == r.strain[30, 0])            # eps_xx held where it was
    assert np.abs(r.stress[:31, 0] + P0).max() <= 1e-8 * P0
    target_zz = r.stress[60, 2] + 0.5 * np.arange(1, 31)
    assert np.abs(r.stress[61:, 2] - target_zz).max() <= 1e-8 * P0
    assert np.abs(r.strain[1:61, 2] - (r.strain[0, 2] - 2e-4 * np.arange(1, 61))).max() <= 1e-15
    held = np.array([1, 3, 4, 5])
    assert np.abs(r.stress[:, held] - SIG0[held]).max() <= 1e-8 * P0
    W, dA, dD = increments(r)
    assert np.abs(W - dA - dD).max() <= 1e-13 * r.dissipation.max() and dD.min() >= 0


def test_load_unload_reload():
    """Unloading and reloading below the previous maximum are elastic (dD = 0 exactly);
    reloading yields again where the previous loading stopped."""
    model = DruckerPrager()
    d = np.concatenate([np.full(40, -2.5e-4), np.full(10, 2.5e-4), np.full(30, -2.5e-4)])
    r = drive(model, triaxial(80, d), SIG0)
    W, dA, dD = increments(r)
    q = deviatoric_stress(r.stress)
    assert dD[:40].max() > 0 and dD[60:].min() > 0                # plastic loading / reloading
    assert np.all(dD[40:60] == 0.0)                               # unloading and elastic reloading
    assert dD.min() >= 0
    assert abs(r.strain[60, 2] - r.strain[40, 2]) <= 1e-15
    assert np.abs(r.stress[60] - r.stress[40]).max() <= 1e-8 * q[40]  # back at the previous max
    assert q[41:60].max() < q[40] < q[61]
    assert np.abs(W - dA - dD).max() <= 1e-13 * r.dissipation.max()


def test_plane_strain_path_matches_the_3d_embedding():
    model = DruckerPrager(cohesion=2.0)
    n = 60
    inc2 = np.zeros((n, 3))
    inc2[:, 1] = -2e-4
    inc2[:, 2] = 5e-5
    mask2 = np.array([1, 0, 1], dtype=bool)                       # sigma_xx, eps_yy, sigma_xy
    inc3 = np.zeros((n, 6))
    inc3[:, [0, 1, 5]] = inc2
    mask3 = np.array([1, 0, 0, 0, 0, 1], dtype=bool)
    r2 = drive(model, LoadingPath(inc2, mask2), SIG0)
    r3 = drive(model, LoadingPath(inc3, mask3), SIG0)
    assert np.abs(r2.stress - r3.stress[:, [0, 1, 5]]).max() <= 1e-9 * P0
    assert np.abs(r2.free_energy - r3.free_energy).max() <= 1e-12 * r3.free_energy.max()
    assert np.abs(r2.dissipation - r3.dissipation).max() <= 1e-12 * r3.dissipation.max()
    assert r3.dissipation[-1] > 0


def test_newton_failure_names_the_increment():
    """Stress control beyond the perfectly plastic limit has no solution."""
    model = DruckerPrager(hardening=0.0)
    q_limit = model.M * P0 / (1 - model.M / 3)                    # drained: p = p0 + q/3
    dq = 7.0
    inc = np.zeros((45, 6))
    inc[:, 2] = -dq
    k_fail = int(np.floor(q_limit / dq))                          # first target above the limit
    assert dq * k_fail < q_limit - 1.0 and dq * (k_fail + 1) > q_limit + 1.0
    with pytest.raises(DriverConvergenceError, match=f"increment {k_fail}") as exc:
        drive(model, LoadingPath(inc, np.ones(6, dtype=bool)), SIG0, max_bisections=3)
    assert exc.value.increment == k_fail


def test_coarse_plastic_reversal_is_reported():
    """A single plastic increment from compression to extension makes eq. (16) negative."""
    d = np.concatenate([np.full(10, -1e-3), [0.05]])
    with pytest.raises(ValueError, match="increment 10: the mid-point dissipation"):
        drive(DruckerPrager(), triaxial(11, d), SIG0)


def test_oracle_protocol(tmp_path):
    oracle = DruckerPragerOracle(initial_stress=SIG0)
    assert isinstance(oracle, Oracle)
    paths = [LoadingPath(triaxial(20, -5e-4).increments, TRIAXIAL, metadata={"cluster": c})
             for c in range(3)]
    paths[1] = LoadingPath(paths[1].increments * 2, TRIAXIAL, metadata={"cluster": 1})
    out = oracle.run_many(paths)
    assert [o.metadata["cluster"] for o in out] == [0, 1, 2]
    assert out[0].metadata["model"] == "drucker_prager"
    assert out[0].metadata["parameters"]["friction_angle"] == 35.0
    assert np.array_equal(out[0].stress, out[2].stress)
    assert out[1].dissipation[-1] > out[0].dissipation[-1] > 0
    back = ResponsePath.load(out[1].save(tmp_path / "r.npz"))
    assert np.array_equal(back.dissipation, out[1].dissipation)
    assert set(back.diagnostics) == {"external_work", "frictional_dissipation"}


def test_oracle_strain_origin():
    path = LoadingPath(triaxial(5, -1e-3).increments, TRIAXIAL)
    ref = DruckerPragerOracle(initial_stress=SIG0).run(path)
    free = DruckerPragerOracle(initial_stress=SIG0, strain_origin="stress_free").run(path)
    assert np.array_equal(ref.strain[0], np.zeros(6))
    assert np.allclose(free.strain - free.strain[0], ref.strain, atol=1e-15)
    assert np.allclose(free.strain[0], DruckerPrager().initial_state(1, SIG0).strain[0])
    with pytest.raises(ValueError, match="strain_origin"):
        DruckerPragerOracle(strain_origin="zero")


# ---------------------------------------------------------------------------- cohesion softening
#: a softening band without hardening, whose residual is the Mohr-Coulomb limit with c_r (kPa)
BAND = dict(friction_angle=20.0, dilatancy_angle=5.0, cohesion=40.0, hardening=0.0,
            residual_cohesion=10.0, softening_strain=0.3)
#: steep softening for pointwise checks: random steps end on both branches, cone and apex
STEEP = dict(cohesion=5.0, hardening=800.0, residual_cohesion=1.0, softening_strain=3e-3)


@pytest.mark.parametrize("kwargs, match", [
    (dict(cohesion=10.0, residual_cohesion=5.0), "both"), (dict(cohesion=10.0, softening_strain=0.1), "both"),
    (dict(cohesion=10.0, residual_cohesion=11.0, softening_strain=0.1), r"residual_cohesion must lie in \[0, cohesion"),
    (dict(cohesion=10.0, residual_cohesion=-1.0, softening_strain=0.1), "residual_cohesion"),
    (dict(cohesion=10.0, residual_cohesion=5.0, softening_strain=0.0), "softening_strain must be positive"),
    (dict(cohesion=100.0, residual_cohesion=0.0, softening_strain=1e-6), "too steep.*increase softening_strain")])
def test_invalid_softening_parameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DruckerPrager(**kwargs)


def test_softening_leaves_the_free_energy_and_the_hardening_model_unchanged():
    """α has no free-energy conjugate: A of a softening model equals A of the same model
    without softening; without softening α is recorded and nothing else changes."""
    soft, plain = DruckerPrager(**STEEP, refine=False), DruckerPrager(cohesion=5.0, hardening=800.0, refine=False)
    assert "residual_cohesion" not in plain.parameters and soft.parameters["softening_strain"] == 3e-3
    st1, eps2 = random_states(plain, 500, seed=5)
    sig_p, T_p, st_p = plain.update(eps2, st1)
    assert np.array_equal(soft.free_energy(st_p.strain, st_p.plastic_strain), st_p.free_energy)
    dalpha = st_p.shear_plastic_strain - st1.shear_plastic_strain
    assert np.allclose(dalpha, deviatoric_strain(st_p.plastic_strain - st1.plastic_strain), rtol=1e-12, atol=0)


def test_softening_return_mapping_on_both_branches_cone_and_apex():
    model = DruckerPrager(**STEEP, refine=False)
    st1, eps2 = random_states(model, 4000, seed=2)
    _, _, st2 = model.update(eps2, st1)
    alpha = st2.shear_plastic_strain
    # alpha accumulates the plastic shear strain sqrt(2/3)|dev d eps_p| (cone and apex alike)
    dep = st2.plastic_strain - st1.plastic_strain
    assert np.allclose(alpha - st1.shear_plastic_strain, deviatoric_strain(dep), rtol=1e-12, atol=1e-15)
    soft = alpha < model.alpha_res
    for regime in (CONE, APEX):
        for branch in (soft, ~soft):
            assert (branch & (st2.regime == regime)).sum() > 30
    f = model.yield_function(st2.stress, st2.plastic_strain, alpha)
    scale = np.abs(st2.stress).max(axis=1) + model.k
    plastic = st2.regime != ELASTIC
    assert np.all(np.abs(f[plastic]) <= 1e-12 * scale[plastic])
    assert np.all(f[~plastic] <= 1e-12 * scale[~plastic])
    apex = st2.regime == APEX
    assert np.abs(pressure(st2.stress[apex]) + model.cohesion_term(alpha[apex]) / model.M).max() <= 1e-12 * P0
    k = model.cohesion_term(alpha)
    assert np.allclose(k[~soft], model.k_res, rtol=1e-14) and np.all(k[soft] > model.k_res)


@pytest.mark.parametrize("ncomp", [6, 3])
def test_softening_tangent_matches_finite_differences(ncomp):
    """Cone and apex, softening and residual branch: the tangent of the new state's branch."""
    model = DruckerPrager(**STEEP, refine=False)
    st1, eps2 = random_states(model, 4000, seed=3)
    idx = slice(None) if ncomp == 6 else [0, 1, 5]
    eps2 = eps2[:, idx]
    _, T, st2 = model.update(eps2, st1)
    branch = lambda st: st.shear_plastic_strain < model.alpha_res  # noqa: E731
    h = 1e-9
    Tfd = np.empty_like(T)
    same = np.ones(len(eps2), dtype=bool)
    for j in range(ncomp):
        d = np.zeros(ncomp)
        d[j] = h
        sp, _, a = model.update(eps2 + d, st1)
        sm, _, b = model.update(eps2 - d, st1)
        Tfd[:, :, j] = (sp - sm) / (2 * h)
        same &= (a.regime == st2.regime) & (b.regime == st2.regime)
        same &= (branch(a) == branch(st2)) & (branch(b) == branch(st2))
    for regime in (ELASTIC, CONE, APEX):
        for on_soft in (True, False):
            sel = same & (st2.regime == regime) & (branch(st2) == on_soft)
            if regime == ELASTIC and not on_soft:
                continue
            assert sel.sum() > 20, (regime, on_soft, sel.sum())
            err = np.linalg.norm(T[sel] - Tfd[sel], axis=(1, 2)) / np.linalg.norm(T[sel], axis=(1, 2))
            assert err.max() < 1e-5, (regime, on_soft, err.max())


def test_softening_energy_balance_is_exact_per_update():
    model = DruckerPrager(**STEEP, refine=False)
    st1, eps2 = random_states(model, 4000, seed=4)
    sig2, _, st2 = model.update(eps2, st1)
    W = 0.5 * np.einsum("mi,mi->m", st1.stress + sig2, eps2 - st1.strain)
    dA = st2.free_energy - st1.free_energy
    dD = st2.dissipation - st1.dissipation
    scale = np.maximum.reduce([np.abs(W), np.abs(dA), st1.free_energy, st2.free_energy])
    assert np.all(np.abs(W - dA - dD) <= 1e-13 * scale)
    assert np.all(dD[st2.regime == ELASTIC] == 0.0)


@pytest.mark.parametrize("hardening", [0.0, 100.0])
def test_softening_triaxial_peak_and_residual(hardening):
    """Drained triaxial compression from p0: on every plastic row q = M p + k(α) + H α with
    α = εᵖ_s; the peak is at first yield, q_peak = (M p0 + k0)/(1 - M/3) (the Mohr-Coulomb
    compression meridian with c0); past α_r the residual line has c_r (with H = 0 the Mohr-
    Coulomb limit with c_r, where all the work is dissipated: dA = 0, dD = W)."""
    model = DruckerPrager(**{**BAND, "hardening": hardening})
    r = drive(model, triaxial(400, -1e-3), SIG0)
    q, p = deviatoric_stress(r.stress), pressure(r.stress)
    alpha = deviatoric_strain(plastic_strain(model, r))      # monotone proportional path
    plastic = alpha > 1e-12
    assert plastic.sum() > 390 and alpha[-1] > 1.2 * model.alpha_res
    line = model.M * p + model.cohesion_term(alpha) + model.H * alpha
    assert np.abs(q - line)[plastic].max() <= 1e-9 * q.max()
    assert np.abs(p - P0 - q / 3).max() <= 1e-8 * P0
    sphi, cphi = np.sin(np.radians(20.0)), np.cos(np.radians(20.0))
    q_peak = (model.M * P0 + model.k) / (1 - model.M / 3)
    assert q_peak == pytest.approx(P0 * (1 + sphi) / (1 - sphi) + 2 * 40.0 * cphi / (1 - sphi) - P0, rel=1e-12)
    first = int(np.argmax(plastic))
    assert q.argmax() == first and q_peak - 1.0 < q[first] <= q_peak      # softening from first yield
    W, dA, dD = increments(r)
    scale = max(np.abs(r.free_energy).max(), r.dissipation.max())
    assert np.abs(W - dA - dD).max() <= 1e-13 * scale and dD.min() >= 0.0
    residual = alpha[:-1] > model.alpha_res                          # increments from the plateau
    assert residual.sum() > 50
    if hardening == 0.0:
        s1 = -r.stress[-1, 2]
        assert s1 == pytest.approx(P0 * (1 + sphi) / (1 - sphi) + 2 * 10.0 * cphi / (1 - sphi), rel=1e-10)
        assert np.abs(dA[residual]).max() <= 1e-12 * scale
        assert np.abs(dD - W)[residual].max() <= 1e-12 * scale
    else:
        assert np.all(np.diff(q)[residual] > 0)                      # the residual line hardens


def test_softening_oracle_runs_the_workflow_histories():
    """The localise case's initial data (``workflows/inelastic_cylinder.py``): triaxial to 5 %,
    simple shear (eps_xz) to 15 % and plane-strain compression to 15 % under mixed control,
    the other stresses held; the energy balance closes per increment, D never decreases,
    the held stresses are held and the band's shear stress softens from its peak."""
    from support import workflow_module

    wf = workflow_module("inelastic_cylinder")
    band = wf.MATERIALS["localise"]["inside"]
    oracle = DruckerPragerOracle(band, initial_stress=SIG0, substeps=4)
    runs = [oracle.run(p) for p in (wf.monotonic_path("zz", 30, -0.05), wf.monotonic_path("xz", 30, np.sqrt(2) * 0.15),
                                     wf.plane_strain_path(30, -0.15))]
    data = wf.initial_data(oracle, 30, plane_strain=True)
    assert len(data) == 3 * 31                                        # three paths, each from the consolidated state
    for r in runs:
        W, dA, dD = increments(r)
        assert dD.min() >= 0.0 and np.abs(W - dA - dD).max() <= 1e-12 * r.dissipation.max()
    tri, shear, plane = runs
    assert np.allclose(plane.strain[:, 1], 0.0, atol=1e-15) and np.allclose(plane.stress[:, 0], -P0, rtol=1e-10)
    assert np.all(-plane.stress[1:, 1] > P0)                           # the plane-strain constraint loads yy
    tau = shear.stress[:, 4] / np.sqrt(2)
    assert tau.argmax() < 29 and tau[-1] < tau.max()                  # the shear stress softens
