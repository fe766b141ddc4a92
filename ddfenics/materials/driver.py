"""Drive a material-point model along a mixed-control loading path (paper §4.2.5).

In every increment each component is strain- or stress-controlled
(:class:`~ddfenics.data.loading_path.LoadingPath`). Strain-controlled components take their target;
the strains of the stress-controlled ones are found by Newton's method on the stress residual
with the consistent tangent, the model being integrated by backward Euler from the last
converged state. Targets are cumulative within a control segment (docs/formats.md), exactly as
in :meth:`ddfenics.oracle.LinearElasticOracle.run`, so that errors do not accumulate.

Each increment may be split into ``substeps`` equal sub-increments (of the controlled
quantities), and a sub-increment whose Newton iteration fails is bisected up to
``max_bisections`` times before :class:`DriverConvergenceError` is raised.

Energetics of the response (one row per increment end, row 0 = start state):

* ``free_energy`` A and ``dissipation`` D, with D advanced per row by the model's exact form of
  eq. (16) between the row states (for the Drucker-Prager model, identity (*) of
  :mod:`ddfenics.materials.drucker_prager`): ``D_{k+1} - D_k = ½(σ_k+σ_{k+1}):Δε - ΔA`` to
  round-off, and exactly 0 in elastic increments;
* ``external_work``: cumulative mid-point work ``Σ ½(σ_k+σ_{k+1}):Δε`` (diagnostic; equals
  ``A - A_0 + D`` to round-off);
* ``frictional_dissipation``: the model's own dissipation summed over the sub-increments (the
  analogue of eq. 24 for DEM cells). It equals ``dissipation`` for ``substeps = 1`` and differs
  from it by the quadrature error of the mid-point rule otherwise.

A row whose dissipation increment is negative beyond round-off (a coarse plastic increment, see
the sign discussion in :mod:`ddfenics.materials.drucker_prager`) raises ``ValueError`` naming
the increment: such data would violate the second law and be rejected by
:meth:`ddfenics.data.response.ResponsePath.validate` anyway.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from ..data.loading_path import LoadingPath
from ..data.response import ResponsePath
from .mandel_points import DISSIPATION_ROUND_OFF, carried_components, dissipation_scale


class DriverConvergenceError(RuntimeError):
    """Newton's method on the stress-controlled components failed in an increment."""

    def __init__(self, increment: int, detail: str) -> None:
        self.increment = increment
        super().__init__(f"increment {increment}: mixed-control Newton iteration failed ({detail})")


class MaterialState(Protocol):
    strain: np.ndarray
    stress: np.ndarray
    free_energy: np.ndarray
    dissipation: np.ndarray


class MaterialModel(Protocol):
    """What the driver needs from a vectorised material-point model."""

    def initial_state(self, n_points: int, stress: npt.ArrayLike | None = None) -> Any: ...

    def update(self, strain: npt.ArrayLike, state: Any) -> tuple[np.ndarray, np.ndarray, Any]: ...

    def dissipation_increment(self, old: Any, new: Any) -> np.ndarray: ...

    def elastic_stiffness(self, ncomp: int = 6) -> np.ndarray: ...


def isotropic_stress(p: float, ncomp: int = 6) -> np.ndarray:
    """Mandel vector of an isotropic compression ``p`` (> 0 compressive): -p on the normals.

    ``ncomp = 3`` gives the in-plane part of a plane-strain state.
    """
    if ncomp not in (3, 6):
        raise ValueError(f"ncomp must be 3 or 6, got {ncomp}")
    s = np.zeros(ncomp)
    s[: 3 if ncomp == 6 else 2] = -float(p)
    return s


def _components(state: MaterialState, ncomp: int) -> tuple[np.ndarray, np.ndarray]:
    """Strain and stress of a one-point state in the path's components."""
    idx = carried_components(ncomp)
    return state.strain[0, idx], state.stress[0, idx]


