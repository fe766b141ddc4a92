"""Coverage analysis of a converged DD simulation (paper §3, §4.1, §4.2.4).

High local distances d_e between the mechanical states and their nearest material states
mark the elements the data set covers poorly. As in the paper, the analysis runs per finite
element (the RMS of d_e over the element's Gauss points) rather than per Gauss point.

- State mode (history-independent data, §4.1): every (element, stored step) pair is a
  sample with its element distance; the poorly covered ones lie above a threshold, by default
  the median of the current simulation.
- Path mode (history-dependent data, §3, §4.2.4): every element is a sample with its path
  distance sum_k w_e d_{e,k} over the stored steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..output.results import DDResults

MODES = ("state", "path")
VOLUME_WEIGHTS = ("relative", "absolute")


@dataclass
class Coverage:
    """Element distances of one DD simulation and the poorly covered samples.

    Attributes
    ----------
    mode : "state" or "path".
    distance : (n_samples,) distance of every sample (element distance, or path distance).
    cell, step : (n_samples,) element and step of every sample (step = -1 in path mode).
    region : (n_samples,) region of every sample.
    threshold : the distance above which a sample is poorly covered.
    poorly_covered : (n_samples,) bool.
    """

    mode: str
    distance: np.ndarray
    cell: np.ndarray
    step: np.ndarray
    region: np.ndarray
    threshold: float
    poorly_covered: np.ndarray

    @property
    def n_poorly_covered(self) -> int:
        return int(self.poorly_covered.sum())

    @property
    def median(self) -> float:
        return float(np.median(self.distance))

    @classmethod
    def analyse(cls, results: DDResults, mode: str = "state", threshold: float | str = "median",
                steps: slice | np.ndarray = slice(None), volume_weight: str = "relative") -> "Coverage":
        """Coverage of a results file.

        Parameters
        ----------
        mode : "state" (every element at every stored step) or "path" (every element's path).
        threshold : "median" (default, §4.1), a quantile given as "q0.75", or a number.
        steps : the stored steps to analyse.
        volume_weight : path mode only: w_e in sum_k w_e d_{e,k} is the element volume
            ("absolute", as written in the paper) or the volume relative to the mean element
            volume ("relative", default: keeps the path distance in the units of d_e, so that
            DBSCAN radii derived from it are commensurate with the path metric of eq. 25).
        """
        if mode not in MODES:
            raise ValueError(f"unknown coverage mode {mode!r}; choose one of {MODES}")
        d = results.field("cell_distance", steps)  # (S, C)
        n_steps, n_cells = d.shape
        if mode == "state":
            dist = d.reshape(-1)
            cell = np.tile(np.arange(n_cells), n_steps)
            step = np.repeat(np.arange(n_steps), n_cells)
        else:
            check_volume_weight(volume_weight)
            w = results.cell_volume / (results.cell_volume.mean() if volume_weight == "relative" else 1.0)
            dist = (w[None, :] * d).sum(axis=0)
            cell = np.arange(n_cells)
            step = np.full(n_cells, -1)
        thr = _threshold(dist, threshold)
        return cls(mode, dist, cell, step, results.cell_region[cell], thr, dist > thr)


def check_volume_weight(volume_weight: str) -> None:
    """Raise ValueError unless ``volume_weight`` is one of :data:`VOLUME_WEIGHTS`."""
    if volume_weight not in VOLUME_WEIGHTS:
        raise ValueError(f"volume_weight must be 'relative' or 'absolute', got {volume_weight!r}")


def parse_threshold(threshold: float | str) -> tuple[str, float]:
    """The threshold rule as ("median", 0.5), ("quantile", q) or ("value", v); raises
    ValueError for anything else, so that options can be checked before any data exist."""
    if isinstance(threshold, str):
        if threshold == "median":
            return "median", 0.5
        if threshold.startswith("q"):
            try:
                q = float(threshold[1:])
            except ValueError:
                q = float("nan")
            if not 0.0 <= q <= 1.0:
                raise ValueError(f"threshold quantile must lie in [0, 1], got {threshold!r}")
            return "quantile", q
        raise ValueError(f"threshold must be 'median', 'q<quantile>' or a number, got {threshold!r}")
    try:
        thr = float(threshold)
    except (TypeError, ValueError):
        thr = float("nan")
    if not np.isfinite(thr) or thr < 0 or isinstance(threshold, bool):
        raise ValueError(f"threshold must be a non-negative number, got {threshold!r}")
    return "value", thr


def _threshold(dist: np.ndarray, threshold: float | str) -> float:
    kind, value = parse_threshold(threshold)
    if kind == "median":
        return float(np.median(dist))
    if kind == "quantile":
        return float(np.quantile(dist, value))
    return value
