"""Response of a lower-scale model along a loading path (unit-cell result file).

One :class:`ResponsePath` holds the state after each increment of a
:class:`~ddfenics.data.loading_path.LoadingPath`, row 0 being the start state: Mandel strain and
stress, free energy A and dissipation D per unit volume (paper eq. 22-23), and optional
diagnostics (frictional dissipation eq. 24, numerical damping, kinetic energy, external work,
inertial number). It is written by the YADE unit cells and by the constitutive oracles alike
as an ``.npz`` file (docs/formats.md, "Response path") and validated here before anything is
appended to a material data set.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FormatError, NonFiniteError
from .atomic import replacing
from .notation import COMPONENTS

FORMAT = "ddfenics-response-path"
FORMAT_VERSION = 1

#: Optional per-state diagnostics, all (n+1,) and cumulative from the start of the path.
DIAGNOSTICS = ("frictional_dissipation", "damping_dissipation", "kinetic_energy",
               "external_work", "inertial_number")


@dataclass
class ResponsePath:
    """States of a material point along a loading path (row 0 = start state).

    ``dissipation`` is the Hill-Mandel dissipation of eq. (23), cumulative from the start of
    the path; ``free_energy`` the stored energy of eq. (22). Both may be ``None`` for a
    history-independent model.
    """

    strain: np.ndarray
    stress: np.ndarray
    free_energy: np.ndarray | None = None
    dissipation: np.ndarray | None = None
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.strain = np.asarray(self.strain, dtype=np.float64)
        self.stress = np.asarray(self.stress, dtype=np.float64)
        self.validate()

    @property
    def n_states(self) -> int:
        return self.strain.shape[0]

    def validate(self, source: object = "<response>", dissipation_tol: float = 1e-9) -> None:
        """Finite values, consistent shapes, non-decreasing dissipation (within a tolerance
        relative to the largest energy in the response)."""
        if self.strain.ndim != 2 or self.strain.shape[1] not in COMPONENTS:
            raise FormatError(source, f"strain must be (n, 3 or 6), got {self.strain.shape}")
        if self.stress.shape != self.strain.shape:
            raise FormatError(source, f"stress shape {self.stress.shape} != strain shape {self.strain.shape}")
        n = self.strain.shape[0]
        if (self.free_energy is None) != (self.dissipation is None):
            raise FormatError(source, "free_energy and dissipation must be given together")
        arrays = {"strain": self.strain, "stress": self.stress}
        if self.free_energy is not None:
            self.free_energy = np.asarray(self.free_energy, dtype=np.float64)
            self.dissipation = np.asarray(self.dissipation, dtype=np.float64)
            arrays |= {"free_energy": self.free_energy, "dissipation": self.dissipation}
        for k, v in self.diagnostics.items():
            self.diagnostics[k] = np.asarray(v, dtype=np.float64)
            arrays[k] = self.diagnostics[k]
        for name, a in arrays.items():
            if name not in ("strain", "stress") and a.shape != (n,):
                raise FormatError(source, f"{name} must have shape ({n},), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise NonFiniteError(source, f"{name} contains NaN or inf")
        if self.dissipation is not None and n > 1:
            scale = max(np.abs(self.free_energy).max(), np.abs(self.dissipation).max(), 1e-300)
            drop = -np.diff(self.dissipation).min()
            if drop > dissipation_tol * scale:
                raise FormatError(source, f"dissipation decreases (by {drop:.3g}, relative "
                                          f"{drop / scale:.3g}): the second law is violated")

    # ------------------------------------------------------------------ file I/O
    def save(self, path: str | os.PathLike) -> Path:
        """Write the ``.npz`` file atomically (:func:`ddfenics.data.atomic.replacing`)."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {"strain": self.strain, "stress": self.stress}
        if self.free_energy is not None:
            arrays["free_energy"] = self.free_energy
            arrays["dissipation"] = self.dissipation
        arrays |= self.diagnostics
        with replacing(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, format=np.array(FORMAT), format_version=np.array(FORMAT_VERSION),
                     notation=np.array("mandel"), metadata=np.array(json.dumps(self.metadata)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, dissipation_tol: float = 1e-9) -> "ResponsePath":
        """Read and validate a response file; malformed files raise :class:`FormatError`."""
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise FormatError(path, f"cannot read response file: {exc}") from exc
        if str(d.get("format", "")) != FORMAT:
            raise FormatError(path, f"not a response path file (expected format {FORMAT!r})")
        if int(d.get("format_version", -1)) != FORMAT_VERSION:
            raise FormatError(path, f"unsupported format_version {d.get('format_version')}")
        if str(d.get("notation", "")) != "mandel":
            raise FormatError(path, f"unknown notation {d.get('notation')} (expected 'mandel')")
        for key in ("strain", "stress"):
            if key not in d:
                raise FormatError(path, f"missing array {key!r}")
        try:
            meta = json.loads(str(d.get("metadata", "{}")))
        except json.JSONDecodeError as exc:
            raise FormatError(path, f"metadata is not JSON: {exc}") from exc
        out = cls.__new__(cls)
        out.strain, out.stress = d["strain"], d["stress"]
        out.free_energy, out.dissipation = d.get("free_energy"), d.get("dissipation")
        out.diagnostics = {k: d[k] for k in DIAGNOSTICS if k in d}
        out.metadata = meta
        if out.strain.dtype.kind != "f" or out.stress.dtype.kind != "f":
            raise FormatError(path, "strain and stress must be floating-point arrays")
        out.validate(source=path, dissipation_tol=dissipation_tol)
        return out
