r"""Non-associated Drucker-Prager plasticity, kinematic hardening, cohesion softening, exact energetics.

A small-strain, pressure-dependent elastoplastic model for sand-like materials, integrated by
backward-Euler return mapping (smooth cone return and apex return), vectorised over arrays of
material points. It is the constitutive "oracle" used to validate the history-dependent
data-driven machinery (paper §2.2) without DEM: it reports stress, the free energy A and the
dissipation D, and its discrete energy balance eq. (16) holds to round-off.

Conventions (docs/formats.md): Mandel vectors ``[xx, yy, zz, √2 yz, √2 xz, √2 xy]``, tension
positive, ``p = -tr(σ)/3`` (positive in compression), ``s = dev σ``, ``q = sqrt(3/2)|s|``,
``I = [1, 1, 1, 0, 0, 0]``.

Model
-----
Elasticity ``σ = C:(ε - εᵖ)``, ``C = 3K P_vol + 2G P_dev``. The hardening variable is the
deviatoric plastic strain ``β = dev εᵖ``; its conjugate is the back stress ``X = H_k β`` with
``H_k = 2H/3``. With the relative stress ``ξ = s - X`` and ``q_ξ = sqrt(3/2)|ξ|``::

    yield function     f = q_ξ - M p - k(α)         (cone, apex at p = -k(α)/M, s = X)
    plastic potential  g = q_ξ - M_ψ p
    flow rule          ε̇ᵖ = λ̇ ∂g/∂σ = λ̇ (sqrt(3/2) N + (M_ψ/3) I),   N = ξ/|ξ|
    hardening          β̇ = -λ̇ ∂g/∂X = dev ε̇ᵖ
    softening          α̇ = sqrt(2/3)|dev ε̇ᵖ|      (accumulated plastic shear strain)

    M = 6 sinφ/(3 - sinφ),  M_ψ = 6 sinψ/(3 - sinψ),  k(α) = 6 c(α) cosφ/(3 - sinφ)

Cohesion softening (optional): ``c(α)`` falls linearly from the peak cohesion c₀ to the
residual c_r over the plastic shear strain α_r and stays there::

    k(α) = max(k₀ - h α, k_r),   h = (k₀ - k_r)/α_r >= 0

(without softening ``k = k₀``, ``α`` is still recorded). On the cone ``α̇ = λ̇``; at the apex
``α̇ = sqrt(2/3)|dev ε̇ᵖ| <= λ̇``.

(the cone passes through the Mohr-Coulomb compression meridian: under triaxial compression the
limit is ``σ1 = σ3 (1+sinφ)/(1-sinφ) + 2c cosφ/(1-sinφ)``, compression-positive principal
stresses). The plastic volumetric strain rate is ``tr ε̇ᵖ = M_ψ λ̇ > 0`` (dilatancy, ψ > 0), the
plastic shear strain rate ``ε̇ᵖ_s = sqrt(2/3)|dev ε̇ᵖ| = λ̇``, and on a proportional path (e.g.
triaxial compression) ``q = M p + k(α) + H εᵖ_s`` with ``α = εᵖ_s``: ``H`` is the plastic
hardening modulus dq/dεᵖ_s and ``H - h`` the net one while the cohesion softens. Drained
triaxial compression from ``p₀`` (``p = p₀ + q/3``) therefore peaks at first yield,
``q_peak = (M p₀ + k₀)/(1 - M/3)``, when ``h > H``, and ends on the residual line
``q = (M p₀ + k_r + H α)/(1 - M/3)``.

Thermodynamics (paper eq. 15-16)
--------------------------------
Free energy, quadratic in the state::

    A = ½ εᵉ:C:εᵉ + ½ H_k β:β,      σ = ∂A/∂εᵉ,   X = ∂A/∂β.

Continuous dissipation, eq. (15): ``Ḋ = σ:ε̇ - Ȧ = (σ - X):ε̇ᵖ = λ̇ (q_ξ - M_ψ p)``, which on the
cone (``q_ξ = M p + k(α)``) is ``λ̇ [(M - M_ψ) p + k(α)]``. Since ``q_ξ >= 0`` forces
``p >= -k(α)/M`` on the yield surface, ``Ḋ >= λ̇ k(α) M_ψ/M >= 0`` everywhere, apex included
(there ``Ḋ = -p M_ψ λ̇ = λ̇ k(α) M_ψ/M``), given ``0 < ψ < φ`` and ``k(α) >= k_r >= 0``.
Kinematic rather than isotropic cohesion hardening is deliberate: with a stored isotropic
hardening ``k(α) = k0 + Hα``, ``A ∋ ½Hα²``, the apex moves into mean tension,
``p = -(k0 + Hα)/M``, where ``Ḋ = λ̇[(M - M_ψ)p + k0] < 0`` once ``Hα > k0 M_ψ/(M - M_ψ)``:
the non-associated model would violate the second law.

Where the softening energy goes. The cohesion ``k(α)`` has no free-energy conjugate: α does
not enter A, so the work done against the cohesion, ``λ̇ k(α)``, is dissipated entirely (it
is part of Ḋ above) and its loss only lowers the rate of future dissipation. Storing the
softening as ``½ h_s α²`` with ``h_s < 0`` would make A non-convex and release "stored"
energy as the band softens (``Ȧ`` of either sign, ``Ḋ = λ̇[(M - M_ψ)p + k₀]`` unchanged,
``k₀`` no longer the current strength); it is not done. With α outside A, A is the same
convex quadratic as without softening, identity (*) below holds unchanged, and the
second-law bound ``Ḋ >= λ̇ k(α) M_ψ/M >= 0`` above holds during softening as well.

Discrete balance, eq. (16). Because A is quadratic and C symmetric, for ANY two states a, b::

    ½(σ_a + σ_b):(ε_b - ε_a) - (A_b - A_a) = ½(σ_a + σ_b - X_a - X_b):(εᵖ_b - εᵖ_a)     (*)

is an algebraic identity (the mid-point rule is exact for the elastic and the stored parts).
:meth:`DruckerPrager.dissipation_increment` evaluates the right-hand side of (*): it is
exactly zero when no plastic flow occurs (elastic unloading/reloading) and equals the eq. (16)
increment to round-off (~1e-16 relative to the energies) otherwise.

Sign of the discrete increment. For a backward-Euler cone step from a to b, (*) is::

    ΔD = ½ Δλ [ (M - M_ψ) p_b + k_b + q_ξa cosθ - M_ψ p_a ],   θ = angle(ξ_a, ξ_b),

``k_b = k(α_b)``, the mid-point (trapezoid) value of the positive rate. From a state on the
yield surface (``q_ξa = M p_a + k_a``) it is >= 0 in continuous loading (θ -> 0, p_a -> p_b:
the bracket tends to ``(M - M_ψ)(p_a + p_b) + k_a + k_b``, softening or not) and in a
first-yield step from an isotropic state whenever ``(M - M_ψ) p_b + k_b >= M_ψ p_a``
(defaults: M = 1.42, M_ψ = 0.37). It
can become negative only for a single plastic step that turns the deviatoric direction by
more than ~90° or changes p by a large factor (a coarse load reversal): such steps must be
refined. :meth:`DruckerPrager.update` does so itself (``refine=True``, the default): a step
whose D would fall is integrated in halves along its strain path
(:func:`~ddfenics.materials.mandel_points.refined_step`), so that D never decreases (the band
cylinder reversed in one step: 252 of 768 points without it). :func:`ddfenics.materials.driver.drive`
checks every increment of a response, whose D is the mid-point form between its rows, and
reports one.

Return mapping (trial ``σ_tr = C:(ε_new - εᵖ_old)``, ``f_tr``; ``a = 3G + H``, ``b = K M M_ψ``)
-----------------------------------------------------------------------------------------
The consistency condition of a cone step, ``r(Δλ) = q_ξ,tr - M p_tr - (a + b)Δλ - k(α_a + Δλ)
= 0``, is piecewise linear in Δλ and strictly decreasing when ``h < a + b`` (checked at
construction: otherwise the local problem would snap back and have several solutions).

* elastic if ``f_tr <= tol * (q_ξ,tr + M|p_tr| + k(α_a))``;
* cone: on the softening branch ``Δλ = f_tr/(a + b - h)`` if ``α_a + Δλ <= α_r``, else on the
  residual branch ``Δλ = (q_ξ,tr - M p_tr - k_r)/(a + b)``; ``ξ`` keeps the trial direction,
  ``q_ξ = q_ξ,tr - aΔλ``, ``p = p_tr + K M_ψ Δλ``, ``α = α_a + Δλ``; valid while
  ``q_ξ,tr - aΔλ >= 0``, i.e. ``r(q_ξ,tr/a) <= 0``;
* apex otherwise: ``ξ = 0``, ``dev Δεᵖ = ξ_tr/(2G + H_k)``, so ``α = α_a + q_ξ,tr/a``
  explicitly, ``p = -k(α)/M``, ``tr Δεᵖ = (-k(α)/M - p_tr)/K`` (``Δλ = tr Δεᵖ/M_ψ >= q_ξ,tr/a``
  exactly when ``r(q_ξ,tr/a) >= 0``, so the flow lies in the sub-differential of g at the apex
  and the two returns are complementary).

Consistent tangents dσ/dε (Mandel, 6×6; non-symmetric when ψ ≠ φ), ``h_e = -dk/dα`` at the
new state (h on the softening branch, 0 on the residual one and without softening)::

    cone:  C - (√6 G N + K M_ψ I) ⊗ (√6 G N + K M I)/(a + b - h_e) - (6 G² Δλ/q_ξ,tr)(P_dev - N ⊗ N)
    apex:  2 G H_k/(2G + H_k) P_dev - (√6 G h_e/(M a)) I ⊗ N_tr   (singular; zero when H = h_e = 0)

Plane strain: strains of shape (M, 3) (``xx, yy, √2 xy``) are embedded in 3D with the
out-of-plane strain components held at their values in the old state; stress and tangent are
returned for the in-plane components, the state stays 3D (σ_zz is in ``state.stress``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..method.metric import isotropic_stiffness
from .mandel_points import (IDENTITY, MAX_REFINEMENTS, P_DEV, PLANE, check_elastic, elastic_strain, full_strain,
                            initial_stresses, refined_step, update_output)
from .mandel_points import deviator as _dev
from .mandel_points import inner as _dot

ELASTIC, CONE, APEX = 0, 1, 2


@dataclass(frozen=True)
class DruckerPragerState:
    """State of M material points (arrays, 3D Mandel), after the last converged update.

    ``plastic_strain`` carries the history: the hardening variable is its deviatoric part;
    ``shear_plastic_strain`` is α, the accumulated plastic shear strain that softens the
    cohesion. ``regime`` records how the last update ended: 0 elastic, 1 cone return, 2 apex
    return.
    """

    strain: np.ndarray          # (M, 6) total strain
    stress: np.ndarray          # (M, 6)
    plastic_strain: np.ndarray  # (M, 6)
    shear_plastic_strain: np.ndarray  # (M,) α
    free_energy: np.ndarray     # (M,)   A
    dissipation: np.ndarray     # (M,)   D, cumulative
    regime: np.ndarray          # (M,)   int8

    @property
    def n_points(self) -> int:
        return self.strain.shape[0]


class DruckerPrager:
    """Non-associated Drucker-Prager model with linear kinematic hardening and optional linear
    cohesion softening (see module doc).

    Parameters (units: the user's, kPa by default; angles in degrees)
    ----------
    E, nu : Young's modulus (> 0) and Poisson's ratio (-1 < nu < 0.5).
    friction_angle : φ in (0, 90).
    dilatancy_angle : ψ with 0 < ψ < φ (ψ > 0 makes the apex return possible, ψ < φ makes the
        dissipation positive).
    cohesion : c >= 0.
    hardening : H >= 0, plastic hardening modulus dq/dεᵖ_s.
    residual_cohesion, softening_strain : cohesion softening, both or neither: c falls
        linearly from ``cohesion`` to ``residual_cohesion`` (0 <= c_r <= c) over the plastic
        shear strain ``softening_strain`` (α_r > 0). The softening must not be steeper than
        ``h = (k₀ - k_r)/α_r < 3G + H + K M M_ψ`` (unique return mapping).
    yield_tol : relative tolerance of the elastic check (f_tr <= tol · stress scale).
    refine : integrate a step whose dissipation would fall (a load reversal in one step) in
        halves along its strain path (:func:`~ddfenics.materials.mandel_points.refined_step`),
        so that D never decreases; False: every update is one backward-Euler step.

    Defaults (kPa): E = 60 MPa, nu = 0.3, φ = 35°, ψ = 10°, c = 0, H = 500 kPa, a sand at
    ~100 kPa confinement: drained triaxial compression from p0 = 100 kPa yields at q ≈ 269 kPa
    (q/p = M = 1.42) and reaches q ≈ 424 kPa (q/p ≈ 1.76) at 15 % axial strain, dilating.
    """

    def __init__(self, E: float = 6.0e4, nu: float = 0.3, friction_angle: float = 35.0,
                 dilatancy_angle: float = 10.0, cohesion: float = 0.0, hardening: float = 5.0e2,
                 *, residual_cohesion: float | None = None, softening_strain: float | None = None,
                 yield_tol: float = 1e-12, refine: bool = True) -> None:
        if (residual_cohesion is None) != (softening_strain is None):
            raise ValueError("cohesion softening needs both residual_cohesion and softening_strain, "
                             f"got residual_cohesion={residual_cohesion}, softening_strain={softening_strain}")
        softening = residual_cohesion is not None
        values = dict(E=E, nu=nu, friction_angle=friction_angle, dilatancy_angle=dilatancy_angle,
                      cohesion=cohesion, hardening=hardening, yield_tol=yield_tol)
        if softening:
            values |= dict(residual_cohesion=residual_cohesion, softening_strain=softening_strain)
        for name, v in values.items():
            if not np.isfinite(v):
                raise ValueError(f"Drucker-Prager parameter {name} must be finite, got {v}")
        if not E > 0:
            raise ValueError(f"Young's modulus must be positive, got E={E}")
        if not -1.0 < nu < 0.5:
            raise ValueError(f"Poisson's ratio must lie in (-1, 0.5), got nu={nu}")
        if not 0.0 < friction_angle < 90.0:
            raise ValueError(f"friction angle must lie in (0, 90) degrees, got {friction_angle}")
        if not 0.0 < dilatancy_angle < friction_angle:
            raise ValueError(f"dilatancy angle must lie in (0, friction_angle={friction_angle}) "
                             f"degrees, got {dilatancy_angle}: psi < phi keeps the dissipation "
                             "positive, psi > 0 makes the apex return possible")
        if not cohesion >= 0:
            raise ValueError(f"cohesion must be >= 0, got {cohesion}")
        if not hardening >= 0:
            raise ValueError(f"hardening modulus must be >= 0, got {hardening}")
        if not 0 < yield_tol < 1e-3:
            raise ValueError(f"yield_tol must lie in (0, 1e-3), got {yield_tol}")
        if softening and not 0 <= residual_cohesion <= cohesion:
            raise ValueError(f"residual_cohesion must lie in [0, cohesion={cohesion}], got {residual_cohesion}")
        if softening and not softening_strain > 0:
            raise ValueError(f"softening_strain must be positive, got {softening_strain}")
        self.parameters = {k: float(v) for k, v in values.items()}
        self.E, self.nu = float(E), float(nu)
        self.K = E / (3.0 * (1.0 - 2.0 * nu))
        self.G = E / (2.0 * (1.0 + nu))
        sphi = np.sin(np.radians(friction_angle))
        spsi = np.sin(np.radians(dilatancy_angle))
        self.M = 6.0 * sphi / (3.0 - sphi)
        self.M_psi = 6.0 * spsi / (3.0 - spsi)
        to_k = 6.0 * np.cos(np.radians(friction_angle)) / (3.0 - sphi)
        self.k = to_k * cohesion                                 # k₀, the peak
        self.k_res = to_k * residual_cohesion if softening else self.k
        self.alpha_res = float(softening_strain) if softening else np.inf
        self.h = (self.k - self.k_res) / self.alpha_res           # -dk/dα while softening
        self.H = float(hardening)
        self.H_k = 2.0 * self.H / 3.0
        self.yield_tol = float(yield_tol)
        self.refine = bool(refine)
        self.C = isotropic_stiffness(E, nu, 3)
        limit = 3.0 * self.G + self.H + self.K * self.M * self.M_psi
        if not self.h < limit:
            raise ValueError(f"cohesion softening too steep: h = (k0 - k_res)/softening_strain = {self.h:.6g} "
                             f"must be below 3G + H + K M M_psi = {limit:.6g} (unique return mapping); "
                             f"increase softening_strain above {(self.k - self.k_res) / limit:.3g}")

    def __repr__(self) -> str:
        args = ", ".join([f"{k}={v:g}" for k, v in self.parameters.items()] + ([] if self.refine else ["refine=False"]))
        return f"DruckerPrager({args})"

    # ------------------------------------------------------------------ helpers
    def elastic_stiffness(self, ncomp: int = 6) -> np.ndarray:
        """Elastic Mandel stiffness, 3D (6×6) or plane strain (3×3)."""
        return self.C if ncomp == 6 else self.C[np.ix_(PLANE, PLANE)]

    def back_stress(self, state: DruckerPragerState) -> np.ndarray:
        """X = H_k dev εᵖ, (M, 6)."""
        return self.H_k * _dev(state.plastic_strain)

    def cohesion_term(self, shear_plastic_strain: npt.ArrayLike) -> np.ndarray:
        """k(α) = max(k₀ - h α, k_r): the cone's intercept after plastic shear strain α."""
        alpha = np.asarray(shear_plastic_strain, dtype=float)
        return np.maximum(self.k - self.h * alpha, self.k_res)

    def _softening_modulus(self, shear_plastic_strain: np.ndarray) -> np.ndarray:
        """h_e = -dk/dα at α: h on the softening branch (α < α_r), else 0."""
        return np.where(shear_plastic_strain < self.alpha_res, self.h, 0.0)

    def yield_function(self, stress: npt.ArrayLike, plastic_strain: npt.ArrayLike,
                       shear_plastic_strain: npt.ArrayLike = 0.0) -> np.ndarray:
        """f = sqrt(3/2)|dev σ - X| - M p - k(α) for 3D Mandel stresses and plastic strains
        (α = 0 by default: the peak cohesion)."""
        sig = np.asarray(stress, dtype=float)
        xi = _dev(sig) - self.H_k * _dev(np.asarray(plastic_strain, dtype=float))
        p = -sig[..., :3].sum(axis=-1) / 3.0
        return np.sqrt(1.5 * _dot(xi, xi)) - self.M * p - self.cohesion_term(shear_plastic_strain)

    def free_energy(self, strain: np.ndarray, plastic_strain: np.ndarray) -> np.ndarray:
        """A = ½ εᵉ:C:εᵉ + ½ H_k |dev εᵖ|², row-wise (3D Mandel)."""
        ee = strain - plastic_strain
        tr = ee[..., :3].sum(axis=-1)
        de, dp = _dev(ee), _dev(plastic_strain)
        return 0.5 * self.K * tr**2 + self.G * _dot(de, de) + 0.5 * self.H_k * _dot(dp, dp)

    def dissipation_increment(self, old: DruckerPragerState, new: DruckerPragerState) -> np.ndarray:
        """Right-hand side of identity (*): ½(σ_a+σ_b-X_a-X_b):(εᵖ_b-εᵖ_a) = eq. (16) increment."""
        return self._mid_point_dissipation(old.stress, new.stress, old.plastic_strain,
                                           new.plastic_strain)

    def _mid_point_dissipation(self, sig_a: np.ndarray, sig_b: np.ndarray, epsp_a: np.ndarray,
                               epsp_b: np.ndarray) -> np.ndarray:
        drive = sig_a + sig_b - self.H_k * (_dev(epsp_a) + _dev(epsp_b))
        return 0.5 * _dot(drive, epsp_b - epsp_a)

    # ------------------------------------------------------------------ states
    def initial_state(self, n_points: int,
                      stress: npt.ArrayLike | None = None) -> DruckerPragerState:
        """Virgin state of ``n_points`` points: no plastic strain, D = 0.

        ``stress`` (3D Mandel, (6,) or (n_points, 6)), e.g. an isotropic compression
        ``[-p0, -p0, -p0, 0, 0, 0]``: the points start at the elastic strain C⁻¹σ that gives it,
        with A = ½ σ:C⁻¹:σ. It must lie in the elastic domain.
        """
        sig = initial_stresses(n_points, stress)
        epsp = np.zeros((n_points, 6))
        f = self.yield_function(sig, epsp)
        check_elastic(f, np.abs(sig).max(axis=-1) + self.k, self.yield_tol, sig)
        eps = elastic_strain(sig, self.K, self.G)
        return DruckerPragerState(eps, sig, epsp, np.zeros(n_points), self.free_energy(eps, epsp),
                                  np.zeros(n_points), np.zeros(n_points, dtype=np.int8))

    # ------------------------------------------------------------------ return mapping
    def update(self, strain: npt.ArrayLike, state: DruckerPragerState
               ) -> tuple[np.ndarray, np.ndarray, DruckerPragerState]:
        """Backward-Euler step of all points from ``state`` to total strain ``strain``.

        ``strain``: (M, 6) 3D or (M, 3) plane strain, Mandel. Returns the stress (M, ncomp),
        the consistent tangent dσ/dε (M, ncomp, ncomp) and the new state. ``state`` is not
        modified, so the update can be repeated within a Newton loop and the state committed
        only at convergence: in a FE Newton solver, call it at every iteration with the
        committed state of the last converged load step, and commit the returned state once the
        step has converged. The apex tangent is singular (zero when H = 0 and the cohesion
        does not soften).
        """
        eps, plane = full_strain(strain, state)
        sig, tangent, new = refined_step(self._return_map, eps, state, MAX_REFINEMENTS if self.refine else 0)
        return update_output(sig, tangent, new, plane)

    def _return_map(self, eps: np.ndarray, state: DruckerPragerState) -> tuple[np.ndarray, np.ndarray, DruckerPragerState]:
        """One backward-Euler step of all points to the 3D strains ``eps``."""
        K, G, M, Mpsi, H, Hk = self.K, self.G, self.M, self.M_psi, self.H, self.H_k
        alpha_a = state.shear_plastic_strain

        ee_tr = eps - state.plastic_strain
        p_tr = -K * ee_tr[:, :3].sum(axis=1)
        xi_tr = 2.0 * G * _dev(ee_tr) - Hk * _dev(state.plastic_strain)
        nxi = np.sqrt(_dot(xi_tr, xi_tr))
        q_tr = np.sqrt(1.5) * nxi
        k_a = self.cohesion_term(alpha_a)
        f_tr = q_tr - M * p_tr - k_a
        plastic = f_tr > self.yield_tol * (q_tr + M * np.abs(p_tr) + k_a)
        a, b = 3.0 * G + H, K * M * Mpsi
        # r(q_tr/a) <= 0: the cone return keeps q_xi >= 0; alpha_apex: alpha after an apex return
        alpha_apex = alpha_a + q_tr / a
        cone = plastic & (q_tr * b >= -a * (M * p_tr + self.cohesion_term(alpha_apex)))
        apex = plastic & ~cone

        # cone: softening branch if it ends before alpha_r, else the residual branch
        h_a = self._softening_modulus(alpha_a)
        dlam_soft = f_tr / (a + b - h_a)
        on_soft = (h_a > 0) & (alpha_a + dlam_soft <= self.alpha_res)
        h_e = np.where(on_soft, h_a, 0.0)
        dlam = np.where(cone, np.where(on_soft, dlam_soft, (q_tr - M * p_tr - self.k_res) / (a + b)), 0.0)
        depsp = np.zeros_like(eps)
        N = np.zeros_like(eps)
        has_dir = nxi > 0
        N[has_dir] = xi_tr[has_dir] / nxi[has_dir, None]
        depsp[cone] = dlam[cone, None] * (np.sqrt(1.5) * N[cone] + (Mpsi / 3.0) * IDENTITY)
        k_apex = self.cohesion_term(alpha_apex[apex])
        dvol_apex = (-k_apex / M - p_tr[apex]) / K
        depsp[apex] = xi_tr[apex] / (2.0 * G + Hk) + (dvol_apex / 3.0)[:, None] * IDENTITY
        alpha = np.where(cone, alpha_a + dlam, np.where(apex, alpha_apex, alpha_a))

        epsp = state.plastic_strain + depsp
        ee = eps - epsp
        sig = 2.0 * G * _dev(ee) + (K * ee[:, :3].sum(axis=1))[:, None] * IDENTITY

        tangent = np.broadcast_to(self.C, (eps.shape[0], 6, 6)).copy()
        if cone.any():
            Nc, dl = N[cone], dlam[cone]
            u = np.sqrt(6.0) * G * Nc + K * Mpsi * IDENTITY
            v = np.sqrt(6.0) * G * Nc + K * M * IDENTITY
            c2 = (6.0 * G**2 * dl / q_tr[cone])[:, None, None]
            tangent[cone] -= (np.einsum("mi,mj->mij", u, v) / (a + b - h_e[cone])[:, None, None]
                              + c2 * (P_DEV - np.einsum("mi,mj->mij", Nc, Nc)))
        if apex.any():
            # p = -k(alpha_a + q_tr/a)/M: while softening, dp = (h/(M a)) dq_tr, dq_tr = √6 G N:dε
            h_apex = self._softening_modulus(alpha_apex[apex])
            tangent[apex] = ((2.0 * G * Hk / (2.0 * G + Hk)) * P_DEV
                             - (np.sqrt(6.0) * G * h_apex / (M * a))[:, None, None]
                             * np.einsum("i,mj->mij", IDENTITY, N[apex]))

        regime = np.where(cone, CONE, np.where(apex, APEX, ELASTIC)).astype(np.int8)
        dD = self._mid_point_dissipation(state.stress, sig, state.plastic_strain, epsp)
        new = DruckerPragerState(eps, sig, epsp, alpha, self.free_energy(eps, epsp),
                                 state.dissipation + dD, regime)
        return sig, tangent, new
