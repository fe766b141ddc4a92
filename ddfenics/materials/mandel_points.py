"""What the material-point models share: Mandel constants and the checks and conversions
around a vectorised update (3D Mandel states, plane-strain input and output).

:class:`~ddfenics.materials.drucker_prager.DruckerPrager` and
:class:`~ddfenics.materials.j2.J2Plasticity` keep their states in 3D Mandel notation
(:mod:`ddfenics.notation`); a plane-strain update receives and returns the in-plane
components :data:`PLANE`, the out-of-plane strains staying those of the state.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

#: Mandel identity.
IDENTITY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
#: Deviatoric projector in Mandel notation.
P_DEV = np.eye(6) - np.outer(IDENTITY, IDENTITY) / 3.0
#: In-plane components of a 3D Mandel vector (plane strain: xx, yy, xy).
PLANE = np.array([0, 1, 5])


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
