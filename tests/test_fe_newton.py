"""Conventional FE reference: Newton with return mapping at the quadrature points
(ddfenics.materials.fe.ConstitutiveFE, issue 4 "Validation 2", issue 7).

Tolerances. Newton stops at a relative residual of 1e-10 (default). (a) In the elastic range
one Newton iteration solves the linear problem exactly, so the solution equals the linear
elastic reference to round-off: 1e-10 relative. (b) A homogeneous triaxial test is represented
exactly by P1 elements, so the FE points reproduce the material driver to 1e-8 relative
(observed ~1e-14). (c) Quadratic convergence: r_{k+1} <= 20 r_k^2 on the last iterations above
the round-off floor (r_{k+1} > 1e-13; observed constants 1.5-5). (d) Global identities of a
heterogeneous run, exact up to the Newton residual: 1e-8 relative (observed ~1e-14).
"""

from __future__ import annotations

import numpy as np
import pytest
from dolfinx import mesh
from mpi4py import MPI

from support import BOTTOM, LATERAL, TOP, tagged_box, triaxial_bcs, vector_space, workflow_module

from ddfenics.fem.bcs import BodyForce, Dirichlet, Platen, Pressure, Traction
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.data.loading_path import LoadingPath
from ddfenics.materials import DruckerPrager, drive, isotropic_stress
from ddfenics.materials.drucker_prager import CONE, ELASTIC
from ddfenics.materials.fe import ConstitutiveFE, NewtonConvergenceError
from ddfenics.method.metric import Metric
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from ddfenics.solve.reference import LinearElasticFE
from ddfenics.cases.triaxial_loading import TriaxialTest

P0 = 100.0                                    # kPa, isotropic consolidation
SIG0 = isotropic_stress(P0)
TRIAXIAL = np.array([1, 1, 0, 1, 1, 1], bool)  # eps_zz controlled, the other stresses held


# ---------------------------------------------------------------------------- (a) elastic range
@pytest.mark.parametrize("cell", [mesh.CellType.hexahedron, mesh.CellType.tetrahedron])
def test_elastic_range_equals_linear_elastic_fe(cell):
    """Two regions (E = 60 and 30 MPa), Dirichlet bottom, top platen in displacement mode,
    lateral pressure, top traction, body force: with a large cohesion every point stays
    elastic, and ConstitutiveFE (on the DD problem's points) equals LinearElasticFE."""
    H = 2.0
    msh, ft = tagged_box((2, 2, 4), (1.0, 1.0, H), cell)
    tdim = msh.topology.dim
    n = msh.topology.index_map(tdim).size_local
    upper = mesh.compute_midpoints(msh, tdim, np.arange(n, dtype=np.int32))[:, 2] > H / 2
    ct = mesh.meshtags(msh, tdim, np.arange(n, dtype=np.int32), np.where(upper, 2, 1).astype(np.int32))
    models = [DruckerPrager(E=6e4, nu=0.3, cohesion=500.0), DruckerPrager(E=3e4, nu=0.25, cohesion=500.0)]
    dirichlet = [Dirichlet(BOTTOM, 0.0), Platen(TOP, 2, lambda t: -4e-4 * H * t, mode="displacement")]
    loads = [Pressure(LATERAL, lambda t: 20.0 * t), Traction(TOP, lambda t: [5.0 * t, -2.0 * t, 0.0]),
             BodyForce(lambda t: [0.0, 0.0, -10.0 * t])]
    data = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))
    regions = [Region(data, Metric(m.C), tag=k + 1) for k, m in enumerate(models)]
    problem = DDProblem(vector_space(msh), regions, dirichlet, loads, facet_tags=ft, cell_tags=ct)
    linear = LinearElasticFE(problem, [m.C for m in models])
    fe = ConstitutiveFE.from_problem(problem, models)
    for t in (0.5, 1.0):
        _, sig_ref = linear.solve(t)
        eps_ref = linear.eps
        step = fe.solve(t)
        assert step.iterations == 1                        # a linear problem: one Newton step
        assert all(np.all(st.regime == ELASTIC) for st in fe.states)
        assert np.abs(fe.dissipation).max() == 0.0
        u, u_ref = fe.u.x.array, linear.u.x.array
        assert np.abs(u - u_ref).max() <= 1e-10 * np.abs(u_ref).max()
        assert np.abs(fe.strain - eps_ref).max() <= 1e-10 * np.abs(eps_ref).max()
        assert np.abs(fe.stress - sig_ref).max() <= 1e-10 * np.abs(sig_ref).max()
        problem.constraint.set_time(t)
        r_ref = problem.constraint.reactions(sig_ref)
        assert np.abs(step.reactions - r_ref).max() <= 1e-10 * np.abs(r_ref).max()


