"""Expansion of a material data set with lower-scale responses (paper §3, Fig. 3).

The states of each response become new data points with provenance (iteration, cluster,
oracle); a response path keeps its path identity and step order, so history-dependent data
stay organised in paths (§2.2). What a duplicate is comes from :mod:`ddfenics.method.states` (the
one definition the search uses too):

- ``which="last"`` (state experiments): an end state equal to an existing point, or to an
  earlier new one, is not added twice.
- ``which="all"`` (paths): a path is added whole or not at all. Its start is usually the
  consolidated state, already a data point, but it must stay: the admissible search lets a
  point at a state follow only the paths that pass through it (:mod:`ddfenics.method.admissible`).
  A path every state of which is already in the data (the same experiment run again) is
  skipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..data.dataset import MaterialDataSet
from ..data.response import ResponsePath
from ..method.metric import Metric
from ..method.states import RELATIVE_TOLERANCE, StateKey, same_state_radius


@dataclass
class ExpansionReport:
    """What an expansion did."""

    n_added: int
    #: points not added: duplicate end states ("last") or the states of skipped paths ("all")
    n_duplicates: int
    n_responses: int


def expand(dataset: MaterialDataSet, responses: Sequence[ResponsePath], metric: Metric,
           which: str = "all", duplicate_tolerance: float = RELATIVE_TOLERANCE, **provenance: Any
           ) -> tuple[MaterialDataSet, ExpansionReport]:
    """Append the states of ``responses`` to ``dataset`` as one batch.

    Parameters
    ----------
    which : "all" states of each response (paths, history-dependent data) or "last" only
        (the end state of a one-increment state experiment).
    duplicate_tolerance : states whose keys (:class:`~ddfenics.method.states.StateKey` of ``dataset``)
        lie within this fraction of the data set's RMS key norm are the same state.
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
    key = StateKey.of(dataset, metric)
    existing = key.of_dataset(dataset)
    candidates = key(eps, sig, A, D) if hist else key(eps, sig)
    radius = same_state_radius(existing if len(existing) else candidates, duplicate_tolerance)
    if which == "last":
        keep = _new_points(existing, candidates, radius)
    else:
        keep = _new_paths(existing, candidates, pid, radius)
    n_dup = int((~keep).sum())
    if not keep.any():
        return dataset, ExpansionReport(0, n_dup, len(responses))
    new = dataset.appended(eps[keep], sig[keep], None if A is None else A[keep], None if D is None else D[keep],
                           pid[keep], step[keep], **provenance)
    return new, ExpansionReport(int(keep.sum()), n_dup, len(responses))


def _new_points(existing: np.ndarray, candidates: np.ndarray, radius: float) -> np.ndarray:
    """Candidates farther than ``radius`` from every existing key and every earlier candidate."""
    keep = np.ones(len(candidates), dtype=bool)
    if len(existing):
        d, _ = cKDTree(existing).query(candidates)
        keep &= d > radius
    for i, j in sorted(cKDTree(candidates).query_pairs(radius)):
        if keep[i]:
            keep[j] = False
    return keep


def _new_paths(existing: np.ndarray, candidates: np.ndarray, path: np.ndarray, radius: float) -> np.ndarray:
    """Whole paths: False for every state of a path all of whose states exist already (in the
    data set or in an earlier added path of this batch), True for every state of the others."""
    known = cKDTree(existing).query(candidates)[0] <= radius if len(existing) else np.zeros(len(candidates), bool)
    near = cKDTree(candidates).query_ball_point(candidates, radius)
    keep = np.zeros(len(candidates), dtype=bool)
    for p in np.unique(path):
        rows = np.flatnonzero(path == p)
        if not all(known[i] or keep[near[i]].any() for i in rows):
            keep[rows] = True
    return keep
