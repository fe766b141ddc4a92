"""Writers of DD simulation results: the HDF5 time series of all material points, and ParaView files.

:class:`ResultsWriter` stores what :class:`ddfenics.output.results.DDResults` reads (the format and
its field names are defined there, the layout in docs/formats.md), in a
partition-independent order (serial and MPI runs write the same file).
:class:`ParaViewWriter` writes XDMF for ParaView: displacement, per-cell distance, cell
averages of stress and strain, and the regions.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from ..fem.fem_utils import gather_rows  # noqa: I001  (dolfinx_solver first)
import h5py
import numpy as np
from dolfinx import fem, io

from ..data.notation import to_tensor
from .results import FORMAT, FORMAT_VERSION, POINT_FIELDS

if TYPE_CHECKING:
    from ..solve.problem import DDProblem
    from ..solve.solver import DDSolver, StepInfo


class _NodalDisplacement:
    """P1 interpolation of the displacement, gathered at the mesh nodes in input order."""

    def __init__(self, problem: "DDProblem") -> None:
        msh = problem.mesh
        self.u = problem.constraint.u
        self.V1 = fem.functionspace(msh, ("Lagrange", 1, (msh.geometry.dim,)))
        self.u1 = fem.Function(self.V1, name="displacement")
        n_own = self.V1.dofmap.index_map.size_local
        node_of_dof = np.empty(n_own + self.V1.dofmap.index_map.num_ghosts, dtype=np.int64)
        node_of_dof[self.V1.dofmap.list.reshape(-1)] = msh.geometry.dofmaps[0].reshape(-1)
        self.n_own = n_own
        self.gdim = msh.geometry.dim
        gidx = np.asarray(msh.geometry.input_global_indices, dtype=np.int64)[node_of_dof[:n_own]]
        self.comm = msh.comm
        all_idx = gather_rows(self.comm, gidx, None)
        self.order = None if all_idx is None else np.argsort(all_idx)
        self.coordinates = self.gather(msh.geometry.x[node_of_dof[:n_own], : self.gdim])

    def gather(self, values: np.ndarray) -> np.ndarray | None:
        return gather_rows(self.comm, values, self.order)

    def values(self) -> np.ndarray | None:
        self.u1.interpolate(self.u)
        return self.gather(self.u1.x.array.reshape(-1, self.gdim)[: self.n_own])


class ResultsWriter:
    """Append-per-step HDF5 writer of a DD simulation (rank 0 writes, all ranks call).

    Each step is flushed when written, so a crash loses at most the step being written.
    """

    def __init__(self, path: str | os.PathLike, problem: "DDProblem", metadata: dict | None = None) -> None:
        self.path = Path(path)
        self.problem = problem
        pts = problem.points
        self.comm = pts.comm
        self._nodes = _NodalDisplacement(problem)
        info = {
            "point_global_index": pts.gather_points(pts.global_index),
            "point_cell": pts.gather_points(np.repeat(pts.global_cell, pts.nq)),
            "point_region": pts.gather_points(pts.region),
            "point_weight": pts.gather_points(pts.weights),
            "point_x": pts.gather_points(pts.coordinates),
            "cell_volume": pts.gather_cells(pts.cell_volume),
            "cell_region": pts.gather_cells(pts.cell_region),
        }
        initial = None
        if problem.history is not None:  # the initial material states: where every path starts
            current = problem.projection.current
            initial = pts.gather_points(current.eps), pts.gather_points(current.sig)
        self._f: h5py.File | None = None
        if self.comm.rank == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            f = h5py.File(self.path, "w")
            f.attrs.update(format=FORMAT, format_version=FORMAT_VERSION, gdim=problem.mesh.geometry.dim,
                           ncomp=pts.ncomp, nq=pts.nq, quadrature_degree=pts.degree,
                           regions=json.dumps([r.name for r in problem.regions]),
                           dirichlet=len(problem.constraint.dirichlet_specs),
                           metadata=json.dumps(metadata or {}), complete=False)
            g = f.create_group("points")
            g["global_index"], g["cell"] = info["point_global_index"], info["point_cell"]
            g["region"], g["weight"], g["x"] = info["point_region"], info["point_weight"], info["point_x"]
            f.create_dataset("regions/metric", data=np.array([r.metric.C for r in problem.regions]))
            if initial is not None:
                f.create_dataset("initial/eps", data=initial[0])
                f.create_dataset("initial/sig", data=initial[1])
            c = f.create_group("cells")
            c["volume"], c["region"] = info["cell_volume"], info["cell_region"]
            f.create_group("nodes")["x"] = self._nodes.coordinates
            M, nc, n_cells = len(info["point_weight"]), pts.ncomp, len(info["cell_volume"])
            n_nodes, gd = self._nodes.coordinates.shape
            fs = f.create_group("fields")
            for name in POINT_FIELDS:
                fs.create_dataset(name, (0, M, nc), maxshape=(None, M, nc), chunks=(1, M, nc), dtype=np.float64)
            fs.create_dataset("index", (0, M), maxshape=(None, M), chunks=(1, M), dtype=np.int64)
            if problem.history is not None:
                for name in ("free_energy", "dissipation"):
                    fs.create_dataset(name, (0, M), maxshape=(None, M), chunks=(1, M), dtype=np.float64)
            fs.create_dataset("distance", (0, M), maxshape=(None, M), chunks=(1, M), dtype=np.float64)
            fs.create_dataset("cell_distance", (0, n_cells), maxshape=(None, n_cells), chunks=(1, n_cells),
                              dtype=np.float64)
            fs.create_dataset("u", (0, n_nodes, gd), maxshape=(None, n_nodes, gd), chunks=(1, n_nodes, gd),
                              dtype=np.float64)
            st = f.create_group("steps")
            nbc = len(problem.constraint.dirichlet_specs)
            for name, dt in (("t", np.float64), ("iterations", np.int64), ("converged", bool),
                             ("global_distance", np.float64)):
                st.create_dataset(name, (0,), maxshape=(None,), dtype=dt)
            st.create_dataset("reactions", (0, nbc), maxshape=(None, nbc), dtype=np.float64)
            npl = len(problem.constraint.boundary.platens)
            st.create_dataset("platens", (0, npl), maxshape=(None, npl), dtype=np.float64)
            f.flush()
            self._f = f

    def write(self, solver: "DDSolver", info: "StepInfo") -> None:
        pts = self.problem.points
        data = {name: pts.gather_points(getattr(solver, name)) for name in POINT_FIELDS}
        data["index"] = pts.gather_points(solver.index)
        if self.problem.history is not None:
            A, D = self.problem.projection.energies(solver.state)
            data["free_energy"], data["dissipation"] = pts.gather_points(A), pts.gather_points(D)
        data["distance"] = pts.gather_points(solver.distance)
        data["cell_distance"] = pts.gather_cells(pts.cell_rms(solver.distance))
        data["u"] = self._nodes.values()
        if self._f is None:
            return
        f = self._f
        k = f["steps/t"].shape[0]
        for name, v in data.items():
            ds = f["fields"][name]
            ds.resize(k + 1, axis=0)
            ds[k] = v
        for name, v in (("t", info.t), ("iterations", info.iterations), ("converged", info.converged),
                        ("global_distance", info.global_distance), ("reactions", info.reactions),
                        ("platens", info.platens)):
            ds = f["steps"][name]
            ds.resize(k + 1, axis=0)
            ds[k] = v
        f.flush()

    def close(self, complete: bool = True) -> None:
        """Close the file; ``complete`` marks a simulation that ran all its steps."""
        if self._f is not None:
            self._f.attrs["complete"] = bool(complete)
            self._f.close()
            self._f = None

    def __enter__(self) -> "ResultsWriter":
        return self

    def __exit__(self, exc_type, *args) -> None:
        self.close(complete=exc_type is None)


class ParaViewWriter:
    """XDMF output for ParaView: displacement (P1), cell distance, cell-averaged stress and
    strain tensors (mechanical solution), and the region of each cell."""

    def __init__(self, path: str | os.PathLike, problem: "DDProblem") -> None:
        msh = problem.mesh
        self.problem = problem
        self.path = Path(path)
        if msh.comm.rank == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        msh.comm.barrier()
        self._file = io.XDMFFile(msh.comm, str(self.path), "w")
        self._file.write_mesh(msh)
        gdim = msh.geometry.dim
        self._V1 = fem.functionspace(msh, ("Lagrange", 1, (gdim,)))
        self._u1 = fem.Function(self._V1, name="displacement")
        D0 = fem.functionspace(msh, ("DG", 0))
        T0 = fem.functionspace(msh, ("DG", 0, (gdim, gdim)))
        self._dist = fem.Function(D0, name="local_distance")
        self._stress = fem.Function(T0, name="stress")
        self._strain = fem.Function(T0, name="strain")
        region = fem.Function(D0, name="region")
        self._n = problem.points.n_cells
        self._cdofs = D0.dofmap.list[: self._n, 0]
        self._tdofs = T0.dofmap.list[: self._n, 0]
        region.x.array[self._cdofs] = problem.points.cell_region
        region.x.scatter_forward()
        self._file.write_function(region, 0.0)

    def write(self, solver: "DDSolver", info: "StepInfo") -> None:
        pts = self.problem.points
        self._u1.interpolate(self.problem.constraint.u)
        self._dist.x.array[self._cdofs] = pts.cell_rms(solver.distance)
        g = pts.gdim
        for fn, vals in ((self._stress, solver.sig), (self._strain, solver.eps)):
            arr = fn.x.array.reshape(-1, g * g)
            arr[self._tdofs] = to_tensor(pts.cell_average(vals)).reshape(self._n, g * g)
        for fn in (self._dist, self._stress, self._strain):
            fn.x.scatter_forward()
        for fn in (self._u1, self._dist, self._stress, self._strain):
            self._file.write_function(fn, info.t)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "ParaViewWriter":
        return self

    def __exit__(self, *args) -> None:
        self.close()