def test_an_elastic_body_brought_back_to_no_load_converges():
    """An elastic box loaded and brought back to its initial displacement and no load: the
    stress is 0 up to round-off, and Newton converges in one iteration (the residual is judged
    against the forces of the load history; against the state's own round-off force it stalled
    at a relative residual of 0.25 and the step failed)."""
    msh, ft = tagged_box((2, 2, 2), (1.0, 1.0, 1.0), mesh.CellType.hexahedron)
    model = DruckerPrager(E=6e4, nu=0.3, cohesion=500.0)
    top = [2e-4, 4e-4, 2e-4, 0.0]
    dirichlet = [Dirichlet(BOTTOM, 0.0), Dirichlet(TOP, lambda t: top[int(round(t)) - 1], component=2)]
    fe = ConstitutiveFE(vector_space(msh), model, dirichlet, facet_tags=ft)
    peak = 0.0
    for k in range(1, len(top) + 1):
        step = fe.solve(k)
        assert step.iterations == 1
        peak = max(peak, np.abs(fe.stress).max())
    assert np.abs(fe.stress).max() <= 1e-10 * peak


# ---------------------------------------------------------------------------- (b) triaxial
def test_homogeneous_triaxial_equals_the_material_driver():
    """Drained triaxial test from -P0 I on a box to 5 % axial strain (elastic, then plastic
    with dilatancy): every FE point follows the driver's mixed-control path (eps_zz
    controlled, the other stresses held) to 1e-8, energies included."""
    from meshes import create_box

    H, n, deps = 2.0, 10, 0.005
    msh, ct, ft = create_box(MPI.COMM_WORLD, 1.0, 1.0, H, 2, 2, 4)
    model = DruckerPrager()
    dirichlet, loads = triaxial_bcs(H, lambda t: deps * t, P0)
    fe = ConstitutiveFE(vector_space(msh), model, dirichlet, loads, facet_tags=ft, cell_tags=ct, initial_stress=SIG0)
    assert np.abs(fe.residual()).max() <= 1e-12 * P0    # -P0 I is equilibrated at t = 0
    inc = np.zeros((n, 6))
    inc[:, 2] = -deps
    ref = drive(model, LoadingPath(inc, TRIAXIAL), SIG0)
    sig_scale, eps_scale = np.abs(ref.stress).max(), np.abs(ref.strain).max()
    e_scale = np.abs(ref.free_energy).max() + np.abs(ref.dissipation).max()
    for k in range(1, n + 1):
        step = fe.solve(k)
        assert np.abs(fe.stress - ref.stress[k]).max() <= 1e-8 * sig_scale
        assert np.abs(fe.strain - ref.strain[k]).max() <= 1e-8 * eps_scale
        assert np.abs(fe.free_energy - ref.free_energy[k]).max() <= 1e-8 * e_scale
        assert np.abs(fe.dissipation - ref.dissipation[k]).max() <= 1e-8 * e_scale
        assert step.reactions[1] == pytest.approx(ref.stress[k, 2] * 1.0, rel=1e-8)   # top area 1
    assert np.all(fe.states[0].regime == CONE) and ref.dissipation[-1] > 0
    assert ref.strain[-1, :3].sum() > ref.strain[0, :3].sum()                         # dilating
    W, stored = fe.energy_balance
    assert W == pytest.approx(stored, rel=1e-8)


