"""What the material-point models share: Mandel constants and the checks and conversions
around a vectorised update (3D Mandel states, plane-strain input and output).

:class:`~ddfenics.materials.drucker_prager.DruckerPrager` and
:class:`~ddfenics.materials.j2.J2Plasticity` keep their states in 3D Mandel notation
(:mod:`ddfenics.data.notation`); a plane-strain update receives and returns the in-plane
components :data:`PLANE`, the out-of-plane strains staying those of the state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Any

import numpy as np
import numpy.typing as npt

#: Mandel identity.
IDENTITY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
#: Deviatoric projector in Mandel notation.
P_DEV = np.eye(6) - np.outer(IDENTITY, IDENTITY) / 3.0
#: In-plane components of a 3D Mandel vector (plane strain: xx, yy, xy).
PLANE = np.array([0, 1, 5])


def carried_components(ncomp: int) -> slice | np.ndarray:
    """The components of the models' 3D Mandel states that strains and stresses of ``ncomp``
    components carry: all of them (6, 3D) or the in-plane ones :data:`PLANE` (3, plane strain).
    A ValueError for any other count."""
    if ncomp == 6:
        return slice(None)
    if ncomp == 3:
        return PLANE
    raise ValueError(f"need 6 (3D) or 3 (plane strain) Mandel components, got {ncomp}")


def deviator(a: np.ndarray) -> np.ndarray:
    """The deviatoric part of Mandel vectors (last axis)."""
    return a - (a[..., :3].sum(axis=-1, keepdims=True) / 3.0) * IDENTITY


def inner(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise inner products of Mandel vectors (last axis)."""
    return np.einsum("...i,...i->...", a, b)


def initial_stresses(n_points: int, stress: npt.ArrayLike | None) -> np.ndarray:
    """(n_points, 6) initial stresses from one 3D Mandel stress (6,), one per point
    (n_points, 6), or None (stress free); a ValueError for a bad count or stress."""
    if int(n_points) != n_points or n_points < 1:
        raise ValueError(f"n_points must be a positive integer, got {n_points}")
    sig = np.zeros((n_points, 6))
    if stress is not None:
        s = np.asarray(stress, dtype=float)
        if s.shape not in ((6,), (n_points, 6)) or not np.all(np.isfinite(s)):
            raise ValueError(f"initial stress must be a finite 3D Mandel vector (6,) or "
                             f"({n_points}, 6), got shape {s.shape}")
        sig[:] = s
    return sig


def check_elastic(f: np.ndarray, scale: np.ndarray, yield_tol: float, sig: np.ndarray) -> None:
    """A ValueError naming the first point whose yield function ``f`` exceeds ``yield_tol``
    times its ``scale``: an initial stress outside the elastic domain."""
    bad = f > yield_tol * scale
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"initial stress of point {i} lies outside the elastic domain "
                         f"(f = {f[i]:.6g} > 0): {sig[i].tolist()}")


def elastic_strain(sig: np.ndarray, K: float, G: float) -> np.ndarray:
    """C⁻¹σ of isotropic elasticity (bulk modulus K, shear modulus G)."""
    return deviator(sig) / (2.0 * G) + (sig[:, :3].sum(axis=1) / (9.0 * K))[:, None] * IDENTITY


def full_strain(strain: npt.ArrayLike, state: Any) -> tuple[np.ndarray, bool]:
    """The 3D strain of an update and whether it is plane strain: ``strain`` is (M, 6), or
    (M, 3) in-plane with the out-of-plane strains of ``state`` (M = ``state.n_points``); a
    ValueError for another shape or values that are not finite."""
    eps_in = np.asarray(strain, dtype=float)
    if eps_in.ndim != 2 or eps_in.shape[1] not in (3, 6) or eps_in.shape[0] != state.n_points:
        raise ValueError(f"strain must have shape ({state.n_points}, 6) or "
                         f"({state.n_points}, 3), got {eps_in.shape}")
    if not np.all(np.isfinite(eps_in)):
        raise ValueError("strain contains NaN or inf")
    if eps_in.shape[1] == 3:
        eps = state.strain.copy()
        eps[:, PLANE] = eps_in
        return eps, True
    return eps_in.copy(), False


