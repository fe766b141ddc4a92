r"""J2 plasticity with linear isotropic and kinematic hardening: closed forms, tangent, exact
energetics (eq. 16), plane strain, ideal data and the FE reference.

Closed forms (εᵖ = εᵖ_ax diag(1, -1/2, -1/2) by symmetry on the uniaxial paths, α = Σ|Δεᵖ_ax|,
H = H_iso + H_kin, G, K, λ the elastic constants):

* uniaxial stress σ = diag(s, 0, 0): ``q_ξ = |s - H_kin εᵖ_ax|``, so on first loading
  ``s = E ε`` up to σ_y, then ``s = σ_y + H εᵖ_ax``, ``ε = s/E + εᵖ_ax``:
  ``s = (E σ_y + E H ε)/(E + H)``, tangent ``E H/(E + H)``. After loading to s_max
  (``α_max = (s_max - σ_y)/H``) the reverse yield is at ``s_rev = s_max - 2(σ_y + H_iso α_max)``
  (= s_max - 2σ_y for H_iso = 0, = -s_max for H_kin = 0) and the reverse plastic branch is
  ``s = H εᵖ_ax - σ_y - 2 H_iso α_max``.
* uniaxial strain ε = diag(e, 0, 0): ``q_ξ = |2G e - (3G + H_kin) εᵖ_ax|``; elastic
  ``σ_ax = (K + 4G/3) e``, ``σ_lat = λ e``; plastic ``εᵖ_ax = (2G e - σ_y)/(3G + H)``,
  ``σ_ax = (K + 4G/3) e - 2G εᵖ_ax``, ``σ_lat = λ e + G εᵖ_ax``; on unloading from e_max the
  reverse yield is at ``e_rev = ((3G + H_kin - H_iso) εᵖ_max - σ_y)/(2G)``, then
  ``εᵖ_ax = (2G e + σ_y + 2 H_iso εᵖ_max)/(3G + H)``.
* dissipation: ``Ḋ = σ_y α̇``; the discrete increment is ``σ_y Δα`` exactly for a proportional
  plastic step starting on the yield surface, so on a path whose yield points are rows
  ``D = σ_y α`` to round-off.

Tolerances: the closed forms hold to round-off for backward Euler on proportional paths (linear
hardening), the driver converges its stress-controlled components to 1e-11 relative, so 1e-8
relative; the energy identity (*) is algebraic: 1e-13 of the energy scale.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddfenics.data.loading_path import LoadingPath
from ddfenics.materials import J2Plasticity, J2PlasticityState, drive, isotropic_stress
from ddfenics.materials.j2 import ELASTIC, PLASTIC
from ddfenics.data.notation import deviatoric_strain, volumetric_strain

E, NU, SY = 2.0e5, 0.3, 200.0                                   # MPa
#: H_iso = H_kin = E/8: H = E/4, E/(E + H) = 0.8 (the energy path's yield points are rows)
MIXED = dict(isotropic_hardening=E / 8, kinematic_hardening=E / 8)
UNIAXIAL_STRESS = np.array([0, 1, 1, 1, 1, 1], dtype=bool)      # eps_xx controlled, other stresses 0
STRAIN = np.zeros(6, dtype=bool)                                 # every strain controlled


def j2(**kwargs) -> J2Plasticity:
    return J2Plasticity(**{"E": E, "nu": NU, "yield_stress": SY, **MIXED, **kwargs})


def xx_path(deps: np.ndarray, mask: np.ndarray = UNIAXIAL_STRESS) -> LoadingPath:
    inc = np.zeros((len(deps), 6))
    inc[:, 0] = deps
    return LoadingPath(inc, mask)


def increments(r):
    """Per-row mid-point work, free-energy change and dissipation change."""
    W = 0.5 * np.einsum("ki,ki->k", r.stress[1:] + r.stress[:-1], np.diff(r.strain, axis=0))
    return W, np.diff(r.free_energy), np.diff(r.dissipation)


def line_through(x, y, i, j):
    """Slope and intercept of the line through rows i and j."""
    m = (y[j] - y[i]) / (x[j] - x[i])
    return m, y[i] - m * x[i]


def uniaxial_strain_exact(model: J2Plasticity, e: np.ndarray):
    """Closed-form axial and lateral stress and axial plastic strain of uniaxial strain
    ``diag(e, 0, 0)`` along ``e``: monotonic loading to its maximum, then monotonic unloading
    (elastic, then reverse yielding); see the module doc."""
    G, K, Hk, Hi, H, sy = model.G, model.K, model.H_kin, model.H_iso, model.H, model.yield_stress
    lam = K - 2 * G / 3
    top = int(np.argmax(e))
    load = np.maximum(0.0, (2 * G * e - sy) / (3 * G + H))
    ep_max = load[top]
    e_rev = ((3 * G + Hk - Hi) * ep_max - sy) / (2 * G)
    unload = np.where(e >= e_rev, ep_max, (2 * G * e + sy + 2 * Hi * ep_max) / (3 * G + H))
    ep = np.where(np.arange(len(e)) <= top, load, unload)
    return (K + 4 * G / 3) * e - 2 * G * ep, lam * e + G * ep, ep


def random_states(model: J2Plasticity, n: int, seed: int, scale: float = 3e-3, step=5e-4):
    """Points pre-loaded plastically (back stress, α > 0), then given a random strain step
    (elastic or plastic, ``step`` ~ e_y/2 by default)."""
    rng = np.random.default_rng(seed)
    st0 = model.initial_state(n, isotropic_stress(50.0))
    eps1 = st0.strain + rng.normal(0.0, scale, (n, 6))
    _, _, st1 = model.update(eps1, st0)
    eps2 = eps1 + rng.normal(0.0, step, (n, 6))
    return st1, eps2


# ---------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("kwargs, match", [
    (dict(E=-1.0), "Young"), (dict(nu=0.5), "Poisson"), (dict(nu=-1.0), "Poisson"),
    (dict(yield_stress=0.0), "yield stress must be positive"),
    (dict(isotropic_hardening=-1.0), "isotropic hardening"), (dict(kinematic_hardening=-1.0), "kinematic hardening"),
    (dict(yield_tol=0.0), "yield_tol"), (dict(E=np.nan), "E must be finite"),
    (dict(kinematic_hardening=np.inf), "kinematic_hardening must be finite")])
def test_invalid_parameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        j2(**kwargs)


def test_parameters_and_repr():
    m = j2()
    assert m.parameters == dict(E=E, nu=NU, yield_stress=SY, isotropic_hardening=E / 8,
                                kinematic_hardening=E / 8, yield_tol=1e-12)
    assert repr(m) == "J2Plasticity(E=200000, nu=0.3, yield_stress=200, isotropic_hardening=25000, " \
                      "kinematic_hardening=25000, yield_tol=1e-12)"
    assert np.array_equal(m.elastic_stiffness(3), m.C[np.ix_([0, 1, 5], [0, 1, 5])])
    J2Plasticity(isotropic_hardening=0.0, kinematic_hardening=0.0)     # perfect plasticity is allowed


def test_initial_stress_outside_the_elastic_domain_is_rejected():
    m = j2()
    sig = np.zeros((3, 6))
    sig[:, :3] = -1e4                                  # any pressure is elastic (J2)
    sig[1, 0] += -1.01 * SY                            # q = 1.01 σ_y at point 1
    sig[2, 5] = 0.99 * SY / np.sqrt(1.5)              # Mandel shear, q = 0.99 σ_y: elastic
    with pytest.raises(ValueError, match=r"initial stress of point 1 lies outside the elastic domain"):
        m.initial_state(3, sig)
    st = m.initial_state(3, sig[[0, 2, 2]])
    assert np.allclose(m.C @ st.strain.T, sig[[0, 2, 2]].T, rtol=1e-13, atol=1e-10)
    assert np.all(st.dissipation == 0) and np.all(st.regime == ELASTIC) and isinstance(st, J2PlasticityState)
    with pytest.raises(ValueError, match="3D Mandel"):
        m.initial_state(1, [0.0, 0.0, 0.0])


# ---------------------------------------------------------------------------- uniaxial paths
@pytest.mark.parametrize("hardening", [MIXED, dict(isotropic_hardening=2e4, kinematic_hardening=0.0),
                                       dict(isotropic_hardening=0.0, kinematic_hardening=2e4)])
def test_uniaxial_stress_elastic_slope_yield_and_plastic_tangent(hardening):
    """Elastic slope E (lateral strain -ν ε), yield at σ_y, plastic tangent E H/(E + H)."""
    m = j2(**hardening)
    H = m.H
    r = drive(m, xx_path(np.full(30, 1.3e-4)))                   # yields between rows 7 and 8
    e, s = r.strain[:, 0], r.stress[:, 0]
    assert np.abs(r.stress[:, 1:]).max() <= 1e-11 * SY * 10
    elastic = E * e < SY
    assert elastic.sum() == 8
    assert np.abs(s[elastic] - E * e[elastic]).max() <= 1e-8 * SY
    assert np.abs(r.strain[elastic, 1:3] + NU * e[elastic, None]).max() <= 1e-8 * e.max()
    plastic = ~elastic
    assert np.abs(s[plastic] - (E * SY + E * H * e[plastic]) / (E + H)).max() <= 1e-8 * SY
    slope, icpt = line_through(e, s, 20, 29)
    assert slope == pytest.approx(E * H / (E + H), rel=1e-8)
    e_y = icpt / (E - slope)                                     # elastic line s = E e meets it
    assert E * e_y == pytest.approx(SY, rel=1e-8)
    # the plastic strain is deviatoric and α = εᵖ_xx
    ep = r.strain - np.linalg.solve(m.C, r.stress.T).T
    assert np.abs(volumetric_strain(ep)).max() <= 1e-12 * e.max()
    assert np.allclose(deviatoric_strain(ep[plastic]), ep[plastic, 0], rtol=1e-8, atol=0)


def test_uniaxial_strain_closed_form_loading_and_unloading():
    """All strains controlled: e up to 5 e_y, then down to -5 e_y (reverse yielding)."""
    m = j2()
    n = 25
    d = 5 * SY / (2 * m.G) / n                                   # yield at e_y = σ_y/(2G), row 5
    r = drive(m, xx_path(np.concatenate([np.full(n, d), np.full(2 * n, -d)]), STRAIN))
    e = r.strain[:, 0]
    assert np.abs(r.strain[:, 1:]).max() == 0.0
    ax, lat, ep = uniaxial_strain_exact(m, e)
    scale = np.abs(r.stress).max()
    assert np.abs(r.stress[:, 0] - ax).max() <= 1e-8 * scale
    assert np.abs(r.stress[:, 1:3] - lat[:, None]).max() <= 1e-8 * scale
    assert np.abs(r.stress[:, 3:]).max() == 0.0
    # every range is met: elastic, plastic, elastic unloading, reverse plastic
    e_rev = ((3 * m.G + m.H_kin - m.H_iso) * ep.max() - SY) / (2 * m.G)
    e_y = SY / (2 * m.G)                                         # row 5 is the yield point
    assert (e[:n] < (1 - 1e-9) * e_y).sum() == 5 and abs(e[5] - e_y) <= 1e-12 * e_y
    assert (e[n:] > e_rev).sum() > 5 and (e[n:] < e_rev).sum() > 20
    # the elastic-range slopes: (K + 4G/3) axial, λ lateral
    assert ax[3] / e[3] == pytest.approx(m.K + 4 * m.G / 3, rel=1e-12)
    assert lat[3] / e[3] == pytest.approx(m.K - 2 * m.G / 3, rel=1e-12)
    assert r.stress[3, 0] / e[3] == pytest.approx(E * (1 - NU) / ((1 + NU) * (1 - 2 * NU)), rel=1e-8)


@pytest.mark.parametrize("H_iso, H_kin", [(0.0, 2e4), (2e4, 0.0), (1.5e4, 0.5e4)])
def test_reverse_yield_bauschinger(H_iso, H_kin):
    """Uniaxial stress to s_max, then reversed: the unloading line (slope E) and the reverse
    plastic line (slope E H/(E + H)) meet at s_rev = s_max - 2(σ_y + H_iso α_max)."""
    m = j2(isotropic_hardening=H_iso, kinematic_hardening=H_kin)
    H = m.H
    n_load, d = 20, 2.5e-4                                        # to 5 e_y
    r = drive(m, xx_path(np.concatenate([np.full(n_load, d), np.full(50, -d)])))
    e, s = r.strain[:, 0], r.stress[:, 0]
    s_max = s[n_load]
    alpha_max = (s_max - SY) / H
    s_rev = s_max - 2 * (SY + H_iso * alpha_max)
    if H_iso == 0.0:
        assert s_rev == pytest.approx(s_max - 2 * SY, rel=1e-14)
    if H_kin == 0.0:
        assert s_rev == pytest.approx(-s_max, rel=1e-14)
    m_el, c_el = line_through(e, s, n_load, n_load + 1)
    m_pl, c_pl = line_through(e, s, len(e) - 10, len(e) - 1)
    assert m_el == pytest.approx(E, rel=1e-8)
    assert m_pl == pytest.approx(E * H / (E + H), rel=1e-8)
    e_cross = (c_pl - c_el) / (m_el - m_pl)
    assert m_el * e_cross + c_el == pytest.approx(s_rev, abs=1e-8 * s_max)
    # every reversed row: on the unloading line above s_rev, on the reverse plastic branch below
    ep = e - s / E
    rev = np.arange(len(e)) > n_load
    above = rev & (s > s_rev)
    assert above.sum() >= 2 and (rev & ~above).sum() >= 10
    assert np.abs(s[above] - (s_max + E * (e[above] - e[n_load]))).max() <= 1e-8 * s_max
    below = rev & ~above
    assert np.abs(s[below] - (H * ep[below] - SY - 2 * H_iso * alpha_max)).max() <= 1e-8 * s_max


# ---------------------------------------------------------------------------- return mapping, tangent
def test_radial_return_consistency():
    m = j2()
    st1, eps2 = random_states(m, 3000, seed=1)
    _, _, st2 = m.update(eps2, st1)
    plastic = st2.regime == PLASTIC
    assert 500 < plastic.sum() < 2900
    f = m.yield_function(st2.stress, st2.plastic_strain, st2.accumulated_plastic_strain)
    scale = np.abs(st2.stress).max(axis=1) + m.current_yield_stress(st2.accumulated_plastic_strain)
    assert np.all(np.abs(f[plastic]) <= 1e-12 * scale[plastic])
    assert np.all(f[~plastic] <= 1e-12 * scale[~plastic])
    dep = st2.plastic_strain - st1.plastic_strain
    dalpha = st2.accumulated_plastic_strain - st1.accumulated_plastic_strain
    assert np.abs(volumetric_strain(st2.plastic_strain)).max() <= 1e-15
    assert np.allclose(dalpha, deviatoric_strain(dep), rtol=1e-12, atol=1e-18)    # α̇ = sqrt(2/3)|ε̇ᵖ|
    # associative flow: Δεᵖ parallel to the new ξ = dev σ - X
    xi = st2.stress - st2.stress[:, :3].mean(axis=1, keepdims=True) * [1, 1, 1, 0, 0, 0] - m.back_stress(st2)
    cos = np.einsum("mi,mi->m", dep, xi)[plastic] / (np.linalg.norm(dep[plastic], axis=1)
                                                      * np.linalg.norm(xi[plastic], axis=1))
    assert np.abs(cos - 1).max() <= 1e-12
    assert np.array_equal(st2.plastic_strain[~plastic], st1.plastic_strain[~plastic])
    assert np.array_equal(st2.accumulated_plastic_strain[~plastic], st1.accumulated_plastic_strain[~plastic])


@pytest.mark.parametrize("ncomp", [6, 3])
@pytest.mark.parametrize("hardening", [MIXED, dict(isotropic_hardening=0.0, kinematic_hardening=0.0)])
def test_consistent_tangent_matches_finite_differences(ncomp, hardening):
    """From random plastic states (α > 0, X ≠ 0); perfect plasticity included."""
    m = j2(**hardening)
    st1, eps2 = random_states(m, 600, seed=3)
    idx = slice(None) if ncomp == 6 else [0, 1, 5]
    eps2 = eps2[:, idx]           # plane strain: out-of-plane strains held at their state values
    _, T, st2 = m.update(eps2, st1)
    assert np.abs(T - T.transpose(0, 2, 1)).max() <= 1e-12 * E       # symmetric
    h = 1e-8
    Tfd = np.empty_like(T)
    same = np.ones(len(eps2), dtype=bool)
    for j in range(ncomp):
        dj = np.zeros(ncomp)
        dj[j] = h
        sp, _, a = m.update(eps2 + dj, st1)
        sm, _, b = m.update(eps2 - dj, st1)
        Tfd[:, :, j] = (sp - sm) / (2 * h)
        same &= (a.regime == st2.regime) & (b.regime == st2.regime)
    for regime in (ELASTIC, PLASTIC):
        sel = same & (st2.regime == regime)
        assert sel.sum() > 50, (regime, sel.sum())
        err = np.linalg.norm(T[sel] - Tfd[sel], axis=(1, 2)) / np.linalg.norm(T[sel], axis=(1, 2))
        assert err.max() < 1e-6, (regime, err.max())


# ---------------------------------------------------------------------------- energetics
@pytest.mark.parametrize("hardening", [MIXED, dict(isotropic_hardening=0.0, kinematic_hardening=3e4)])
def test_model_energy_balance_is_exact_per_update(hardening):
    """Identity (*) for arbitrary coarse steps; the documented form of the increment,
    ΔD = ½Δα[σ_y + sqrt(3/2) ξ_a:N_b - R_a]; ΔD >= 0 for every step without H_iso."""
    m = j2(**hardening, refine=False)
    coarse = np.where(np.arange(3000) % 2, 3e-3, 3e-4)[:, None]       # half coarse, half small steps
    st1, eps2 = random_states(m, 3000, seed=4, step=coarse)
    sig2, _, st2 = m.update(eps2, st1)
    W = 0.5 * np.einsum("mi,mi->m", st1.stress + sig2, eps2 - st1.strain)
    dA = st2.free_energy - st1.free_energy
    dD = st2.dissipation - st1.dissipation
    scale = np.maximum.reduce([np.abs(W), np.abs(dA), st1.free_energy, st2.free_energy])
    assert np.all(np.abs(W - dA - dD) <= 1e-13 * scale)
    assert np.allclose(m.dissipation_increment(st1, st2), dD, rtol=1e-12, atol=1e-14 * scale.max())
    elastic = st2.regime == ELASTIC
    assert np.all(dD[elastic] == 0.0)
    # the documented closed form of the discrete increment
    dev = lambda a: a - a[:, :3].mean(axis=1, keepdims=True) * [1, 1, 1, 0, 0, 0]  # noqa: E731
    xi_a, xi_b = dev(st1.stress) - m.back_stress(st1), dev(st2.stress) - m.back_stress(st2)
    p = ~elastic
    N_b = xi_b[p] / np.linalg.norm(xi_b[p], axis=1, keepdims=True)
    dalpha = (st2.accumulated_plastic_strain - st1.accumulated_plastic_strain)[p]
    R_a = m.H_iso * st1.accumulated_plastic_strain[p]
    expected = 0.5 * dalpha * (SY + np.sqrt(1.5) * np.einsum("mi,mi->m", xi_a[p], N_b) - R_a)
    assert np.abs(dD[p] - expected).max() <= 1e-12 * scale.max()
    if m.H_iso == 0.0:
        assert dD.min() >= -1e-14 * scale.max()
    else:
        assert (dD < 0).sum() > 10                # coarse turning steps with R > 0 (documented)
    assert (elastic.sum() > 10) and (p.sum() > 1000)


def test_energy_balance_on_load_unload_reverse_reload_path():
    """Uniaxial stress, eps_xx in steps of e_y/10: load to 2 e_y, reverse to -1.2 e_y
    (reverse yield at -0.2 e_y), reload to 2.8 e_y (yield again at 1.2 e_y). With H = E/4 every
    yield point is a row, so every plastic step starts on the yield surface and the discrete
    D equals the continuous σ_y α (each plastic step: Δα = 0.8 Δε)."""
    m = j2()
    dlt = SY / E / 10
    steps = np.concatenate([np.full(20, 1.0), np.full(32, -1.0), np.full(40, 1.0)])
    r = drive(m, xx_path(dlt * steps))
    W, dA, dD = increments(r)
    scale = max(np.abs(r.free_energy).max(), r.dissipation.max())
    assert np.abs(W - dA - dD).max() <= 1e-13 * scale
    work = r.diagnostics["external_work"]
    assert np.abs(work - (r.free_energy - r.free_energy[0]) - r.dissipation).max() <= 1e-12 * scale
    assert np.array_equal(r.diagnostics["frictional_dissipation"], r.dissipation)
    # closed form: plastic increments k -> k+1 for k in [10, 20), [42, 52), [76, 92)
    k = np.arange(92)
    plastic = ((k >= 10) & (k < 20)) | ((k >= 42) & (k < 52)) | ((k >= 76) & (k < 92))
    assert np.all(dD[~plastic] == 0.0)                          # elastic increments: exactly 0
    assert dD.min() >= 0.0
    alpha = np.concatenate([[0.0], np.cumsum(np.where(plastic, 0.8 * dlt, 0.0))])
    assert np.abs(r.dissipation - SY * alpha).max() <= 1e-12 * SY * alpha[-1]
    # the same from the response alone: α = Σ|Δεᵖ_xx|, εᵖ = ε - C⁻¹σ
    ep_xx = r.strain[:, 0] - r.stress[:, 0] / E
    alpha_r = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(ep_xx)))])
    assert np.abs(r.dissipation - SY * alpha_r).max() <= 1e-9 * SY * alpha[-1]
    # the stress at the yield rows: σ_y, the reverse yield and the reload yield
    s = r.stress[:, 0]
    H = m.H
    s_max = SY + H * 0.8 * 10 * dlt
    assert s[20] == pytest.approx(s_max, rel=1e-10)
    assert s[42] == pytest.approx(s_max - 2 * (SY + m.H_iso * 0.8 * 10 * dlt), rel=1e-10)   # = -σ_y here
    # after the reverse plastic branch εᵖ = 0 (X = 0), α = 1.6 e_y: reload yield at σ_y + H_iso α
    assert abs(ep_xx[52]) <= 1e-12 * dlt and s[52] == pytest.approx(-(SY + m.H_iso * alpha[52]), rel=1e-10)
    assert s[76] == pytest.approx(SY + m.H_iso * alpha[76], rel=1e-10)


def test_coarse_plastic_reversal_is_reported_with_isotropic_hardening():
    """One plastic step from +5 e_y to -5 e_y (uniaxial strain): ΔD = -R_a Δα < 0 with
    isotropic hardening, which the driver reports; ΔD = 0 (θ = π) without it."""
    d = SY / (2 * j2().G)
    deps = np.concatenate([np.full(10, d / 2), [-10 * d]])
    with pytest.raises(ValueError, match="increment 10: the mid-point dissipation"):
        drive(j2(), xx_path(deps, STRAIN))
    r = drive(j2(isotropic_hardening=0.0), xx_path(deps, STRAIN))
    _, _, dD = increments(r)
    assert abs(dD[-1]) <= 1e-12 * r.dissipation[-2] and dD.min() >= -1e-12 * r.dissipation[-2]


def test_nonproportional_path_dissipation_tends_to_sigma_y_alpha():
    """Tension, then shear, then reversed shear in small steps (model level): eq. (16) per step,
    ΔD >= 0, and D = σ_y α up to the O(θ²) mid-point error of the turning steps."""
    m = j2()
    n = 300
    e_y = SY / E
    t = np.linspace(0, 1, n + 1)[1:]
    path = np.zeros((n, 6))
    path[:, 0] = 3 * e_y * np.minimum(t, 1 / 3) * 3
    path[:, 5] = np.sqrt(2) * 4 * e_y * np.sin(2 * np.pi * np.maximum(t - 1 / 3, 0) * 1.5)
    st = m.initial_state(1)
    for k in range(n):
        _, _, new = m.update(path[k][None], st)
        W = 0.5 * (st.stress + new.stress)[0] @ (new.strain - st.strain)[0]
        dA, dD = new.free_energy[0] - st.free_energy[0], new.dissipation[0] - st.dissipation[0]
        assert abs(W - dA - dD) <= 1e-13 * max(abs(W), new.free_energy[0], new.dissipation[0])
        assert dD >= 0.0 and (dD == 0.0 or new.regime[0] == PLASTIC)
        st = new
    alpha = st.accumulated_plastic_strain[0]
    assert alpha > 5 * e_y
    assert st.dissipation[0] == pytest.approx(SY * alpha, rel=1e-3)         # observed 5.5e-4 low


# ---------------------------------------------------------------------------- plane strain, data
def test_plane_strain_shapes_and_3d_embedding():
    m = j2()
    st0 = m.initial_state(4)
    eps = np.full((4, 3), 2e-3) * [1, -0.5, 0.5]
    sig, T, st = m.update(eps, st0)
    assert sig.shape == (4, 3) and T.shape == (4, 3, 3) and st.strain.shape == (4, 6)
    assert np.array_equal(st.strain[:, [0, 1, 5]], eps) and np.all(st.strain[:, [2, 3, 4]] == 0)
    assert np.all(st.regime == PLASTIC) and np.all(st.stress[:, 2] != 0)       # σ_zz in the state
    with pytest.raises(ValueError, match="strain must have shape"):
        m.update(np.zeros((4, 4)), st0)
    # a plane-strain mixed-control path equals its 3D embedding
    n = 60
    inc2 = np.zeros((n, 3))
    inc2[:, 1] = -4e-5
    inc2[:, 2] = 2e-5
    mask2 = np.array([1, 0, 0], dtype=bool)                       # sigma_xx held, eps_yy, eps_xy
    inc3 = np.zeros((n, 6))
    inc3[:, [0, 1, 5]] = inc2
    mask3 = np.array([1, 0, 0, 0, 0, 0], dtype=bool)
    r2, r3 = drive(m, LoadingPath(inc2, mask2)), drive(m, LoadingPath(inc3, mask3))
    assert np.abs(r2.stress - r3.stress[:, [0, 1, 5]]).max() <= 1e-9 * SY
    assert np.abs(r2.dissipation - r3.dissipation).max() <= 1e-12 * r3.dissipation.max()
    assert r3.dissipation[-1] > 0


def test_strain_path_data_with_j2():
    from ddfenics.materials.ideal_data import strain_path_data

    m = j2()
    rng = np.random.default_rng(5)
    steps, n_paths = 12, 5
    direction = rng.normal(0.0, 1.0, (n_paths, 1, 6))
    paths = direction * (3 * SY / E) * np.linspace(0, 1, steps + 1)[1:, None]   # proportional rays
    sig0 = isotropic_stress(100.0)
    data = strain_path_data(m, paths, sig0, n_target=n_paths * (steps + 1))
    assert len(data.strain) == n_paths * (steps + 1) and data.strain.shape[1] == 6
    # the last row of every data path is the model's own update along its given path
    st = m.initial_state(n_paths, sig0)
    eps0 = st.strain.copy()
    for k in range(steps):
        _, _, st = m.update(eps0 + paths[:, k], st)
    assert np.all(st.regime == PLASTIC)
    last = np.flatnonzero(data.step == steps)
    for i in last:
        j = int(np.argmin(np.abs(paths[:, -1] - data.strain[i]).max(axis=1)))
        assert np.array_equal(data.strain[i], paths[j, -1])
        assert np.abs(data.stress[i] - st.stress[j]).max() <= 1e-12 * SY
        assert data.dissipation[i] == pytest.approx(st.dissipation[j], rel=1e-14)
    for pid in range(n_paths):
        rows = np.flatnonzero(data.path_id == pid)
        rows = rows[np.argsort(data.step[rows])]
        e, s, A, D = data.strain[rows], data.stress[rows], data.free_energy[rows], data.dissipation[rows]
        W = 0.5 * np.einsum("ki,ki->k", s[1:] + s[:-1], np.diff(e, axis=0))
        assert np.abs(W - np.diff(A) - np.diff(D)).max() <= 1e-12 * max(A.max(), D.max())
        assert np.diff(D).min() >= 0.0 and D[-1] > 0


# ---------------------------------------------------------------------------- FE reference
def test_constitutive_fe_uniaxial_strain_load_unload():
    """A 2x2x2 box, u_z = e(t) z with u_x = u_y = 0 on the sides: homogeneous uniaxial strain
    along z. Load to 4 e_y, unload to -2 e_y (reverse yielding): every point has the
    closed-form stress (axial = zz), to 1e-8."""
    from dolfinx import fem
    from mpi4py import MPI

    from ddfenics.fem.bcs import Dirichlet
    from ddfenics.materials.fe import ConstitutiveFE
    from meshes import create_box
    from meshes.tags import BOTTOM, LATERAL, TOP

    m = j2()
    e_y = SY / (2 * m.G)
    n_load, n_unload = 6, 9
    e_of = np.concatenate([np.linspace(0, 4 * e_y, n_load + 1), np.linspace(4 * e_y, -2 * e_y, n_unload + 1)[1:]])
    lz = 1.0
    msh, ct, ft = create_box(MPI.COMM_WORLD, 1.0, 1.0, lz, 2, 2, 2)
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    value = lambda t: lz * float(np.interp(t, np.arange(len(e_of)), e_of))   # noqa: E731
    dirichlet = [Dirichlet(BOTTOM, 0.0, component=2), Dirichlet(TOP, value, component=2),
                 Dirichlet(LATERAL, 0.0, component=0), Dirichlet(LATERAL, 0.0, component=1)]
    fe = ConstitutiveFE(V, m, dirichlet, facet_tags=ft, cell_tags=ct)
    ax, lat, _ = uniaxial_strain_exact(m, e_of)
    scale = np.abs(ax).max()
    regimes = []
    for k in range(1, len(e_of)):
        fe.solve(k)
        sig = fe.stress
        assert np.abs(sig[:, 2] - ax[k]).max() <= 1e-8 * scale, k
        assert np.abs(sig[:, :2] - lat[k]).max() <= 1e-8 * scale, k
        assert np.abs(sig[:, 3:]).max() <= 1e-8 * scale, k
        regimes.append(set(np.unique(fe.states[0].regime)))
    assert {PLASTIC} in regimes[1:n_load] and {ELASTIC} in regimes[n_load:] and regimes[-1] == {PLASTIC}
    W, stored = fe.energy_balance
    assert W == pytest.approx(stored, rel=1e-8) and fe.dissipation.min() > 0
    fe.destroy()


def test_model_oracle_runs_any_model_and_records_it():
    """ddfenics.ModelOracle: a J2 material point driven along a strain-controlled cyclic path
    gives the model's own responses (those of strain_path_data along the same path, to
    round-off), with the model's parameters recorded; the sampling loop takes it as an oracle
    (RegionSampling), and a non-model is refused naming what is missing."""
    import ddfenics as dd
    from ddfenics.data.loading_path import LoadingPath
    from ddfenics.materials.ideal_data import strain_path_data
    from ddfenics.sampling.orchestrator import RegionSampling, oracle_record

    model = J2Plasticity(yield_stress=200.0, isotropic_hardening=5e3, kinematic_hardening=5e3)
    s = np.concatenate([np.linspace(0, 1, 6), np.linspace(1, -1, 11)[1:], np.linspace(-1, 0.5, 6)[1:]]) * 4e-3
    direction = np.array([0.3, -0.1, -0.2, 0.0, 0.9, 0.1])
    strains = np.outer(s, direction / np.linalg.norm(direction))
    oracle = dd.ModelOracle(model)
    response = oracle.run(LoadingPath(np.diff(strains, axis=0), np.zeros(6, dtype=bool)))
    ref = strain_path_data(model, strains[None, 1:], np.zeros(6), len(s))
    assert np.allclose(response.strain, ref.strain, atol=1e-15)
    assert np.allclose(response.stress, ref.stress, rtol=0, atol=1e-9 * np.abs(ref.stress).max())
    assert np.allclose(response.dissipation, ref.dissipation, rtol=0, atol=1e-9 * ref.dissipation.max())
    assert ref.dissipation.max() > 0 and oracle.name == "j2_plasticity"
    assert response.metadata["parameters"]["yield_stress"] == 200.0
    record = oracle_record(oracle)
    assert record["model"].endswith("J2Plasticity") and record["parameters"]["kinematic_hardening"] == 5e3
    RegionSampling(oracle, dd.Metric(model.elastic_stiffness(6)))          # an oracle for the loop
    with pytest.raises(TypeError, match="has no initial_state, update"):
        dd.ModelOracle(object())