# ---------------------------------------------------------------------------- (c), (d) band cylinder
H_CYL, EPS_MAX, N_STEPS = 2.3, 0.10, 10


@pytest.fixture(scope="module")
def band_run():
    """Coarse O-grid cylinder with the 48° band, phi = 35° outside and 30° in the band,
    isotropic 100 kPa, then 10 % axial compression in 10 steps."""
    from meshes import COARSE, BAND, OUTSIDE, BandSpec, create_cylinder

    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z, band=BandSpec())
    dirichlet, loads = triaxial_bcs(H_CYL, lambda t: EPS_MAX * t, P0)
    fe = ConstitutiveFE(vector_space(msh), [DruckerPrager(), DruckerPrager(friction_angle=30.0)],
                        dirichlet, loads, facet_tags=ft, cell_tags=ct, region_tags=[OUTSIDE, BAND], initial_stress=SIG0)
    history = [(0.0, fe.reactions.copy(), fe.u.x.petsc_vec.copy())]
    steps = []
    for k in range(1, N_STEPS + 1):
        steps.append(fe.solve(k / N_STEPS))
        history.append((k / N_STEPS, fe.reactions.copy(), fe.u.x.petsc_vec.copy()))
    return fe, steps, history


def test_newton_converges_quadratically(band_run):
    _, steps, _ = band_run
    for step in steps:
        (r,) = step.residuals
        print(f"t = {step.t:.1f}: " + " ".join(f"{x:.1e}" for x in r))
        assert r[-1] <= 1e-10 and len(r) <= 8
        pairs = [(a, b) for a, b in zip(r[:-1], r[1:]) if a < 1e-2 and b > 1e-13][-2:]
        assert pairs, f"no iterations in the asymptotic range: {r}"
        for a, b in pairs:
            assert b <= 20.0 * a**2, f"not quadratic: {a:.2e} -> {b:.2e} in {r}"
    assert sum(s.iterations for s in steps) <= 40


def test_heterogeneous_band_equilibrium_and_energy(band_run):
    """Virtual displacements v = z e_z and v = x e_x (both in the P1 space) give, at
    equilibrium, sum_e w_e sig_zz = H R_top (the mean axial stress on any horizontal section
    equals the top reaction over the area) and sum_e w_e sig_xx = -P0 V. External work of
    the top reaction and the lateral pressure = sum_e w_e (A_e + D_e) - sum_e w_e A_e(0)."""
    fe, _, history = band_run
    w, sig = fe.points.weights, fe.stress
    volume = w.sum()
    R_top = fe.reactions[1]
    assert w @ sig[:, 2] == pytest.approx(H_CYL * R_top, rel=1e-8)
    assert w @ sig[:, 0] == pytest.approx(-P0 * volume, rel=1e-8)
    assert w @ sig[:, 1] == pytest.approx(-P0 * volume, rel=1e-8)
    # the reaction at t = 0 carries the initial stress: -P0 times the top area
    assert history[0][1][1] == pytest.approx(-P0 * volume / H_CYL, rel=1e-10)
    # external work: top platen (trapezoid over the steps) + constant lateral pressure f.u
    delta = [-EPS_MAX * t * H_CYL for t, _, _ in history]
    W_top = sum(0.5 * (a[1][1] + b[1][1]) * (db - da)
                for a, b, da, db in zip(history[:-1], history[1:], delta[:-1], delta[1:]))
    W = W_top + fe.boundary.f.dot(history[-1][2])
    W_fe, stored = fe.energy_balance
    assert W > 0 and W == pytest.approx(stored, rel=1e-8) and W_fe == pytest.approx(W, rel=1e-8)
    # plastic flow everywhere by 10 %, and more dissipation in the weaker band
    D = fe.dissipation
    outside, band = fe.points.region == 0, fe.points.region == 1
    assert np.all(D > 0)
    assert fe.points.average(D, band) > 1.1 * fe.points.average(D, outside)


