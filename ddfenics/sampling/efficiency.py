"""Data efficiency of adaptive sampling against a non-adaptive baseline (paper §4.1).

The question of Fig. 9: how many baseline data points (random states, a regular grid,
random loading paths) reach the error the adaptive run ends with? The baseline is run at
sizes growing geometrically from the adaptive run's final size,

    N_j = N_adaptive * factor**j,   j = 0, 1, ...,   N_j <= max_size,

until its error is at most the adaptive one; the answer is the first such N_j (an upper
bound within one factor), or None when no size up to ``max_size`` reaches it. Adaptive
sampling is ``N_j / N_adaptive`` times as data efficient.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Efficiency:
    """The baseline's runs and the size it needed (None: not reached up to ``max_size``)."""

    target_error: float
    adaptive_size: int
    runs: list[dict] = field(default_factory=list)
    points_needed: int | None = None
    max_size: int = 0

    @property
    def ratio(self) -> float | None:
        """points_needed / adaptive_size (None when the baseline never reached the target)."""
        return None if self.points_needed is None else self.points_needed / self.adaptive_size

    @property
    def ratio_lower_bound(self) -> float:
        """The ratio, or, when the target was not reached, the largest size tried over the
        adaptive size (adaptive sampling is at least that much more efficient)."""
        if self.points_needed is not None:
            return self.points_needed / self.adaptive_size
        largest = max((r["database_size"] for r in self.runs), default=self.adaptive_size)
        return largest / self.adaptive_size

    def as_dict(self) -> dict:
        return {"target_error": self.target_error, "adaptive_size": self.adaptive_size, "runs": self.runs,
                "points_needed": self.points_needed, "ratio": self.ratio, "ratio_lower_bound": self.ratio_lower_bound,
                "max_size": self.max_size}


def points_needed(target_error: float, adaptive_size: int, run: Callable[[int], dict], *, error_key: str,
                  max_size: int, factor: float = 2.0, beyond: int = 0,
                  log: Callable[[str], None] | None = None) -> Efficiency:
    """Run the baseline ``run(n) -> record`` (a dict with ``database_size`` and ``error_key``)
    at sizes ``adaptive_size * factor**j`` up to ``max_size`` until ``record[error_key] <=
    target_error`` (module docstring), and ``beyond`` sizes more after that (where the
    baseline's curve goes on; still up to ``max_size``)."""
    if int(beyond) != beyond or beyond < 0:
        raise ValueError(f"beyond must be a non-negative integer, got {beyond!r}")
    if adaptive_size < 1 or max_size < adaptive_size:
        raise ValueError(f"need 1 <= adaptive_size <= max_size, got {adaptive_size} and {max_size}")
    if not factor > 1.0:
        raise ValueError(f"factor must be > 1, got {factor}")
    out = Efficiency(float(target_error), int(adaptive_size), max_size=int(max_size))
    n = float(adaptive_size)
    while round(n) <= max_size:
        rec = run(int(round(n)))
        if "database_size" not in rec or error_key not in rec:
            raise KeyError(f"a baseline record needs 'database_size' and {error_key!r}, got {sorted(rec)}")
        out.runs.append(rec)
        if log is not None:
            log(f"data efficiency: N = {rec['database_size']}: {error_key} {rec[error_key]:.3e} "
                f"(adaptive {target_error:.3e} with {adaptive_size})")
        if out.points_needed is None and rec[error_key] <= target_error:
            out.points_needed = int(rec["database_size"])
        elif out.points_needed is not None:
            beyond -= 1
        if out.points_needed is not None and beyond <= 0:
            break
        n *= factor
    return out
