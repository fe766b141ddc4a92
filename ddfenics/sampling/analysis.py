"""``analysis.npz``: what the coverage analysis and the clustering of one iteration found.

The one definition of the file's keys (docs/formats.md, "Iteration analysis"): the
coverage arrays, one entry per analysed sample (an element in a step, or an element path),

- ``coverage_distance`` (n,) float: its local or path distance (§3, eq. 25);
- ``coverage_cell`` (n,) int: its element (global numbering);
- ``coverage_step`` (n,) int: its stored DD step (-1 in path mode: a path spans all steps);
- ``coverage_region`` (n,) int: its region (index into the results' region names);
- ``poorly_covered`` (n,) bool: above the threshold;

and, per sampled region ``<name>`` (a region with no poorly covered sample has none),

- ``<name>_samples`` (s,) int: the poorly covered samples of the region (indices into the
  coverage arrays), in the order the clustering saw them;
- ``<name>_labels`` (s,) int: their DBSCAN cluster (-1: noise);
- ``<name>_representatives`` (r,) int: the samples sent to the oracle (coverage indices);
- ``<name>_radius``, ``<name>_min_samples`` (): the DBSCAN parameters used (§4.2.4).

:class:`Analysis` writes and reads the file; nothing else names its keys.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FormatError

FILENAME = "analysis.npz"
#: the coverage arrays: attribute of :class:`Analysis` -> key in the file
COVERAGE_KEYS = {"distance": "coverage_distance", "cell": "coverage_cell", "step": "coverage_step",
                 "region": "coverage_region", "poorly_covered": "poorly_covered"}
#: the per-region arrays: attribute of :class:`RegionAnalysis` -> key suffix (``<name>_<suffix>``)
REGION_KEYS = {"samples": "samples", "labels": "labels", "representatives": "representatives",
               "radius": "radius", "min_samples": "min_samples"}


@dataclass(frozen=True)
class RegionAnalysis:
    """The clustering of one region's poorly covered samples (indices into the coverage arrays)."""

    samples: np.ndarray
    labels: np.ndarray
    representatives: np.ndarray
    radius: float
    min_samples: int

    @property
    def n_clusters(self) -> int:
        return int(self.labels.max(initial=-1)) + 1


@dataclass(frozen=True)
class Analysis:
    """The content of ``analysis.npz`` (see the module docstring for the meaning of each
    array); ``by_region``: the clustering of every sampled region, by name."""

    distance: np.ndarray
    cell: np.ndarray
    step: np.ndarray
    region: np.ndarray
    poorly_covered: np.ndarray
    by_region: Mapping[str, RegionAnalysis] = field(default_factory=dict)

    def save(self, path: str | os.PathLike) -> None:
        arrays = {key: getattr(self, attr) for attr, key in COVERAGE_KEYS.items()}
        for name, ra in self.by_region.items():
            arrays |= {f"{name}_{suffix}": np.asarray(getattr(ra, attr)) for attr, suffix in REGION_KEYS.items()}
        np.savez(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Analysis":
        path = Path(path)
        try:
            with np.load(path) as f:
                arrays = {key: f[key] for key in f.files}
        except (OSError, ValueError) as exc:
            raise FormatError(path, f"cannot read the iteration analysis ({exc})") from exc
        missing = [key for key in COVERAGE_KEYS.values() if key not in arrays]
        if missing:
            raise FormatError(path, f"not an iteration analysis: missing {missing}")
        suffix = "_" + REGION_KEYS["labels"]   # the one suffix that ends no other key
        names = [key[: -len(suffix)] for key in arrays if key.endswith(suffix)]
        by_region = {}
        for name in names:
            keys = {attr: f"{name}_{s}" for attr, s in REGION_KEYS.items()}
            absent = [k for k in keys.values() if k not in arrays]
            if absent:
                raise FormatError(path, f"region {name!r}: missing {absent}")
            by_region[name] = RegionAnalysis(samples=arrays[keys["samples"]], labels=arrays[keys["labels"]],
                                           representatives=arrays[keys["representatives"]],
                                           radius=float(arrays[keys["radius"]]),
                                           min_samples=int(arrays[keys["min_samples"]]))
        return cls(**{attr: arrays[key] for attr, key in COVERAGE_KEYS.items()}, by_region=by_region)
