"""Lower-scale experiments informed by the DD solution (paper §3, §4.2.5).

A representative of a cluster becomes a loading path for the lower-scale model of its region:

- a mechanical *state* (history-independent data, §4.1) becomes a one-increment path from
  the reference (zero) state to it;
- a mechanical *path* (history-dependent data, §4.2.5) becomes the sequence of its increments.

Each component is strain- or stress-controlled according to a mask (e.g. control eps_zz and
all other stresses outside the shear band, eps_xz and all other stresses inside): the
controlled quantity follows the DD mechanical solution, the others are the model's response.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..data.loading_path import LoadingPath
from ..data.notation import COMPONENTS


def control_mask(strain_controlled: str | list[str] | None, ncomp: int = 6) -> np.ndarray:
    """Stress-control mask from the names of the strain-controlled components.

    ``control_mask("zz")`` -> eps_zz controlled, every other stress controlled (§4.2.5);
    ``control_mask("zz,xx")`` or ``["zz", "xx"]`` -> eps_zz and eps_xx controlled;
    ``control_mask("all")`` or ``None`` -> pure strain control.
    """
    names = COMPONENTS[ncomp]
    wanted = strain_controlled.split(",") if isinstance(strain_controlled, str) else strain_controlled
    if wanted is None or list(wanted) == ["all"]:
        return np.zeros(ncomp, dtype=bool)
    wanted = [w.strip() for w in wanted]
    aliases = {"zx": "xz", "yx": "xy", "zy": "yz"}
    wanted = [aliases.get(w, w) for w in wanted]
    unknown = [w for w in wanted if w not in names]
    if unknown:
        raise ValueError(f"unknown component(s) {unknown}; components are {names}")
    return np.array([n not in wanted for n in names])


@dataclass(frozen=True)
class ControlRule:
    """The control of one region's experiments, per sampling iteration (§4.2.6): the
    strain-controlled component(s) ``initial`` (named as :func:`control_mask` names them, e.g.
    "zz" or "all"), replaced from iteration ``it`` on by the components of each ``(it,
    components)`` of ``changes``. Called as ``(iteration, step) -> mask``, the form
    :class:`~ddfenics.sampling.orchestrator.RegionSampling` takes.

    For example mixed control first and pure strain control later (``ControlRule("zz", ((2,
    "all"),))``): pure strain control from the start follows DD strains that are still far
    off, and its responses are far from equilibrium. docs/history.md measures it on the band
    cylinder (the global distance falls, the pointwise error a little, the response error rises).
    """

    initial: str
    changes: tuple[tuple[int, str], ...] = ()

    def __post_init__(self) -> None:
        for it, comp in ((0, self.initial), *self.changes):
            if int(it) != it or it < 0:
                raise ValueError(f"ControlRule: a change needs an iteration >= 0, got {it!r}")
            control_mask(comp)   # names checked now, not at the first experiment

    def components(self, iteration: int) -> str:
        """The strain-controlled component(s) at sampling iteration ``iteration``."""
        comp = self.initial
        for it, c in sorted(self.changes):
            if iteration >= it:
                comp = c
        return comp

    def __call__(self, iteration: int, step: int) -> np.ndarray:
        return control_mask(self.components(iteration))


def parse_control_changes(items: Sequence[str], regions: Sequence[str]) -> dict[str, tuple[tuple[int, str], ...]]:
    """``ITER:REGION=COMPONENTS`` items (e.g. "2:inside=all") -> per region of ``regions``
    its ``(iteration, components)`` changes for :class:`ControlRule`. A malformed item, an
    unknown region or component names the item (ValueError)."""
    out: dict[str, list[tuple[int, str]]] = {r: [] for r in regions}
    for item in items:
        try:
            it, rest = item.split(":", 1)
            region, comp = (x.strip() for x in rest.split("=", 1))
            it = int(it)
        except ValueError:
            raise ValueError(f"a control change is ITER:REGION=COMPONENTS (e.g. 2:inside=all), got {item!r}") from None
        if region not in out:
            raise ValueError(f"control change {item!r}: no region {region!r} (regions: {', '.join(regions)})")
        try:
            ControlRule(comp, ((it, comp),))
        except ValueError as e:
            raise ValueError(f"control change {item!r}: {e}") from None
        out[region].append((it, comp))
    return {r: tuple(c) for r, c in out.items()}


def region_controls(initial: Mapping[str, str], items: Sequence[str]) -> dict[str, ControlRule]:
    """Per region of ``initial`` (region -> its strain-controlled components), its
    :class:`ControlRule`, changed by the ``ITER:REGION=COMPONENTS`` ``items``
    (:func:`parse_control_changes`; ValueError naming a bad item)."""
    changes = parse_control_changes(items, list(initial))
    return {r: ControlRule(comp, changes[r]) for r, comp in initial.items()}


def add_control_options(parser: argparse.ArgumentParser, *, outside: str | None, inside: str | None) -> None:
    """The experiment-control options of a two-region workflow (§4.2.5-4.2.6), with the
    regions' initial strain-controlled components ``outside`` and ``inside`` (None: the
    workflow fills them in after parsing, e.g. per case); read them back with
    :func:`control_rules`."""
    per_case = " (default: the case's)"
    parser.add_argument("--control-outside", default=outside,
                        help="strain-controlled component(s) outside, comma-separated (all: pure strain control)"
                             + ("" if outside else per_case))
    parser.add_argument("--control-inside", default=inside,
                        help="strain-controlled component(s) in the band, comma-separated"
                             + ("" if inside else per_case))
    parser.add_argument("--control-change", action="append", default=[], metavar="ITER:REGION=COMPONENTS",
                        help="from sampling iteration ITER on, REGION's experiments control COMPONENTS "
                             "(e.g. 2:inside=all; repeatable)")


def control_rules(args: argparse.Namespace, regions: Sequence[str]) -> dict[str, ControlRule]:
    """region -> the control of its experiments, from the options of
    :func:`add_control_options`: ``--control-<region>``, changed from an iteration on by
    ``--control-change`` (:func:`region_controls`). A bad item ends the run with a
    SystemExit that names it."""
    try:
        return region_controls({r: getattr(args, f"control_{r}") for r in regions}, args.control_change)
    except ValueError as e:
        raise SystemExit(f"--control-change / --control-{{outside,inside}}: {e}") from None


def state_path(strain: npt.ArrayLike, stress: npt.ArrayLike, stress_controlled: npt.ArrayLike,
               metadata: dict[str, Any] | None = None) -> LoadingPath:
    """A one-increment path from the zero state to the mechanical state (strain, stress)."""
    eps = np.asarray(strain, dtype=np.float64)
    sig = np.asarray(stress, dtype=np.float64)
    z = np.zeros_like(eps)
    return LoadingPath.from_states(np.stack([z, eps]), np.stack([z, sig]), stress_controlled, metadata)


def mechanical_path(strain: npt.ArrayLike, stress: npt.ArrayLike, stress_controlled: npt.ArrayLike,
                    metadata: dict[str, Any] | None = None) -> LoadingPath:
    """The increments of a mechanical path (steps, ncomp), from its first state on."""
    return LoadingPath.from_states(strain, stress, stress_controlled, metadata)
