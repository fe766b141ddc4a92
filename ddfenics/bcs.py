"""Boundary conditions and loads of the constraint set C_k (paper eq. 1-3), scaled by time.

Each value is either a constant (number or vector) or a callable ``value(t)`` returning one;
the constraint set evaluates them once per load step. ``where`` is a facet (or cell) tag of
the mesh tags given to the problem, or, for Dirichlet conditions, a geometric locator
``x -> bool array`` evaluated on the nodes (e.g. to pin rigid-body modes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Value = float | Sequence[float] | np.ndarray | Callable[[float], "float | Sequence[float] | np.ndarray"]
Where = int | Callable[[np.ndarray], np.ndarray]


def evaluate(value: Value, t: float, shape: tuple[int, ...]) -> np.ndarray:
    """Value at time ``t`` as an array of ``shape``; a clear error if it does not fit."""
    v = value(t) if callable(value) else value
    a = np.asarray(v, dtype=np.float64)
    if a.shape != shape:
        try:
            a = np.broadcast_to(a, shape).copy()
        except ValueError:
            raise ValueError(f"boundary value has shape {a.shape}, expected {shape}") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"boundary value at t={t} is not finite: {a}")
    return a


@dataclass(frozen=True)
class Dirichlet:
    """Prescribed displacement u_i = value(t) on ``where`` (component ``i``, or all if None).

    The Lagrange multiplier eta of eq. (11) gets the homogeneous version of every Dirichlet
    condition.
    """

    where: Where
    value: Value
    component: int | None = None


PLATEN_MODES = ("force", "displacement")


@dataclass(frozen=True)
class Platen:
    """A rigid platen (the top platen of a triaxial cell, §4.1/§4.2.1): displacement component
    ``component`` of every node on the facets tagged ``where`` is a single unknown delta.

    Per load step the platen is controlled either by its resultant force (``mode(t) ==
    "force"``: ``value(t)`` is the force, e.g. ``-p * area`` for an isotropic compression) or
    by its displacement (``"displacement"``: ``value(t)`` is the displacement since the platen
    last switched to displacement control, or since t = 0). Both controls keep the platen dofs
    in the Dirichlet set of K, so switching never refactorises K: the platen mode is carried
    by one precomputed unit field (see :class:`ddfenics.constraint.ConstraintSet`).
    """

    where: int
    component: int
    value: Value
    mode: str | Callable[[float], str] = "displacement"

    def mode_at(self, t: float) -> str:
        m = self.mode(t) if callable(self.mode) else self.mode
        if m not in PLATEN_MODES:
            raise ValueError(f"platen mode must be one of {PLATEN_MODES}, got {m!r} at t={t}")
        return m


@dataclass(frozen=True)
class Traction:
    """Surface traction vector ``value(t)`` on facets tagged ``where``: f += ∫ t·v ds."""

    where: int
    value: Value


@dataclass(frozen=True)
class Pressure:
    """Pressure ``value(t)`` on facets tagged ``where`` (traction -p n, compression for p > 0)."""

    where: int
    value: Value


@dataclass(frozen=True)
class BodyForce:
    """Body force vector ``value(t)`` per unit volume on cells tagged ``where`` (None: all)."""

    value: Value
    where: int | None = None


def ramp(t0: float, t1: float, v0: float | Sequence[float], v1: float | Sequence[float]
         ) -> Callable[[float], np.ndarray]:
    """Piecewise-linear schedule: ``v0`` before ``t0``, ``v1`` after ``t1``, linear between."""
    if not t1 > t0:
        raise ValueError(f"ramp needs t1 > t0, got t0={t0}, t1={t1}")
    a0, a1 = np.asarray(v0, dtype=float), np.asarray(v1, dtype=float)

    def f(t: float) -> np.ndarray:
        s = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        return (1.0 - s) * a0 + s * a1

    return f
