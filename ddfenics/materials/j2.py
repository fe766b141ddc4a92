r"""Small-strain J2 (von Mises) plasticity, linear isotropic and kinematic hardening, exact energetics.

A pressure-insensitive elastoplastic model for metals, integrated by backward-Euler radial
return (closed form for linear hardening), vectorised over arrays of material points, with the
same protocol as :class:`~ddfenics.materials.drucker_prager.DruckerPrager`
(:class:`~ddfenics.materials.driver.MaterialModel`): it reports stress, consistent tangent, the
free energy A and the dissipation D, and its discrete energy balance eq. (16) holds to
round-off.

Conventions (docs/formats.md): Mandel vectors ``[xx, yy, zz, √2 yz, √2 xz, √2 xy]``, tension
positive, ``s = dev σ``, ``I = [1, 1, 1, 0, 0, 0]``, ``|a| = sqrt(a:a)``.

Model
-----
Elasticity ``σ = C:(ε - εᵖ)``, ``C = 3K P_vol + 2G P_dev``; the plastic strain εᵖ is
deviatoric. Isotropic hardening ``R = H_iso α`` with α the accumulated equivalent plastic
strain, kinematic hardening by the back stress ``X = (2/3) H_kin εᵖ``. With the relative stress
``ξ = s - X``::

    yield function   f = sqrt(3/2)|ξ| - (σ_y + R)
    flow rule        ε̇ᵖ = γ̇ N,   N = ξ/|ξ|          (associative: ∂f/∂σ = sqrt(3/2) N)
    hardening        α̇ = sqrt(2/3)|ε̇ᵖ| = sqrt(2/3) γ̇,   Ẋ = (2/3) H_kin ε̇ᵖ

``H = H_iso + H_kin`` is the plastic modulus of uniaxial tension: ``σ = σ_y + H εᵖ_xx`` on a
monotonic uniaxial stress path (``α = εᵖ_xx``), tangent ``dσ/dε = E H/(E + H)``. Under
uniaxial stress the elastic range after loading to ``σ_max`` (``α_max = (σ_max - σ_y)/H``) is
``[σ_max - 2(σ_y + H_iso α_max), σ_max]``: reverse yield at ``σ_max - 2σ_y`` with kinematic
hardening only (Bauschinger), at ``-σ_max`` with isotropic hardening only.

Thermodynamics (paper eq. 15-16)
--------------------------------
Free energy, quadratic in the state (εᵉ = ε - εᵖ, εᵖ, α)::

    A = ½ εᵉ:C:εᵉ + ½ H_iso α² + (1/3) H_kin εᵖ:εᵖ,
    σ = ∂A/∂εᵉ,   R = ∂A/∂α = H_iso α,   X = ∂A/∂εᵖ = (2/3) H_kin εᵖ.

Continuous dissipation, eq. (15): ``Ḋ = σ:ε̇ - Ȧ = (σ - X):ε̇ᵖ - R α̇ = γ̇ |ξ| - R α̇``; on the
yield surface ``|ξ| = sqrt(2/3)(σ_y + R)``, hence::

    Ḋ = σ_y α̇ >= 0,      D = σ_y α  along any continuous plastic path.

Only the initial yield stress dissipates: the work done against R and X is stored (in
``½ H_iso α²`` and ``(1/3) H_kin εᵖ:εᵖ``).

Discrete balance, eq. (16). Because A is quadratic and C symmetric, for ANY two states a, b::

    ½(σ_a + σ_b):(ε_b - ε_a) - (A_b - A_a)
        = ½(σ_a + σ_b - X_a - X_b):(εᵖ_b - εᵖ_a) - ½(R_a + R_b)(α_b - α_a)              (*)

is an algebraic identity (the mid-point rule is exact for the elastic and the stored parts:
``½(σ_a+σ_b):Δεᵉ = ΔAᵉ``, ``½(R_a+R_b)Δα = Δ(½H_iso α²)``, ``½(X_a+X_b):Δεᵖ =
Δ((1/3)H_kin εᵖ:εᵖ)``). :meth:`J2Plasticity.dissipation_increment` evaluates the right-hand
side of (*), and :meth:`J2Plasticity.update` advances ``state.dissipation`` by it: it is
exactly zero when no plastic flow occurs (elastic unloading/reloading: Δεᵖ = 0, Δα = 0) and
equals the eq. (16) increment to round-off otherwise.

Sign of the discrete increment. A radial-return step from a to b has
``Δεᵖ = sqrt(3/2) Δα N_b`` and ``sqrt(3/2)|ξ_b| = σ_y + R_b``; (*) becomes::

    ΔD = ½ Δα [σ_y + sqrt(3/2) ξ_a:N_b - R_a].

* From a state on the yield surface (``sqrt(3/2)|ξ_a| = σ_y + R_a``), with θ the angle between
  ξ_a and ξ_b: ``ΔD = ½ Δα [σ_y (1 + cos θ) - R_a (1 - cos θ)]``. For continuous loading
  (θ -> 0) and every proportional step (θ = 0, e.g. uniaxial paths) it is ``σ_y Δα`` exactly:
  the discrete D is then the continuous ``σ_y α`` to round-off.
* A step from inside the elastic domain (f_a < 0) in the direction of ξ_a (e.g. the first
  plastic step of a proportional path) has ``ΔD = σ_y Δα + ½ Δα f_a``: less than ``σ_y Δα`` by
  the mid-point quadrature error of a step that is partly elastic, and >= 0 unless it starts
  more than 2σ_y inside the yield surface (``-f_a > 2σ_y``, possible only once ``R_a > σ_y``).
* In general ``sqrt(3/2)|ξ_a| <= σ_y + R_a`` (a is admissible) gives ``ΔD >= -R_a Δα``:
  without isotropic hardening (R = 0) ΔD >= 0 for EVERY step, however coarse.
* With isotropic hardening a single coarse plastic step can make ΔD negative: from the yield
  surface, one that turns ξ by more than ``θ_c = 2 arctan sqrt(σ_y/R_a)`` (a full reversal
  in one step gives ``ΔD = -R_a Δα``). Such steps must be refined: :meth:`J2Plasticity.update`
  does so itself (``refine=True``, the default;
  :func:`~ddfenics.materials.mandel_points.refined_step`), and
  :func:`ddfenics.materials.driver.drive` checks every increment of a response and reports one.

Return mapping (trial ``σ_tr = C:(ε_new - εᵖ_old)``, ``ξ_tr = dev σ_tr - X_old``,
``q_tr = sqrt(3/2)|ξ_tr|``, ``f_tr = q_tr - σ_y - R_old``)
-----------------------------------------------------------------------------------------
* elastic if ``f_tr <= tol * (q_tr + σ_y + R_old)``;
* plastic otherwise, in closed form (linear hardening): ``Δα = f_tr/(3G + H)``,
  ``Δεᵖ = sqrt(3/2) Δα N``, ``N = ξ_tr/|ξ_tr|`` (the direction is kept), ``σ = σ_tr - √6 G Δα
  N``, ``α = α_old + Δα``, ``X = X_old + (2/3)H_kin Δεᵖ``; then ``sqrt(3/2)|ξ| = q_tr - (3G +
  H_kin)Δα = σ_y + R_old + H_iso Δα`` exactly.

Consistent tangent dσ/dε (Mandel, 6×6, symmetric)::

    elastic:  C
    plastic:  C - (6G²/(3G + H)) N ⊗ N - (6G² Δα/q_tr)(P_dev - N ⊗ N)

(positive definite for H > 0, since ``q_tr - 3GΔα > 0``; with H = 0, perfect plasticity, it is
singular in the direction N).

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

#: Regimes of the last update.
ELASTIC, PLASTIC = 0, 1


@dataclass(frozen=True)
class J2PlasticityState:
    """State of M material points (arrays, 3D Mandel), after the last converged update.

    ``plastic_strain`` εᵖ (deviatoric) gives the back stress ``X = (2/3) H_kin εᵖ``;
    ``accumulated_plastic_strain`` is α, ``α̇ = sqrt(2/3)|ε̇ᵖ|``, which gives ``R = H_iso α``.
    ``regime`` records how the last update ended: 0 elastic, 1 plastic (radial return).
    """

    strain: np.ndarray          # (M, 6) total strain
    stress: np.ndarray          # (M, 6)
    plastic_strain: np.ndarray  # (M, 6) εᵖ
    accumulated_plastic_strain: np.ndarray  # (M,) α
    free_energy: np.ndarray     # (M,)   A
    dissipation: np.ndarray     # (M,)   D, cumulative
    regime: np.ndarray          # (M,)   int8

    @property
    def n_points(self) -> int:
        return self.strain.shape[0]


class J2Plasticity:
    """Von Mises plasticity with linear isotropic and linear kinematic hardening (see module
    doc).

    Parameters (units: the user's, MPa in the defaults)
    ----------
    E, nu : Young's modulus (> 0) and Poisson's ratio (-1 < nu < 0.5).
    yield_stress : initial uniaxial yield stress σ_y > 0.
    isotropic_hardening : H_iso >= 0, ``R = H_iso α``.
    kinematic_hardening : H_kin >= 0, ``X = (2/3) H_kin εᵖ``. ``H_iso = H_kin = 0`` is perfect
        plasticity.
    yield_tol : relative tolerance of the elastic check (f_tr <= tol · stress scale).
    refine : integrate a step whose dissipation would fall (a load reversal in one step) in
        halves along its strain path (:func:`~ddfenics.materials.mandel_points.refined_step`),
        so that D never decreases; False: every update is one backward-Euler step.

    Defaults (MPa): a mild steel, E = 200 GPa, nu = 0.3, σ_y = 250 MPa, H_iso = H_kin = 1 GPa
    (uniaxial plastic modulus H = 2 GPa, tangent E H/(E + H) ≈ 1.98 GPa).
    """

    def __init__(self, E: float = 2.0e5, nu: float = 0.3, yield_stress: float = 250.0,
                 isotropic_hardening: float = 1.0e3, kinematic_hardening: float = 1.0e3, *,
                 yield_tol: float = 1e-12, refine: bool = True) -> None:
        values = dict(E=E, nu=nu, yield_stress=yield_stress, isotropic_hardening=isotropic_hardening,
                      kinematic_hardening=kinematic_hardening, yield_tol=yield_tol)
        for name, v in values.items():
            if not np.isfinite(v):
                raise ValueError(f"J2 parameter {name} must be finite, got {v}")
        if not E > 0:
            raise ValueError(f"Young's modulus must be positive, got E={E}")
        if not -1.0 < nu < 0.5:
            raise ValueError(f"Poisson's ratio must lie in (-1, 0.5), got nu={nu}")
        if not yield_stress > 0:
            raise ValueError(f"yield stress must be positive, got yield_stress={yield_stress}")
        if not isotropic_hardening >= 0:
            raise ValueError(f"isotropic hardening modulus must be >= 0, got {isotropic_hardening}")
        if not kinematic_hardening >= 0:
            raise ValueError(f"kinematic hardening modulus must be >= 0, got {kinematic_hardening}")
        if not 0 < yield_tol < 1e-3:
            raise ValueError(f"yield_tol must lie in (0, 1e-3), got {yield_tol}")
        self.parameters = {k: float(v) for k, v in values.items()}
        self.E, self.nu = float(E), float(nu)
        self.K = E / (3.0 * (1.0 - 2.0 * nu))
        self.G = E / (2.0 * (1.0 + nu))
        self.yield_stress = float(yield_stress)
        self.H_iso = float(isotropic_hardening)
        self.H_kin = float(kinematic_hardening)
        self.H = self.H_iso + self.H_kin
        self.yield_tol = float(yield_tol)
        self.refine = bool(refine)
        self.C = isotropic_stiffness(E, nu, 3)

    def __repr__(self) -> str:
        args = ", ".join([f"{k}={v:g}" for k, v in self.parameters.items()] + ([] if self.refine else ["refine=False"]))
        return f"J2Plasticity({args})"

    # ------------------------------------------------------------------ helpers
    def elastic_stiffness(self, ncomp: int = 6) -> np.ndarray:
        """Elastic Mandel stiffness, 3D (6×6) or plane strain (3×3)."""
        if ncomp not in (3, 6):
            raise ValueError(f"ncomp must be 6 (3D) or 3 (plane strain), got {ncomp}")
        return self.C if ncomp == 6 else self.C[np.ix_(PLANE, PLANE)]

    def back_stress(self, state: J2PlasticityState) -> np.ndarray:
        """X = (2/3) H_kin εᵖ, (M, 6)."""
        return (2.0 / 3.0) * self.H_kin * _dev(state.plastic_strain)

    def current_yield_stress(self, accumulated_plastic_strain: npt.ArrayLike) -> np.ndarray:
        """σ_y + R(α) = σ_y + H_iso α: the radius of the yield surface, in uniaxial stress."""
        return self.yield_stress + self.H_iso * np.asarray(accumulated_plastic_strain, dtype=float)

    def yield_function(self, stress: npt.ArrayLike, plastic_strain: npt.ArrayLike,
                       accumulated_plastic_strain: npt.ArrayLike = 0.0) -> np.ndarray:
        """f = sqrt(3/2)|dev σ - X| - (σ_y + H_iso α) for 3D Mandel stresses and plastic
        strains (α = 0 by default: the virgin yield stress)."""
        sig = np.asarray(stress, dtype=float)
        xi = _dev(sig) - (2.0 / 3.0) * self.H_kin * _dev(np.asarray(plastic_strain, dtype=float))
        return np.sqrt(1.5 * _dot(xi, xi)) - self.current_yield_stress(accumulated_plastic_strain)

    def free_energy(self, strain: np.ndarray, plastic_strain: np.ndarray,
                    accumulated_plastic_strain: np.ndarray) -> np.ndarray:
        """A = ½ εᵉ:C:εᵉ + ½ H_iso α² + (1/3) H_kin εᵖ:εᵖ, row-wise (3D Mandel)."""
        ee = strain - plastic_strain
        tr = ee[..., :3].sum(axis=-1)
        de = _dev(ee)
        alpha = np.asarray(accumulated_plastic_strain, dtype=float)
        return (0.5 * self.K * tr**2 + self.G * _dot(de, de) + 0.5 * self.H_iso * alpha**2
                + (self.H_kin / 3.0) * _dot(plastic_strain, plastic_strain))

    def dissipation_increment(self, old: J2PlasticityState, new: J2PlasticityState) -> np.ndarray:
        """Right-hand side of identity (*): ½(σ_a+σ_b-X_a-X_b):(εᵖ_b-εᵖ_a) - ½(R_a+R_b)(α_b-α_a),
        the eq. (16) increment."""
        return self._mid_point_dissipation(old.stress, new.stress, old.plastic_strain, new.plastic_strain,
                                           old.accumulated_plastic_strain, new.accumulated_plastic_strain)

    def _mid_point_dissipation(self, sig_a: np.ndarray, sig_b: np.ndarray, epsp_a: np.ndarray,
                               epsp_b: np.ndarray, alpha_a: np.ndarray, alpha_b: np.ndarray) -> np.ndarray:
        drive = sig_a + sig_b - (2.0 / 3.0) * self.H_kin * (epsp_a + epsp_b)
        return 0.5 * _dot(drive, epsp_b - epsp_a) - 0.5 * self.H_iso * (alpha_a + alpha_b) * (alpha_b - alpha_a)

    # ------------------------------------------------------------------ states
    def initial_state(self, n_points: int,
                      stress: npt.ArrayLike | None = None) -> J2PlasticityState:
        """Virgin state of ``n_points`` points: no plastic strain, α = 0, D = 0.

        ``stress`` (3D Mandel, (6,) or (n_points, 6)): the points start at the elastic strain
        C⁻¹σ that gives it, with A = ½ σ:C⁻¹:σ. It must lie in the elastic domain,
        ``sqrt(3/2)|dev σ| <= σ_y``.
        """
        sig = initial_stresses(n_points, stress)
        epsp = np.zeros((n_points, 6))
        alpha = np.zeros(n_points)
        f = self.yield_function(sig, epsp, alpha)
        check_elastic(f, np.abs(sig).max(axis=-1) + self.yield_stress, self.yield_tol, sig)
        eps = elastic_strain(sig, self.K, self.G)
        return J2PlasticityState(eps, sig, epsp, alpha, self.free_energy(eps, epsp, alpha),
                                 np.zeros(n_points), np.zeros(n_points, dtype=np.int8))

    # ------------------------------------------------------------------ return mapping
    def update(self, strain: npt.ArrayLike, state: J2PlasticityState
               ) -> tuple[np.ndarray, np.ndarray, J2PlasticityState]:
        """Backward-Euler (radial return) step of all points from ``state`` to total strain
        ``strain``.

        ``strain``: (M, 6) 3D or (M, 3) plane strain, Mandel. Returns the stress (M, ncomp),
        the consistent tangent dσ/dε (M, ncomp, ncomp) and the new state. ``state`` is not
        modified, so the update can be repeated within a Newton loop and the state committed
        only at convergence (as :meth:`DruckerPrager.update
        <ddfenics.materials.drucker_prager.DruckerPrager.update>`).
        """
        eps, plane = full_strain(strain, state)
        sig, tangent, new = refined_step(self._return_map, eps, state, MAX_REFINEMENTS if self.refine else 0)
        return update_output(sig, tangent, new, plane)

    def _return_map(self, eps: np.ndarray, state: J2PlasticityState) -> tuple[np.ndarray, np.ndarray, J2PlasticityState]:
        """One backward-Euler step of all points to the 3D strains ``eps``."""
        K, G, H = self.K, self.G, self.H
        alpha_a = state.accumulated_plastic_strain

        ee_tr = eps - state.plastic_strain
        xi_tr = 2.0 * G * _dev(ee_tr) - (2.0 / 3.0) * self.H_kin * state.plastic_strain
        nxi = np.sqrt(_dot(xi_tr, xi_tr))
        q_tr = np.sqrt(1.5) * nxi
        radius = self.current_yield_stress(alpha_a)
        f_tr = q_tr - radius
        plastic = f_tr > self.yield_tol * (q_tr + radius)

        dalpha = np.where(plastic, f_tr / (3.0 * G + H), 0.0)
        N = np.zeros_like(eps)
        N[plastic] = xi_tr[plastic] / nxi[plastic, None]
        depsp = np.zeros_like(eps)
        depsp[plastic] = (np.sqrt(1.5) * dalpha[plastic])[:, None] * N[plastic]
        epsp = state.plastic_strain + depsp
        alpha = alpha_a + dalpha
        ee = eps - epsp
        sig = 2.0 * G * _dev(ee) + (K * ee[:, :3].sum(axis=1))[:, None] * IDENTITY

        tangent = np.broadcast_to(self.C, (eps.shape[0], 6, 6)).copy()
        if plastic.any():
            Np = N[plastic]
            NN = np.einsum("mi,mj->mij", Np, Np)
            c2 = (6.0 * G**2 * dalpha[plastic] / q_tr[plastic])[:, None, None]
            tangent[plastic] -= (6.0 * G**2 / (3.0 * G + H)) * NN + c2 * (P_DEV - NN)

        regime = np.where(plastic, PLASTIC, ELASTIC).astype(np.int8)
        dD = self._mid_point_dissipation(state.stress, sig, state.plastic_strain, epsp, alpha_a, alpha)
        new = J2PlasticityState(eps, sig, epsp, alpha, self.free_energy(eps, epsp, alpha),
                                state.dissipation + dD, regime)
        return sig, tangent, new
