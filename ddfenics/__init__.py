"""ddfenics: model-free data-driven computational mechanics on FEniCSx.

Kirchdoerfer-Ortiz distance minimisation (paper §2.1), energy-based history (§2.2) and
adaptive goal-oriented data sampling (§3). Modules that need dolfinx are imported lazily, so
that data sets, loading paths and oracles work without it.
"""

from __future__ import annotations

import importlib
from typing import Any

from . import import_order as _import_order
from . import mpi_setup as _mpi_setup

_mpi_setup.confine_transports()  # before MPI initialises: no TCP listener (docs/reliability.md)
_import_order.h5py_before_petsc()  # h5py binds to its own HDF5, not PETSc's (ddfenics.import_order)
try:  # the dolfinx wheel needs MPI loaded before dolfinx/petsc4py: make `import ddfenics` enough
    import dolfinx_solver
except ImportError:  # data sets, paths and oracles work without dolfinx
    pass
else:
    _mpi_setup.unlink_private_segments(dolfinx_solver.mpi_module().COMM_WORLD.Get_size())

__version__ = "0.1.0"

#: Public names of ``import ddfenics as dd``, by module; each module loads on first use.
_LAZY = {
    "MaterialDataSet": "dataset", "load_dataset": "dataset", "load_datasets": "dataset",
    "save_datasets": "dataset", "append_batch": "dataset", "list_datasets": "dataset",
    "LoadingPath": "loading_path", "ResponsePath": "response", "FormatError": "errors",
    "Metric": "metric", "isotropic_stiffness": "metric", "metric_from_data": "metric",
    "transversely_isotropic_stiffness": "metric",
    "Dirichlet": "bcs", "Platen": "bcs", "Traction": "bcs", "Pressure": "bcs", "BodyForce": "bcs", "ramp": "bcs",
    "tag_facets": "tagging", "tag_cells": "tagging", "tagged_area": "fem_utils", "TriaxialTest": "triaxial",
    "Region": "projection", "LocalConvex": "convex", "Admissibility": "admissible",
    "history_interpolation": "convex", "ConstitutiveFE": "materials.fe", "strain_path_data": "materials.ideal_data",
    "history_data": "lab_data", "ModelOracle": "materials.oracle", "MaterialModel": "materials.driver",
    "DDProblem": "problem", "DDSolver": "solver", "StepInfo": "solver", "ConvergenceWarning": "solver",
    "LinearElasticFE": "reference", "relative_l2_displacement_error": "reference",
    "relative_l2_point_error": "reference", "relative_l2_element_error": "reference",
    "abort_on_error": "abort", "aborting": "abort",
    "ResultsWriter": "results_writer", "ParaViewWriter": "results_writer", "DDResults": "results",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value   # later look-ups skip this function
        return value
    raise AttributeError(f"module 'ddfenics' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
