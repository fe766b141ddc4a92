"""Loading paths with mixed strain/stress control: the file shared with the lower-scale models.

A loading path is a sequence of ``n`` increments of the Mandel components of strain and
stress (see :mod:`ddfenics.data.notation`). In increment ``k`` every component ``i`` is either
strain-controlled (``stress_controlled[k, i] == False``) or stress-controlled (``True``), and
``increments[k, i]`` is the increment of the controlled quantity. The mask may change along
the path (paper §4.2.5: e.g. control eps_zz and all other stresses).

Targets are cumulative within a control segment, so that errors do not accumulate: if the
control of component ``i`` last changed at increment ``s`` (``s = 0`` at the start),
the target at the end of increment ``k >= s`` is ``X_i(s-1) + sum_{j=s..k} increments[j, i]``,
where ``X`` is the controlled quantity and ``X_i(s-1)`` its achieved value when the segment
began (the start state for ``s = 0``).

File format: JSON, see docs/formats.md ("Loading path").
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from micro_yade.cell.control import SegmentTargets, segment_starts

from ..errors import FormatError
from .atomic import write_json
from .notation import COMPONENTS

FORMAT = "ddfenics-loading-path"
FORMAT_VERSION = 1

#: significant digits of the largest value of each kind that :meth:`LoadingPath.quantised` keeps
QUANTUM_DIGITS = 8


def _on_grid(values: np.ndarray, digits: int) -> np.ndarray:
    """``values`` rounded to multiples of 10^(e - digits + 1), e the decade of their largest
    magnitude (all zero: unchanged)."""
    top = float(np.max(np.abs(values), initial=0.0))
    if top == 0.0:
        return values.copy()
    step = 10.0 ** (np.floor(np.log10(top)) - digits + 1)
    return np.round(values / step) * step


@dataclass(frozen=True)
class LoadingPath:
    """A mixed-control loading path (paper §4.2.5).

    Parameters
    ----------
    increments : (n, ncomp) array
        Increment of the controlled quantity of each component in each increment.
    stress_controlled : (n, ncomp) bool array, or (ncomp,) for a mask constant along the path
        ``True`` where the component is stress-controlled.
    initial_strain, initial_stress : (ncomp,) arrays, optional
        The state the path was taken from (e.g. the DD mechanical state at its first step).
        Informational: a lower-scale model starts from its own reference state.
    metadata : dict
        Free JSON-serialisable provenance (region, iteration, cluster, ...).
    """

    increments: np.ndarray
    stress_controlled: np.ndarray
    initial_strain: np.ndarray | None = None
    initial_stress: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        inc = np.array(self.increments, dtype=np.float64)
        if inc.ndim != 2 or inc.shape[1] not in COMPONENTS or inc.shape[0] == 0:
            raise ValueError(f"increments must have shape (n>0, 3 or 6), got {inc.shape}")
        if not np.all(np.isfinite(inc)):
            raise ValueError("increments contain NaN or inf")
        mask = np.array(self.stress_controlled)
        if mask.dtype != bool:
            if not np.all(np.isin(mask, (0, 1))):
                raise ValueError("stress_controlled must hold booleans (or 0/1)")
            mask = mask.astype(bool)
        if mask.shape == (inc.shape[1],):
            mask = np.broadcast_to(mask, inc.shape).copy()
        if mask.shape != inc.shape:
            raise ValueError(f"stress_controlled has shape {mask.shape}, increments {inc.shape}")
        object.__setattr__(self, "increments", inc)
        object.__setattr__(self, "stress_controlled", mask)
        for name in ("initial_strain", "initial_stress"):
            v = getattr(self, name)
            if v is not None:
                v = np.array(v, dtype=np.float64)
                if v.shape != (inc.shape[1],) or not np.all(np.isfinite(v)):
                    raise ValueError(f"{name} must be a finite vector of {inc.shape[1]} components")
                object.__setattr__(self, name, v)

    @property
    def n_increments(self) -> int:
        return self.increments.shape[0]

    @property
    def ncomp(self) -> int:
        return self.increments.shape[1]

    def segment_starts(self) -> np.ndarray:
        """(n, ncomp) int: for each increment and component, where its control segment began."""
        return segment_starts(self.stress_controlled)

    def targets(self) -> SegmentTargets:
        """The mixed-control target rule of this path (:mod:`micro_yade.cell.control`, shared
        with the unit cells): ``targets().target(k, strain_rows, stress_rows)``."""
        return SegmentTargets(self.increments, self.stress_controlled)

    @classmethod
    def from_states(cls, strain: npt.ArrayLike, stress: npt.ArrayLike,
                    stress_controlled: npt.ArrayLike, metadata: dict[str, Any] | None = None
                    ) -> "LoadingPath":
        """Path that drives a material along a sequence of (strain, stress) states.

        ``strain`` and ``stress`` have shape (n+1, ncomp): row 0 is the start. Strain-controlled
        components follow the strain history, stress-controlled ones the stress history.
        """
        eps = np.asarray(strain, dtype=np.float64)
        sig = np.asarray(stress, dtype=np.float64)
        if eps.shape != sig.shape or eps.ndim != 2 or eps.shape[0] < 2:
            raise ValueError(f"strain and stress must both be (n+1>=2, ncomp), got {eps.shape}, {sig.shape}")
        mask = np.array(stress_controlled, dtype=bool)
        mask = np.broadcast_to(mask, (eps.shape[0] - 1, eps.shape[1])) if mask.ndim == 1 else mask
        inc = np.where(mask, np.diff(sig, axis=0), np.diff(eps, axis=0))
        return cls(inc, mask, eps[0], sig[0], dict(metadata or {}))

    def quantised(self, digits: int = QUANTUM_DIGITS) -> "LoadingPath":
        """The path with every value rounded to a grid: ``digits`` significant digits of the
        largest magnitude of its kind (the strain-controlled increments, the stress-controlled
        ones, the initial strain, the initial stress), so that values below that grid (the
        round-off of a component that is zero) become 0.

        Paths made from DD solutions differ in their last bits between runs on other
        partitions (the parallel solve sums in another order), and an oracle such as the DEM
        answers a difference of round-off with another response (docs/parallel.md). Two paths
        that agree to well within the grid round to the same values unless one of their values
        lies within round-off of a half-step of the grid (for a difference of 1e-14 relative and
        8 digits, about 1e-6 per value); a grid step is 1e-8 of the path's largest increment,
        far below what a lower-scale experiment resolves."""
        if not 1 <= digits <= 15:
            raise ValueError(f"digits must lie in [1, 15], got {digits}")
        inc = self.increments.copy()
        for kind in (self.stress_controlled, ~self.stress_controlled):
            inc[kind] = _on_grid(inc[kind], digits)
        initial = [None if v is None else _on_grid(v, digits) for v in (self.initial_strain, self.initial_stress)]
        return LoadingPath(inc, self.stress_controlled, *initial, metadata=dict(self.metadata))

    # ------------------------------------------------------------------ file I/O
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "notation": "mandel",
            "components": list(COMPONENTS[self.ncomp]),
            "increments": self.increments.tolist(),
            "stress_controlled": self.stress_controlled.astype(int).tolist(),
            "metadata": self.metadata,
        }
        if self.initial_strain is not None:
            d["initial_strain"] = self.initial_strain.tolist()
        if self.initial_stress is not None:
            d["initial_stress"] = self.initial_stress.tolist()
        return d

    def save(self, path: str | os.PathLike) -> Path:
        """Write the path as JSON, atomically (:func:`ddfenics.data.atomic.write_json`)."""
        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LoadingPath":
        """Read and validate a loading path file; malformed files raise :class:`FormatError`."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise FormatError(path, f"cannot read loading path: {exc}") from exc
        return cls.from_dict(d, source=path)

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: object = "<dict>") -> "LoadingPath":
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise FormatError(source, f"not a loading path (expected format {FORMAT!r})")
        if d.get("format_version") != FORMAT_VERSION:
            raise FormatError(source, f"unsupported format_version {d.get('format_version')!r} "
                                      f"(this version reads {FORMAT_VERSION})")
        if d.get("notation") != "mandel":
            raise FormatError(source, f"unknown notation {d.get('notation')!r} (expected 'mandel')")
        for key in ("increments", "stress_controlled"):
            if key not in d:
                raise FormatError(source, f"missing array {key!r}")
        try:
            return cls(d["increments"], d["stress_controlled"], d.get("initial_strain"),
                       d.get("initial_stress"), d.get("metadata", {}))
        except ValueError as exc:
            raise FormatError(source, str(exc)) from exc
