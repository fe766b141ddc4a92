"""The mixed-control target rule of a loading path (docs/formats.md, "Loading path").

The one definition, imported by the host (:mod:`ddfenics.data.loading_path`, the linear elastic
and Drucker-Prager drivers) and by the unit cells inside YADE (:mod:`.loading`, :mod:`.pathio`);
numpy only, Python 3.11.

A path of n increments over ncomp components has, per increment k and component i, a
control ``stress_controlled[k, i]`` and an increment ``increments[k, i]``. A *control
segment* of component i is a maximal run of increments with the same control; ``s(k, i)`` is
the increment at which the segment of increment k began. The target at the end of increment
k is cumulative within the segment:

    target[k, i] = x[s(k, i), i] + sum_{j = s(k, i)}^{k} increments[j, i],

with ``x`` the stress (stress-controlled) or the strain (strain-controlled) *achieved* at row
``s(k, i)`` of the response (row 0 the start state, row k + 1 the end of increment k). The
error of one increment therefore never carries into the next one of the same segment.
"""

import numpy as np


def segment_starts(stress_controlled) -> np.ndarray:
    """(n, ncomp) int: for each increment and component, the increment its control segment began at."""
    mask = np.asarray(stress_controlled, dtype=bool)
    n, m = mask.shape
    starts = np.zeros((n, m), dtype=np.int64)
    for k in range(1, n):
        changed = mask[k] != mask[k - 1]
        starts[k] = np.where(changed, k, starts[k - 1])
    return starts


def segment_sums(increments, starts) -> np.ndarray:
    """(n, ncomp): the increments summed from the start of each segment to increment k (inclusive)."""
    inc = np.asarray(increments, dtype=np.float64)
    sums = np.zeros_like(inc)
    cum = np.zeros(inc.shape[1])
    for k in range(inc.shape[0]):
        cum = np.where(starts[k] == k, 0.0, cum) + inc[k]
        sums[k] = cum
    return sums


class SegmentTargets:
    """The targets of a path, increment by increment, from the rows achieved so far.

    ``target(k, strain_rows, stress_rows)`` needs rows 0..k (any sequence of ncomp-vectors:
    arrays or lists of lists, in the units of the increments).
    """

    def __init__(self, increments, stress_controlled) -> None:
        self.stress_controlled = np.asarray(stress_controlled, dtype=bool)
        self.starts = segment_starts(self.stress_controlled)
        self.sums = segment_sums(increments, self.starts)

    def target(self, k: int, strain_rows, stress_rows) -> np.ndarray:
        """Eq. above: the controlled quantity of every component at the end of increment k."""
        s = self.starts[k]
        cols = np.arange(s.size)
        base = np.where(self.stress_controlled[k], np.asarray(stress_rows[: k + 1])[s, cols],
                        np.asarray(strain_rows[: k + 1])[s, cols])
        return base + self.sums[k]

    def new_segment(self, k: int) -> np.ndarray:
        """(ncomp,) bool: the components whose control segment begins at increment k."""
        return self.starts[k] == k
