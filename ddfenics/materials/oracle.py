"""Constitutive oracles: any material-point model as an :class:`~ddfenics.oracle.Oracle`.

A lower-scale "experiment" with exact thermodynamics (paper §2.2, eq. 15-17) for validating the
history-dependent data-driven machinery without DEM: every loading path is run from the same
reference state (virgin material under ``initial_stress``, e.g. the isotropically consolidated
state of the §4.2 triaxial test), as a unit cell would be, by
:func:`ddfenics.materials.driver.drive`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from ..data.loading_path import LoadingPath
from ..data.response import ResponsePath
from ..oracle import run_each
from .driver import MaterialModel, drive
from .drucker_prager import DruckerPrager


class ModelOracle:
    """Drive any material-point model along loading paths: an :class:`~ddfenics.oracle.Oracle`
    for a model of the driver's protocol (:class:`~ddfenics.materials.driver.MaterialModel`,
    e.g. :class:`~ddfenics.materials.j2.J2Plasticity` or a model of one's own).

    Parameters
    ----------
    model : the material; its ``parameters`` (a dict of JSON values), if it has them, are
        recorded with every response and by the sampling loop (a resume with another model
        is refused).
    initial_stress : full 3D Mandel stress of the reference state (e.g.
        ``isotropic_stress(100.0)``); ``None``: stress free. It must be elastic.
    substeps : sub-increments per path increment; further options of
        :func:`~ddfenics.materials.driver.drive` are passed through ``drive_options``.
    strain_origin : "reference" (default): strains are measured from the reference state, as a
        unit cell measures them from its consolidated state (row 0 of every response is zero
        strain at ``initial_stress``); "stress_free": from the unstressed material.
    name : the oracle's name (default: the model's class name in snake case).
    """

    def __init__(self, model: MaterialModel, initial_stress: npt.ArrayLike | None = None, substeps: int = 1,
                 strain_origin: str = "reference", *, name: str | None = None, **drive_options: float) -> None:
        missing = [a for a in ("initial_state", "update") if not callable(getattr(model, a, None))]
        if missing:
            raise TypeError(f"model must follow ddfenics.materials.driver.MaterialModel; a "
                            f"{type(model).__name__} has no {', '.join(missing)}")
        if strain_origin not in ("reference", "stress_free"):
            raise ValueError(f"strain_origin must be 'reference' or 'stress_free', got {strain_origin!r}")
        self.strain_origin = strain_origin
        self.model = model
        self.initial_stress = None if initial_stress is None else np.array(initial_stress, float)
        if self.initial_stress is not None:
            if self.initial_stress.shape != (6,):
                raise ValueError("initial_stress must be the full 3D Mandel stress (6 components), "
                                 f"got shape {self.initial_stress.shape}")
            self.model.initial_state(1, self.initial_stress)    # rejects non-elastic states
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        self.substeps = int(substeps)
        self.drive_options = drive_options
        self.name = _snake(type(model).__name__) if name is None else str(name)
        self.parameters = {**dict(getattr(model, "parameters", {}) or {}), "substeps": self.substeps,
                           "initial_stress": None if self.initial_stress is None
                           else self.initial_stress.tolist(), "strain_origin": strain_origin, **drive_options}

    def run(self, path: LoadingPath) -> ResponsePath:
        response = drive(self.model, path, self.initial_stress, self.substeps, **self.drive_options)
        if self.strain_origin == "reference":
            response.strain = response.strain - response.strain[0]
        response.metadata = {**path.metadata, "model": self.name, "parameters": self.parameters}
        return response

    def run_many(self, paths: Sequence[LoadingPath]) -> list[ResponsePath | Exception]:
        return run_each(self, paths)


class DruckerPragerOracle(ModelOracle):
    """A :class:`ModelOracle` of a :class:`DruckerPrager` material point (default parameters:
    sand-like, kPa), named "drucker_prager"; the other parameters as :class:`ModelOracle`'s."""

    def __init__(self, model: DruckerPrager | None = None, initial_stress: npt.ArrayLike | None = None,
                 substeps: int = 1, strain_origin: str = "reference", **drive_options: float) -> None:
        super().__init__(DruckerPrager() if model is None else model, initial_stress, substeps, strain_origin,
                         name="drucker_prager", **drive_options)


def _snake(name: str) -> str:
    """``J2Plasticity`` -> ``j2_plasticity``."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).lower()