def drive(model: MaterialModel, path: LoadingPath, initial_stress: npt.ArrayLike | None = None,
          substeps: int = 1, stress_rtol: float = 1e-11, max_iterations: int = 30,
          max_bisections: int = 8, dissipation_tol: float = DISSIPATION_ROUND_OFF) -> ResponsePath:
    """Run one material point along ``path`` from its virgin state under ``initial_stress``.

    Parameters
    ----------
    model : e.g. :class:`~ddfenics.materials.drucker_prager.DruckerPrager`.
    path : 3D (6 components) or plane-strain (3 components) loading path.
    initial_stress : full 3D Mandel stress (6,) of the reference state (e.g.
        ``isotropic_stress(100.0)``), also for plane-strain paths; ``None``: stress free. The
        start strain is the elastic strain giving it. ``path.initial_strain/initial_stress``
        are informational only (docs/formats.md) and ignored.
    substeps : equal sub-increments per increment (>= 1).
    stress_rtol : Newton converges when ``max|σ_i - target_i| <= stress_rtol * scale`` over the
        stress-controlled components, ``scale = max(|target|∞, |σ|∞, 1e-6 |C|∞)``.
    max_iterations, max_bisections : Newton iterations per sub-increment; bisections of a
        failing sub-increment before giving up.
    dissipation_tol : a row with ``ΔD < -dissipation_tol * max(|A|, |W|, |D|)`` raises.

    Returns the :class:`~ddfenics.data.response.ResponsePath` (n+1 rows).
    """
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps}")
    if int(max_bisections) != max_bisections or max_bisections < 0:
        raise ValueError(f"max_bisections must be a non-negative integer, got {max_bisections}")
    if not 0 < stress_rtol < 1e-3:
        raise ValueError(f"stress_rtol must lie in (0, 1e-3), got {stress_rtol}")
    if initial_stress is not None and np.shape(initial_stress) != (6,):
        raise ValueError("initial_stress must be the full 3D Mandel stress (6 components), "
                         f"also for plane-strain paths; got shape {np.shape(initial_stress)}")
    ncomp, n = path.ncomp, path.n_increments
    C = model.elastic_stiffness(ncomp)
    stress_floor = 1e-6 * np.abs(C).max()

    def newton(state: Any, target: np.ndarray, mask: np.ndarray) -> Any | None:
        """Backward-Euler step to the mixed target; ``None`` if Newton fails."""
        eps0, sig0 = _components(state, ncomp)
        s, e = mask, ~mask
        eps = np.where(e, target, eps0)
        if s.any():   # elastic predictor for the stress-controlled strains
            rhs = target[s] - sig0[s] - C[np.ix_(s, e)] @ (target[e] - eps0[e])
            eps[s] = eps0[s] + np.linalg.solve(C[np.ix_(s, s)], rhs)
        for _ in range(max_iterations):
            sig, tangent, new = model.update(eps[None], state)
            r = sig[0, s] - target[s]
            scale = max(np.abs(target[s]).max(initial=0.0), np.abs(sig).max(), stress_floor)
            if not np.all(np.isfinite(r)):
                return None
            if np.abs(r).max(initial=0.0) <= stress_rtol * scale:
                return new
            try:
                eps[s] -= np.linalg.solve(tangent[0][np.ix_(s, s)], r)
            except np.linalg.LinAlgError:
                return None
        return None

    def advance(state: Any, x0: np.ndarray, x1: np.ndarray, mask: np.ndarray, k: int,
                depth: int) -> Any:
        """From ``state`` (controlled quantities ``x0``) to the target ``x1``, bisecting."""
        new = newton(state, x1, mask)
        if new is not None:
            return new
        if depth == max_bisections:
            raise DriverConvergenceError(k, f"no convergence in {max_iterations} iterations "
                                            f"after {max_bisections} bisections")
        xm = 0.5 * (x0 + x1)
        mid = advance(state, x0, xm, mask, k, depth + 1)
        return advance(mid, xm, x1, mask, k, depth + 1)

    state = model.initial_state(1, initial_stress)
    eps = np.zeros((n + 1, ncomp))
    sig = np.zeros((n + 1, ncomp))
    A = np.zeros(n + 1)
    D = np.zeros(n + 1)
    D_model = np.zeros(n + 1)
    eps[0], sig[0] = _components(state, ncomp)
    A[0] = state.free_energy[0]
    D_model[0] = state.dissipation[0]
    targets = path.targets()
    for k in range(n):
        mask = path.stress_controlled[k]
        target = targets.target(k, eps, sig)
        x_start = np.where(mask, sig[k], eps[k])
        row_start = state
        fractions = np.arange(substeps + 1) / substeps
        for j in range(substeps):
            x0 = x_start + fractions[j] * (target - x_start)
            x1 = target if j == substeps - 1 else x_start + fractions[j + 1] * (target - x_start)
            state = advance(state, x0, x1, mask, k, 0)
        eps[k + 1], sig[k + 1] = _components(state, ncomp)
        A[k + 1] = state.free_energy[0]
        dD = float(model.dissipation_increment(row_start, state)[0])
        W_k = 0.5 * (sig[k] + sig[k + 1]) @ (eps[k + 1] - eps[k])
        energy = float(dissipation_scale(A[k], A[k + 1], W_k, D[k]))
        if dD < -dissipation_tol * energy:
            raise ValueError(f"increment {k}: the mid-point dissipation increment of eq. (16) is "
                             f"negative (ΔD = {dD:.4g}, energy scale {energy:.4g}); the plastic "
                             "increment is too coarse (e.g. a load reversal in one step): refine "
                             "the loading path")
        D[k + 1] = D[k] + dD
        D_model[k + 1] = state.dissipation[0]
    work = np.concatenate([[0.0], np.cumsum(0.5 * np.einsum("ki,ki->k", sig[1:] + sig[:-1],
                                                             np.diff(eps, axis=0)))])
    return ResponsePath(eps, sig, A, D,
                        diagnostics={"external_work": work,
                                     "frictional_dissipation": D_model - D_model[0]},
                        metadata=dict(path.metadata))
