"""Expansion of a material data set with lower-scale responses (paper §3, Fig. 3).

The states of each response become new data points with provenance (iteration, cluster,
oracle); a response path keeps its path identity and step order, so history-dependent data
stay organised in paths (§2.2). Points that duplicate existing ones (or each other) within a
tolerance of the whitened phase space (and, for history-dependent data, with the same free
energy and dissipation) are not added twice.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..dataset import MaterialDataSet
from ..metric import Metric
from ..response import ResponsePath


@dataclass
class ExpansionReport:
    """What an expansion did."""

    n_added: int
    n_duplicates: int
    n_responses: int


def expand(dataset: MaterialDataSet, responses: Sequence[ResponsePath], metric: Metric,
           which: str = "all", duplicate_tolerance: float = 1e-9, **provenance: Any
           ) -> tuple[MaterialDataSet, ExpansionReport]:
    """Append the states of ``responses`` to ``dataset`` as one batch.

    Parameters
    ----------
    which : "all" states of each response (paths, history-dependent data) or "last" only
        (the end state of a one-increment state experiment).
    duplicate_tolerance : points within this distance (eq. 8, whitened) of an existing point
        or of an earlier new point are skipped, relative to the data set's RMS norm.
    provenance : recorded with the batch (iteration, source, produced_by, ...).
    """
    if which not in ("all", "last"):
        raise ValueError(f"which must be 'all' or 'last', got {which!r}")
    if not responses:
        return dataset, ExpansionReport(0, 0, 0)
    rows = [slice(None) if which == "all" else slice(-1, None) for _ in responses]
    eps = np.concatenate([r.strain[s] for r, s in zip(responses, rows)])
    sig = np.concatenate([r.stress[s] for r, s in zip(responses, rows)])
    pid = np.concatenate([np.full(r.strain[s].shape[0], k) for k, (r, s) in enumerate(zip(responses, rows))])
    step = np.concatenate([np.arange(r.n_states)[s] for r, s in zip(responses, rows)])
    hist = dataset.has_history
    if hist and any(r.free_energy is None for r in responses):
        raise ValueError("the data set carries free energy and dissipation but a response does not")
    A = np.concatenate([r.free_energy[s] for r, s in zip(responses, rows)]) if hist else None
    D = np.concatenate([r.dissipation[s] for r, s in zip(responses, rows)]) if hist else None
    keep = _new_points(_key(dataset.strain, dataset.stress, dataset.free_energy, dataset.dissipation, metric),
                       _key(eps, sig, A, D, metric), duplicate_tolerance)
    n_dup = int((~keep).sum())
    if not keep.any():
        return dataset, ExpansionReport(0, n_dup, len(responses))
    new = dataset.appended(eps[keep], sig[keep], None if A is None else A[keep], None if D is None else D[keep],
                           pid[keep], step[keep], **provenance)
    return new, ExpansionReport(int(keep.sum()), n_dup, len(responses))


def _key(eps, sig, A, D, metric: Metric) -> np.ndarray:
    """The coordinates in which two points are the same: whitened (eps, sig), and for
    history-dependent data also A and D (the same strain and stress reached with another
    dissipation is another material state)."""
    z = metric.whiten(eps, sig)
    if A is None:
        return z
    return np.column_stack([z, np.sqrt(np.abs(A)), np.sqrt(np.abs(D))])


def _new_points(existing: np.ndarray, candidates: np.ndarray, tol: float) -> np.ndarray:
    scale = float(np.sqrt((existing**2).sum(axis=1).mean())) if len(existing) else 1.0
    radius = tol * max(scale, 1e-300)
    keep = np.ones(len(candidates), dtype=bool)
    if len(existing):
        d, _ = cKDTree(existing).query(candidates)
        keep &= d > radius
    # duplicates among the new points: keep the first of each group
    for i, j in sorted(cKDTree(candidates).query_pairs(radius)):
        if keep[i]:
            keep[j] = False
    return keep