# ---------------------------------------------------------------------------- failures and halving
def _band_cylinder_fe(**options):
    from meshes import COARSE, BAND, OUTSIDE, BandSpec, create_cylinder

    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z, band=BandSpec())
    dirichlet, loads = triaxial_bcs(H_CYL, lambda t: 0.01 * t, P0)
    return ConstitutiveFE(vector_space(msh), [DruckerPrager(), DruckerPrager(friction_angle=30.0)],
                          dirichlet, loads, facet_tags=ft, cell_tags=ct, region_tags=[OUTSIDE, BAND], initial_stress=SIG0,
                          **options)


def test_failed_step_is_named_and_halving_recovers_it():
    """Yield onset to 1 % strain in one step needs 7 iterations: with 5 the step fails and
    is named; with halvings the sub-steps converge, history is committed per sub-step, and
    the result equals solving the same sub-steps explicitly."""
    with pytest.raises(NewtonConvergenceError, match=r"t = 0 -> 1: .*no convergence in 5 iterations") as err:
        _band_cylinder_fe(max_iterations=5).solve(1.0)
    assert err.value.t == 1.0 and len(err.value.residuals) == 5
    halved = _band_cylinder_fe(max_iterations=5, max_halvings=4)
    step = halved.solve(1.0)
    assert step.halvings >= 1 and step.substeps == step.halvings + 1
    assert step.times[-1] == 1.0 and np.all(np.diff(step.times) > 0)
    explicit = _band_cylinder_fe()                        # the same sub-steps, one by one
    for t in step.times:
        explicit.solve(t)
    assert np.abs(halved.stress - explicit.stress).max() <= 1e-8 * P0
    assert np.abs(halved.dissipation - explicit.dissipation).max() <= 1e-8 * np.abs(explicit.dissipation).max()


def test_user_errors_are_clear():
    H = 2.0
    msh, ft = tagged_box((2, 2, 2), (1.0, 1.0, H))
    V = vector_space(msh)
    # a force-controlled platen (the isotropic stage of TriaxialTest) is refused at its step;
    # starting at the axial stage from the consolidated state works
    test = TriaxialTest(height=H, top_area=1.0, p0=P0, n_axial=2)
    dirichlet, loads = test.conditions()
    fe = ConstitutiveFE(V, DruckerPrager(), dirichlet, loads, facet_tags=ft, initial_stress=SIG0)
    with pytest.raises(NotImplementedError, match="force-controlled platen"):
        fe.solve(1.0)
    fe.solve(1.5)
    assert fe.reactions[1] == pytest.approx(fe.stress[0, 2], rel=1e-8)
    with pytest.raises(ValueError, match="forward in time"):
        fe.solve(1.2)
    with pytest.raises(ValueError, match="2 models but 1 region tags"):
        ConstitutiveFE(V, [DruckerPrager(), DruckerPrager()], dirichlet, loads, facet_tags=ft)
    with pytest.raises(ValueError, match="region 0: initial stress .* outside the elastic domain"):
        ConstitutiveFE(V, DruckerPrager(), dirichlet, loads, facet_tags=ft, initial_stress=[-100, -100, -900, 0, 0, 0])
    with pytest.raises(ValueError, match="initial_stress must be"):
        ConstitutiveFE(V, DruckerPrager(), dirichlet, loads, facet_tags=ft, initial_stress=[-100, -100])
    with pytest.raises(ValueError, match="region_tags or points, not both"):
        ConstitutiveFE(V, DruckerPrager(), dirichlet, loads, facet_tags=ft, region_tags=[1], points=fe.points)
    with pytest.raises(ValueError, match="differs from the points' degree"):
        ConstitutiveFE(V, DruckerPrager(), dirichlet, loads, facet_tags=ft, points=fe.points, quadrature_degree=4)
    with pytest.raises(ValueError, match="need cell_tags"):
        ConstitutiveFE(V, [DruckerPrager(), DruckerPrager()], dirichlet, loads, facet_tags=ft, region_tags=[1, 2])


