"""Boundary conditions and loads of the constraint set C_k (paper eq. 1-3), scaled by time.

Each value is either a constant (number or vector) or a callable ``value(t)`` returning one;
the constraint set evaluates them once per load step. ``where`` is a facet (or cell) tag of
the mesh tags given to the problem, or, for Dirichlet conditions, a geometric locator
``x -> bool array`` evaluated on the nodes (e.g. to pin rigid-body modes).

Specifications are checked when made and when evaluated, with errors that name the condition:
``where`` must be a tag (an array of facets is refused: tag them), a vector load (traction,
body force) needs one value per component (a scalar is refused, never broadcast), a callable
must return numbers (None is named as such). Only a Dirichlet value of all components may be
a scalar: it holds for every component.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Value = float | Sequence[float] | np.ndarray | Callable[[float], "float | Sequence[float] | np.ndarray"]
Where = int | Callable[[np.ndarray], np.ndarray]


def evaluate(value: Value, t: float, shape: tuple[int, ...], who: str = "boundary value", *,
             scalar_fills: bool = False) -> np.ndarray:
    """Value at time ``t`` as an array of ``shape``; a clear error naming ``who`` if it is
    None, not numeric, of another shape or not finite. With ``scalar_fills`` a scalar stands
    for every component (a Dirichlet value of all components); never for a vector load."""
    v = value(t) if callable(value) else value
    if v is None:
        raise ValueError(f"{who}: the value callable returned None at t={t}; it must return "
                         f"{'a number' if shape == () else f'{shape[0]} numbers'}")
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{who}: value at t={t} is not numeric: {v!r}") from None
    if a.shape != shape:
        if not (scalar_fills and a.shape == ()):
            want = "a scalar" if shape == () else f"a vector of {shape[0]} components"
            raise ValueError(f"{who}: boundary value has shape {a.shape} at t={t}, expected {shape} ({want})")
        a = np.full(shape, float(a))
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{who}: boundary value at t={t} is not finite: {a}")
    return a


def check_where(where: object, who: str, *, locator: bool = False, optional: bool = False) -> None:
    """``where`` must be an integer tag (or, with ``locator``, a callable; with ``optional``,
    None): a clear TypeError otherwise, e.g. for an array of facets."""
    if optional and where is None or locator and callable(where):
        return
    if isinstance(where, (int, np.integer)) and not isinstance(where, (bool, np.bool_)):
        return
    got = (f"an array of {np.size(where)} entries" if isinstance(where, (np.ndarray, list, tuple))
           else f"{type(where).__name__} {where!r}")
    alt = " or a locator x -> bool array" if locator else ""
    raise TypeError(f"{who}: where must be an integer tag of the mesh tags given to the problem{alt}, got {got}; "
                    "to select a set of entities, tag them (dolfinx.mesh.meshtags(mesh, dim, entities, tag)) "
                    "and pass the tag")


def check_value(value: object, who: str, *, vector: bool) -> None:
    """A constant ``value`` must be numeric, and a vector where the load is one (a callable
    is checked when it is evaluated)."""
    if callable(value):
        return
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{who}: value must be a number, a sequence of numbers or a callable value(t), "
                        f"got {value!r}") from None
    if vector and a.ndim == 0:
        raise ValueError(f"{who}: a vector load needs one value per component (e.g. [0.0, 0.0, {float(a):g}]), "
                         f"got the scalar {float(a):g}; a normal load is a Pressure")


@dataclass(frozen=True)
class Dirichlet:
    """Prescribed displacement u_i = value(t) on ``where`` (component ``i``, or all if None).

    The Lagrange multiplier eta of eq. (11) gets the homogeneous version of every Dirichlet
    condition.
    """

    where: Where
    value: Value
    component: int | None = None

    def __post_init__(self) -> None:
        who = f"Dirichlet(where={self.where!r:.40})"
        check_where(self.where, who, locator=True)
        check_value(self.value, who, vector=False)
        if self.component is not None and not isinstance(self.component, (int, np.integer)):
            raise TypeError(f"{who}: component must be an integer or None (all components), got {self.component!r}")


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
    by one precomputed unit field (see :class:`ddfenics.fem.constraint.ConstraintSet`).
    """

    where: int
    component: int
    value: Value
    mode: str | Callable[[float], str] = "displacement"

    def __post_init__(self) -> None:
        who = f"Platen(where={self.where!r:.40})"
        check_where(self.where, who)
        check_value(self.value, who, vector=False)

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

    def __post_init__(self) -> None:
        who = f"Traction(where={self.where!r:.40})"
        check_where(self.where, who)
        check_value(self.value, who, vector=True)


@dataclass(frozen=True)
class Pressure:
    """Pressure ``value(t)`` on facets tagged ``where`` (traction -p n, compression for p > 0)."""

    where: int
    value: Value

    def __post_init__(self) -> None:
        who = f"Pressure(where={self.where!r:.40})"
        check_where(self.where, who)
        check_value(self.value, who, vector=False)


@dataclass(frozen=True)
class BodyForce:
    """Body force vector ``value(t)`` per unit volume on cells tagged ``where`` (None: all)."""

    value: Value
    where: int | None = None

    def __post_init__(self) -> None:
        who = f"BodyForce(where={self.where!r:.40})"
        check_where(self.where, who, optional=True)
        check_value(self.value, who, vector=True)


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
