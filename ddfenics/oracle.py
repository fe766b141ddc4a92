"""Lower-scale experiments ("oracles", paper §3): the interface and the linear elastic one.

An oracle drives a material sample along a :class:`~ddfenics.data.loading_path.LoadingPath`
(mixed strain/stress control per component) and returns its
:class:`~ddfenics.data.response.ResponsePath`. The YADE unit cells (``micro_yade``) and the
constitutive oracles implement the same interface, so the sampling layer does not know
which one it calls.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from .data.loading_path import LoadingPath
from .data.response import ResponsePath
from .method.metric import isotropic_stiffness


@runtime_checkable
class Oracle(Protocol):
    """A lower-scale model that answers loading paths with material responses."""

    #: Short identifier recorded in the data-set provenance.
    name: str

    def run(self, path: LoadingPath) -> ResponsePath:
        """Drive one sample along ``path`` from the model's reference state."""
        ...

    def run_many(self, paths: Sequence[LoadingPath]) -> list[ResponsePath | Exception]:
        """Run independent experiments (possibly in parallel); order is preserved. A path
        whose experiment fails gets the exception in its place, so that one failure costs
        one experiment, not the campaign."""
        ...


def run_each(oracle: "Oracle", paths: Sequence[LoadingPath]) -> list[ResponsePath | Exception]:
    """Serial ``run_many``: every path through ``oracle.run``, failures returned in place."""
    out: list[ResponsePath | Exception] = []
    for p in paths:
        try:
            out.append(oracle.run(p))
        except (ValueError, RuntimeError, ArithmeticError) as exc:
            out.append(exc)
    return out


def mixed_control_solve(C: np.ndarray, eps_known: np.ndarray, sig_known: np.ndarray,
                        stress_controlled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve sig = C eps for the unknown halves of a linear mixed-control state.

    Components with ``stress_controlled`` True take their stress from ``sig_known`` and solve
    for their strain; the others take their strain from ``eps_known``.
    """
    s = np.asarray(stress_controlled, dtype=bool)
    e = ~s
    eps = np.where(e, eps_known, 0.0)
    if s.any():
        rhs = sig_known[s] - C[np.ix_(s, e)] @ eps_known[e]
        eps[s] = np.linalg.solve(C[np.ix_(s, s)], rhs)
    return eps, C @ eps


class LinearElasticOracle:
    """Exact linear elastic material (paper §4.1: E = 100 kPa, nu = 0.3), sig = C eps.

    Its free energy is A = eps.C.eps/2 and it dissipates nothing; it follows any mixed-control
    path exactly. Parameters: ``C`` (Mandel stiffness) or ``E``, ``nu``, ``gdim``.
    """

    def __init__(self, E: float = 100.0, nu: float = 0.3, gdim: int = 3,
                 C: npt.ArrayLike | None = None) -> None:
        self.C = isotropic_stiffness(E, nu, gdim) if C is None else np.array(C, dtype=float)
        self.name = "linear_elastic" if C is None else "linear_elastic(C)"
        self.parameters = {"E": E, "nu": nu, "gdim": gdim} if C is None else {"C": self.C.tolist()}

    def stress(self, strain: npt.ArrayLike) -> np.ndarray:
        """Stress of strain states, row-wise."""
        return np.asarray(strain, dtype=float) @ self.C.T

    def run(self, path: LoadingPath) -> ResponsePath:
        if path.ncomp != self.C.shape[0]:
            raise ValueError(f"path has {path.ncomp} components, the material {self.C.shape[0]}")
        n = path.n_increments
        eps = np.zeros((n + 1, path.ncomp))
        if path.initial_strain is not None:
            eps[0] = path.initial_strain
        sig = np.zeros_like(eps)
        sig[0] = self.C @ eps[0]
        targets = path.targets()
        for k in range(n):
            target = targets.target(k, eps, sig)
            eps[k + 1], sig[k + 1] = mixed_control_solve(self.C, target, target, path.stress_controlled[k])
        A = 0.5 * np.einsum("ki,ki->k", eps, sig)
        return ResponsePath(eps, sig, A, np.zeros(n + 1), metadata={"model": self.name, **path.metadata})

    def run_many(self, paths: Sequence[LoadingPath]) -> list[ResponsePath | Exception]:
        return run_each(self, paths)