# ---------------------------------------------------------------------------- localisation
def test_localisation_ratio_of_known_fields():
    """eps_S = sqrt(2/3)|dev eps|: simple shear gamma gives gamma/sqrt(3), an isotropic strain
    nothing; the ratio is of weighted means over the band and the outside."""
    from ddfenics.cases.triaxial_loading import localisation_ratio

    g = 0.3
    shear = np.array([0, 0, 0, 0, np.sqrt(2) * g / 2, 0])            # eps_xz = gamma/2, Mandel
    axial = np.array([0.005, 0.005, -0.01, 0, 0, 0])                 # eps_S = 0.01
    iso = np.array([-1e-3, -1e-3, -1e-3, 0, 0, 0])
    strain = np.array([shear + iso, 2 * shear + iso, axial + iso, 3 * axial + iso])
    weight = np.array([1.0, 3.0, 2.0, 2.0])
    inside = np.array([True, True, False, False])
    expected = ((1 + 3 * 2) / 4 * g / np.sqrt(3)) / ((1 + 3) / 2 * 0.01)
    assert localisation_ratio(strain, weight, inside) == pytest.approx(expected, rel=1e-12)
    assert localisation_ratio(np.stack([strain, strain]), weight, inside) == pytest.approx([expected] * 2, rel=1e-12)
    with pytest.raises(ValueError, match="points in both regions"):
        localisation_ratio(strain, weight, np.ones(4, dtype=bool))


def test_softening_band_localises_in_the_direct_fe_solution():
    """``--case localise`` at a small size: coarse band mesh, 15 % axial strain in 5 steps.
    The band (26°, cohesion 20 kPa softening to 0 over a plastic shear strain of 0.15, H = 100
    kPa) flows from the first step and softens to its residual strength while the outside
    (35°, H = 500 kPa) keeps loading plastically: the top force rises every step, and the
    band's mean deviatoric strain is >= 2x the outside's, growing while the band softens
    (observed per step: 2.91, 3.59, 3.62, 3.58, 3.55; top force 271.4 -> 310.0; no halving;
    every outside point plastic, every band point past alpha_r, min 0.31). Energy balance and
    the second law hold."""
    from meshes import COARSE, BAND, OUTSIDE, BandSpec, create_cylinder
    from ddfenics.cases.triaxial_loading import localisation_ratio

    materials = workflow_module("inelastic_cylinder").MATERIALS["localise"]
    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z, band=BandSpec())
    dirichlet, loads = triaxial_bcs(H_CYL, lambda t: 0.15 * t, P0)
    fe = ConstitutiveFE(vector_space(msh), [materials["outside"], materials["inside"]], dirichlet, loads,
                        facet_tags=ft, cell_tags=ct,
                        region_tags=[OUTSIDE, BAND], initial_stress=SIG0, max_halvings=8)
    eps0, inside, w = fe.strain.copy(), fe.points.region == 1, fe.points.weights
    ratios, reactions, halvings = [], [], []
    D_prev = fe.dissipation
    for k in range(1, 6):
        halvings.append(fe.solve(k / 5).halvings)
        ratios.append(localisation_ratio(fe.strain - eps0, w, inside))
        reactions.append(-fe.reactions[1])
        D = fe.dissipation
        assert np.all(D - D_prev >= -1e-12 * D.max())                  # the second law, per point
        D_prev = D
    alpha_in = fe.states[1].shear_plastic_strain
    print("ratio per step", np.round(ratios, 2), "top force", np.round(reactions, 2), "halvings", halvings,
          "band alpha min/mean", alpha_in.min(), alpha_in.mean(), "outside plastic",
          (fe.states[0].regime != ELASTIC).mean())
    assert ratios[-1] >= 2.0 and ratios[-1] > ratios[0]
    assert np.all(np.diff(reactions) > 0)                                # no global peak: the outside loads
    assert np.mean(fe.states[0].regime != ELASTIC) > 0.9                 # ... plastically
    assert np.all(fe.states[1].regime != ELASTIC)                        # the whole band flows
    assert np.all(alpha_in > materials["inside"].alpha_res)              # ... to its residual strength
    W, stored = fe.energy_balance
    assert W == pytest.approx(stored, rel=1e-8)
