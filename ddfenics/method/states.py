"""When two material states are the same: one definition for the search and the expansion.

A material state is ``(eps, sig)``, and for history-dependent data also the free energy A
and the dissipation D (paper §2.2: the same strain and stress reached with another
dissipation is another state of the material). States are compared in the coordinates

    key = [ z,  A / sqrt(e),  D / sqrt(e) ],      z = whitened (eps, sig)  (eq. 8 Euclidean),

where ``e`` is an energy-density scale of the data set (the largest |A| or |D|): z has the
units of the square root of an energy density (|z|^2 = d^2 of eq. 8), and so have the energy
coordinates. Two states are the same when their keys lie within ``RELATIVE_TOLERANCE`` times
the RMS norm of the data set's keys. :class:`StateKey` is built from the data set (and used
unchanged for new points compared with it), so an expansion and the search agree on what a
duplicate is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..data.dataset import MaterialDataSet
from .metric import Metric

#: states within this fraction of the RMS key norm of their data set are the same state
RELATIVE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class StateKey:
    """The comparison coordinates of material states (module docstring).

    metric : the metric of eq. (8) (whitening).
    energy_scale : ``e`` of the module docstring, or None for data without A and D.
    """

    metric: Metric
    energy_scale: float | None = None

    def __post_init__(self) -> None:
        if self.energy_scale is not None and not self.energy_scale > 0:
            raise ValueError(f"energy_scale must be positive, got {self.energy_scale}")

    @classmethod
    def of(cls, dataset: MaterialDataSet, metric: Metric) -> "StateKey":
        """The key of a data set: with history data, ``e`` = max(|A|, |D|) of the set."""
        if not dataset.has_history or len(dataset) == 0:
            return cls(metric)
        e = max(float(np.abs(dataset.free_energy).max()), float(np.abs(dataset.dissipation).max()))
        return cls(metric, e if e > 0 else 1.0)

    def __call__(self, strain: npt.ArrayLike, stress: npt.ArrayLike, free_energy: npt.ArrayLike | None = None,
                 dissipation: npt.ArrayLike | None = None) -> np.ndarray:
        """Keys of states, shape (N, 2 ncomp) or, with energies, (N, 2 ncomp + 2)."""
        z = self.metric.whiten(strain, stress)
        if self.energy_scale is None:
            return z
        if free_energy is None or dissipation is None:
            raise ValueError("history-dependent states need their free energy and dissipation")
        s = np.sqrt(self.energy_scale)
        return np.column_stack([z, np.asarray(free_energy, dtype=float) / s, np.asarray(dissipation, dtype=float) / s])

    def of_dataset(self, dataset: MaterialDataSet, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Keys of every point of a data set (or of the ``rows`` given)."""
        if self.energy_scale is None:
            return self(dataset.strain[rows], dataset.stress[rows])
        return self(dataset.strain[rows], dataset.stress[rows], dataset.free_energy[rows], dataset.dissipation[rows])


def same_state_radius(keys: np.ndarray, tolerance: float = RELATIVE_TOLERANCE, block: int = 65536) -> float:
    """The distance within which two keys of this set are the same state: ``tolerance``
    times their RMS norm. ``keys`` may be a table read block by block
    (:class:`~ddfenics.method.projection.RowView`)."""
    n = len(keys)
    if n == 0:
        return 0.0
    sq = np.concatenate([(keys[s:s + block] ** 2).sum(axis=1) for s in range(0, n, block)])
    return tolerance * float(np.sqrt(sq.mean()))


@dataclass
class MaterialStates:
    """The material states y_e of all material points of a rank (paper §2.1), whatever the
    projection: each is a convex combination of data points of its region's data set.

    A nearest-point projection (eq. 14) gives one data point per material point (one column,
    weight 1); the local convex projections give combinations of several.

    neighbours, weights : (M, m) region-local data indices and weights (rows sum to 1, zero
        weights allowed; unused columns repeat a used index with weight 0).
    eps, sig : (M, ncomp) the combined states sum_i w_i (eps_i, sig_i).
    """

    neighbours: np.ndarray
    weights: np.ndarray
    eps: np.ndarray
    sig: np.ndarray

    @property
    def index(self) -> np.ndarray:
        """(M,) the data point of largest weight of every material point."""
        if self.neighbours.shape[1] == 1:
            return self.neighbours[:, 0]
        return np.take_along_axis(self.neighbours, np.argmax(self.weights, axis=1)[:, None], axis=1)[:, 0]

    @property
    def single(self) -> bool:
        """Whether every state is one data point."""
        return self.neighbours.shape[1] == 1

    def rows(self, select: np.ndarray) -> "MaterialStates":
        """The states of the selected material points."""
        return MaterialStates(self.neighbours[select], self.weights[select], self.eps[select], self.sig[select])

    def combine(self, values: np.ndarray, select: np.ndarray | slice = slice(None)) -> np.ndarray:
        """sum_i w_i values[neighbour_i] of the (selected) points, for per-data-point ``values``
        of shape (N, ...) of one region's data set."""
        nb, w = self.neighbours[select], self.weights[select]
        return np.einsum("mk,mk...->m...", w, values[nb])
