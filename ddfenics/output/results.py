"""Read access to the results of DD simulations (h5py and numpy only: no dolfinx).

A results file (written by :class:`ddfenics.output.results_writer.ResultsWriter`, layout in
docs/formats.md) holds, per load step, the mechanical states (eps, sig), the material
states (eps*, sig*) and their data indices, the local distance of every material point, the
element distances, the displacement at the nodes and the step summary, in a
partition-independent order. These are the "mechanical paths" the sampling layer analyses
(§3, §4.2.4); :class:`DDResults` reads them, so that a loop that only reads files needs no
FEniCSx.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from ..errors import FormatError
from ..method.metric import Metric

FORMAT = "ddfenics-results"
FORMAT_VERSION = 1
#: the per-point fields of the mechanical and material solutions, (steps, M, ncomp) each
POINT_FIELDS = ("eps", "sig", "eps_star", "sig_star")


class DDResults:
    """Read access to a results file written by :class:`~ddfenics.output.results_writer.ResultsWriter`
    (arrays in global order).

    Attributes: ``t, iterations, converged, global_distance, reactions, platens`` (per step);
    ``weight, region, cell, x`` (per material point; ``region`` indexes ``region_names``);
    ``cell_volume, cell_region``; ``region_names``; ``metrics`` (the metric C of each region, in
    the order of ``region_names``; :meth:`metric` by name); ``complete, ncomp, nq, metadata``;
    ``initial_eps, initial_sig`` (or None); and the
    fields via :meth:`field` (``eps, sig, eps_star, sig_star, index, distance,
    cell_distance, u``, and for history-dependent problems ``free_energy, dissipation`` of
    the material states), shape (steps, ...).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        try:
            f = h5py.File(self.path, "r")
        except OSError as exc:
            raise FormatError(self.path, f"cannot open results file ({exc})") from exc
        with f:
            if f.attrs.get("format") != FORMAT or f.attrs.get("format_version") != FORMAT_VERSION:
                raise FormatError(self.path, f"not a {FORMAT} v{FORMAT_VERSION} file")
            self.complete = bool(f.attrs["complete"])
            self.ncomp = int(f.attrs["ncomp"])
            self.nq = int(f.attrs["nq"])
            self.region_names = json.loads(f.attrs["regions"])
            self.metadata = json.loads(f.attrs["metadata"])
            for name in ("t", "iterations", "converged", "global_distance", "reactions", "platens"):
                setattr(self, name, f["steps"][name][()])
            self.weight = f["points/weight"][()]
            self.region = f["points/region"][()]
            self.cell = f["points/cell"][()]
            self.x = f["points/x"][()]
            self.cell_volume = f["cells/volume"][()]
            self.cell_region = f["cells/region"][()]
            self.node_x = f["nodes/x"][()]
            self.metrics = f["regions/metric"][()]
            #: history-dependent problems: the initial material state of every point (or None)
            self.initial_eps = f["initial/eps"][()] if "initial" in f else None
            self.initial_sig = f["initial/sig"][()] if "initial" in f else None

    def metric(self, region: str) -> Metric:
        """The metric C of eq. (8) that the DD run used in ``region`` (by name)."""
        if region not in self.region_names:
            raise KeyError(f"{self.path}: no region {region!r}; the results have {self.region_names}")
        return Metric(self.metrics[self.region_names.index(region)])

    @property
    def n_steps(self) -> int:
        return len(self.t)

    @property
    def n_cells(self) -> int:
        return len(self.cell_volume)

    def cell_average(self, values: np.ndarray) -> np.ndarray:
        """Volume-weighted element averages of point values (..., M, k) -> (..., cells, k)."""
        v = values.reshape(values.shape[:-2] + (self.n_cells, self.nq, values.shape[-1]))
        w = self.weight.reshape(self.n_cells, self.nq)
        return np.einsum("...cqk,cq->...ck", v, w) / self.cell_volume[:, None]

    def cell_field(self, name: str, steps: slice | int | np.ndarray = slice(None)) -> np.ndarray:
        """The stored point field ``name`` averaged per element (:meth:`cell_average` of
        :meth:`field`): (steps, cells, ...), or (cells, ...) for a single step."""
        v = self.field(name, steps)
        one = not isinstance(steps, slice) and np.ndim(steps) == 0
        if one:
            v = v[None]
        trailing = v.shape[2:]
        out = self.cell_average(v.reshape(v.shape[:2] + (-1,)))
        out = out.reshape(out.shape[:2] + trailing)
        return out[0] if one else out

    def field(self, name: str, steps: slice | int | np.ndarray = slice(None)) -> np.ndarray:
        """A stored field for the selected steps."""
        with h5py.File(self.path, "r") as f:
            if name not in f["fields"]:
                raise KeyError(f"no field {name!r}; available: {sorted(f['fields'].keys())}")
            return f["fields"][name][steps]