def update_output(sig: np.ndarray, tangent: np.ndarray, new: Any, plane: bool) -> tuple[np.ndarray, np.ndarray, Any]:
    """(stress, tangent, new state) of an update, in-plane components for plane strain."""
    if plane:
        return sig[:, PLANE], tangent[:, PLANE][:, :, PLANE], new
    return sig, tangent, new


#: a step's dissipation "falls" when ΔD < -DISSIPATION_ROUND_OFF · max(|A_a|, |A_b|, |W|, |D_a|)
DISSIPATION_ROUND_OFF = 1e-12
#: how often a step whose dissipation falls is halved, at most (2**MAX_REFINEMENTS sub-steps)
MAX_REFINEMENTS = 10


def dissipation_scale(A_a: npt.ArrayLike, A_b: npt.ArrayLike, work: npt.ArrayLike, D_a: npt.ArrayLike) -> np.ndarray:
    """The energy scale a fall of D is measured against: max(|A_a|, |A_b|, |W|, |D_a|), the
    free energies of the two states, the mid-point work between them and the committed D (row
    by row; :func:`dissipation_falls`, the driver's check of a response)."""
    return np.max(np.abs([A_a, A_b, work, D_a]), axis=0)


def dissipation_falls(old: Any, new: Any) -> np.ndarray:
    """Rows whose step from ``old`` to ``new`` decreases D beyond round-off
    (:data:`DISSIPATION_ROUND_OFF` of :func:`dissipation_scale`)."""
    work = 0.5 * inner(old.stress + new.stress, new.strain - old.strain)
    scale = dissipation_scale(old.free_energy, new.free_energy, work, old.dissipation)
    return new.dissipation - old.dissipation < -DISSIPATION_ROUND_OFF * scale


def _rows(state: Any, idx: np.ndarray) -> Any:
    return type(state)(**{f.name: getattr(state, f.name)[idx] for f in fields(state)})


def _set_rows(state: Any, idx: np.ndarray, part: Any) -> None:
    for f in fields(state):
        getattr(state, f.name)[idx] = getattr(part, f.name)


def refined_step(step: Callable[[np.ndarray, Any], tuple[np.ndarray, np.ndarray, Any]], strain: np.ndarray,
                 state: Any, refinements: int = MAX_REFINEMENTS) -> tuple[np.ndarray, np.ndarray, Any]:
    r"""One backward-Euler ``step(strain, state) -> (stress, tangent, new)`` (3D Mandel), with
    the steps whose dissipation falls refined.

    A single plastic step that turns the stress direction far (a load reversal in one step)
    can give ΔD < 0 by the mid-point form of eq. (16) that the models use (the sign discussions
    in :mod:`~ddfenics.materials.drucker_prager` and :mod:`~ddfenics.materials.j2`): the
    second law is broken by the quadrature, not by the model. Those rows are integrated instead
    in two halves along the straight strain path, ε_a -> ½(ε_a + ε_b) -> ε_b, recursively up
    to ``refinements`` times (0: one step). D is then the sum of the sub-steps' non-negative
    increments, and ``A_b - A_a + ΔD`` equals the mid-point work of the sub-steps (the row's
    own ``½(σ_a + σ_b):Δε`` only to the quadrature error of the refined path). The update
    stays a function of (state, strain), so a FE solution and data driven along its strain
    paths agree exactly. The tangent of a refined row is its last sub-step's.
    """
    sig, tangent, new = step(strain, state)
    if refinements == 0:
        return sig, tangent, new
    falls = dissipation_falls(state, new)
    if not falls.any():
        return sig, tangent, new
    idx = np.flatnonzero(falls)
    old = _rows(state, idx)
    _, _, half = refined_step(step, 0.5 * (old.strain + strain[idx]), old, refinements - 1)
    sig[idx], tangent[idx], part = refined_step(step, strain[idx], half, refinements - 1)
    _set_rows(new, idx, part)
    return sig, tangent, new
