"""Imposing a mixed-control loading path on a consolidated cell (paper §4.2.5).

Runs inside YADE. Every path starts from the saved consolidated cell (same state, same
cell); row 0 of the response is that state, with zero strain (the consolidated cell is the
strain reference). Increment k is applied in two phases:

* **ramp**: strain-controlled components move at constant rate to their targets while the
  targets of stress-controlled components move linearly; the servo of
  :class:`~micro_yade.cell.driver.Driver` follows them. The duration is set by the largest
  strain change at the rate of the target inertial number I = eps_dot d sqrt(rho/p) (and at
  least ``min_steps`` steps);
* **hold** (only if some component is stress-controlled): strain-controlled components stay
  put and the servo brings every stress-controlled component within
  ``stress_tolerance * p_ref`` of its target, ``p_ref = max(p, p_floor p0)``. A cell that
  keeps straining (``max_hold_strain``) or does not converge in ``max_hold_steps`` cannot
  carry the requested stress: the job fails with the rows done so far saved.

Targets are cumulative within a control segment (docs/formats.md; the rule of
:mod:`.control`, shared with the host): if the control of component i last changed at
increment s, its target at the end of increment k is the value achieved at row s plus the
sum of the increments s..k, so errors never accumulate.

Per row the Love-Weber stress (eq. 21), the strain, the free energy A (eq. 22), the
Hill-Mandel dissipation D = int sig:deps - (A - A_0) (eq. 23), the frictional dissipation
(eq. 24), the damping dissipation, the kinetic energy and the external work are recorded,
together with the inertial number, the stress error, the stress asymmetry, the void ratio,
the energy-balance residual and the unbalanced force (in the metadata).
"""

import math
import os
import time

import numpy as np
from yade import O, utils

from .driver import Driver, asymmetry, contact_free_energy, energy_value
from .packing import engines
from .pathio import read_loading_path, write_response
from .prepare import Infeasible, void_ratio
from .control import SegmentTargets
from .spec import STRESS_UNITS, cell_key, file_sha256

#: Mandel indices of the components of a 3-component (plane strain) path.
PLANE = [0, 1, 5]


class CellMismatch(ValueError):
    """The cell file is damaged, was changed after its preparation, or was not prepared from
    the job's cell spec."""


def load_cell(path: str, sha256: str, cell: dict) -> str:
    """Load a saved cell whose content matches ``sha256`` (recorded at preparation) and give
    it a new engine list; returns its cell key.

    A saved scene carries its engines, and a PyRunner among them would run its code; the
    file is therefore checked against its checksum *before* ``O.load``, and whatever engines
    it holds are replaced by new instances of the cell's own engines
    (:func:`micro_yade.cell.packing.engines`), onto which only the *data* of the loaded
    engines of the same types is copied (:func:`copy_state`: the state the next step
    depends on, so the response is that of the saved engines bit for bit). Any other
    engine (a PyRunner) is dropped. A file YADE cannot read, of another cell spec, or
    without the cell's engines is a :class:`CellMismatch`.
    """
    digest = file_sha256(path)
    if digest != sha256:
        raise CellMismatch(f"cell file {path} does not match the checksum recorded at its "
                           f"preparation (sha256 {digest[:16]}..., expected {sha256[:16]}...): "
                           f"it was changed or damaged; prepare the cell again")
    try:
        O.load(path)
    except Exception as exc:  # noqa: BLE001 - YADE raises RuntimeError or boost errors
        raise CellMismatch(f"cell file {path} cannot be loaded by YADE: "
                           f"{type(exc).__name__}: {exc}") from exc
    key = cell_key(cell)
    stored = O.tags["micro_yade_cell_key"] if "micro_yade_cell_key" in O.tags.keys() else None
    if stored != key:
        raise CellMismatch(f"cell file {path} was prepared from another cell spec "
                           f"(key {stored!r}, this job's cell has key {key!r})")
    loaded = list(O.engines)
    fresh = engines(cell["shape"])
    for e in fresh:
        twins = [x for x in loaded if type(x) is type(e)]
        if len(twins) != 1:
            raise CellMismatch(f"cell file {path} holds {len(twins)} engines of type "
                               f"{type(e).__name__}, expected one")
        copy_state(twins[0], e)
    O.engines = fresh
    return key


def copy_state(src, dst) -> None:
    """Copy the data of a loaded engine onto its new twin: numbers, vectors and matrices
    (the integrator's last velocity gradient, the collider's sweep distances, the damping,
    ...), recursively into functors of the same types; never a string, a callable or an
    object of another type, so nothing that can run code crosses over."""
    for k, v in src.dict().items():
        if k == "label" or v is None or isinstance(v, (str, bytes, dict, tuple)):
            continue
        mine = getattr(dst, k, None)
        if isinstance(v, list):
            if (isinstance(mine, list) and len(mine) == len(v)
                    and all(type(a) is type(b) and hasattr(a, "dict") for a, b in zip(v, mine))):
                for a, b in zip(v, mine):
                    copy_state(a, b)
            continue
        if hasattr(v, "dict"):                       # a functor or dispatcher: same type only
            if mine is not None and type(mine) is type(v):
                copy_state(v, mine)
            continue
        if callable(v):
            continue
        try:
            setattr(dst, k, v)
        except (AttributeError, TypeError, ValueError):
            pass                                     # read-only counters


def grain_facts(rho: float) -> tuple[float, float]:
    """Solid volume (m³) and mean volume-equivalent diameter (m) of the loaded scene."""
    vols = [b.state.mass / rho for b in O.bodies if b.isClump or b.isStandalone]
    d = [(6.0 * v / math.pi) ** (1.0 / 3.0) for v in vols]
    return sum(vols), float(np.mean(d))


class Recorder:
    """Rows of the response (SI units) and their diagnostics."""

    def __init__(self, driver, solid, d_mean, rho, p0, p_floor):
        self.driver, self.solid, self.d_mean, self.rho = driver, solid, d_mean, rho
        self.p0, self.p_floor = p0, p_floor
        self.rows = {k: [] for k in ("strain", "stress", "free_energy", "dissipation",
                                     "frictional_dissipation", "damping_dissipation",
                                     "kinetic_energy", "external_work", "inertial_number")}
        self.diag = {k: [] for k in ("steps", "time_s", "stress_error", "stress_asymmetry",
                                     "void_ratio", "energy_residual", "unbalanced_force",
                                     "elastic_energy_check")}
        self.A0 = None
        self._time_prev = 0.0
        self._eps_prev = None

    def p_ref(self) -> float:
        return max(self.driver.pressure(), self.p_floor * self.p0)

    def record(self, stress_error: float) -> None:
        d = self.driver
        V = d.V
        e_py = contact_free_energy()
        e_yade = energy_value("elastPotential")
        A = e_py / V
        if self.A0 is None:
            self.A0 = A
        t = d.time - self._time_prev
        eps = list(d.eps)
        if self._eps_prev is None or t <= 0:
            inertial = 0.0
        else:
            de = math.sqrt(sum((a - b) ** 2 for a, b in zip(eps, self._eps_prev)))
            inertial = de / t * self.d_mean * math.sqrt(self.rho / self.p_ref())
        self._time_prev, self._eps_prev = d.time, eps
        _, _, _, _, _, res, scale = d.balance()
        r = self.rows
        r["strain"].append(eps)
        r["stress"].append(list(d.sig))
        r["free_energy"].append(A)
        r["dissipation"].append(d.w - (A - self.A0))
        r["frictional_dissipation"].append(d.df)
        r["damping_dissipation"].append(d.dd)
        r["kinetic_energy"].append(energy_value("kinetic") / V)
        r["external_work"].append(d.w)
        r["inertial_number"].append(inertial)
        g = self.diag
        g["steps"].append(d.steps)
        g["time_s"].append(d.time)
        g["stress_error"].append(stress_error)
        g["stress_asymmetry"].append(asymmetry(d.S))
        g["void_ratio"].append(void_ratio(self.solid))
        g["energy_residual"].append(res / scale)
        g["unbalanced_force"].append(utils.unbalancedForce())
        g["elastic_energy_check"].append(abs(e_py - e_yade) / max(abs(e_yade), 1e-300))

    def n(self) -> int:
        return len(self.rows["strain"])

    def write(self, path: str, comps: list[int], unit: float, metadata: dict) -> None:
        """Write the rows in the job's units (stress and energies / unit, strain as is)."""
        r = self.rows
        strain = np.array(r["strain"])[:, comps]
        stress = np.array(r["stress"])[:, comps] / unit
        arrays = {k: np.array(v) / unit for k, v in r.items()
                  if k not in ("strain", "stress", "inertial_number")}
        arrays["inertial_number"] = np.array(r["inertial_number"])
        meta = dict(metadata)
        meta["diagnostics"] = self.diag
        write_response(path, strain, stress, meta, **arrays)


#: Mandel component names, for messages.
COMPONENT_NAMES = ["xx", "yy", "zz", "yz", "xz", "xy"]


class PathRun:
    """The two phases of every increment (module docstring) on a loaded cell.

    ``driver`` and ``rec`` are the cell's :class:`Driver` and :class:`Recorder`; ``unit`` the
    job's stress unit in Pa and ``unit_name`` its name (messages only).
    """

    def __init__(self, driver, rec, control: dict, rho: float, d_mean: float, unit: float,
                 unit_name: str) -> None:
        self.driver, self.rec, self.control = driver, rec, control
        self.rho, self.d_mean, self.unit, self.unit_name = rho, d_mean, unit, unit_name
        self.dt = O.dt
        self.since_tangent = 0
        self.pending = False                 # the row of a strain-only increment not yet recorded
        self.prev_target = np.zeros(6)

    def step(self, D) -> None:
        """One DEM step at the rates ``D``, the servo tangent refreshed every ``tangent_period``."""
        self.driver.step(D)
        self.since_tangent += 1
        if self.since_tangent >= self.control["tangent_period"]:
            self.driver.refresh_tangent()
            self.since_tangent = 0

    def increment(self, k: int, targets: SegmentTargets, mask: np.ndarray) -> None:
        """Apply increment k of the path (mask: (n, 6) stress control) and record its row."""
        mk = mask[k].tolist()
        target = targets.target(k, self.rec.rows["strain"], self.rec.rows["stress"])
        rate = self.control["inertial_number"] * math.sqrt(self.rec.p_ref() / self.rho) / self.d_mean
        tau = self.ramp(mk, targets.new_segment(k), target, rate)
        self.prev_target = target.copy()
        if any(mk):
            self.hold(k, mk, target, tau, rate)
        elif k + 1 < len(mask) and mask[k + 1].tolist() == mk:
            self.pending = True              # recorded at the first step of the next increment
        else:
            self.step([0.0] * 6)
            self.rec.record(0.0)

    def ramp(self, mk: list, new_seg: np.ndarray, target: np.ndarray, rate: float) -> list:
        """Strain-controlled components to their targets at constant rate, stress targets
        moved linearly from where they stood; returns the stress targets reached."""
        d, dt = self.driver, self.dt
        eps_cmd = [d.eps[i] + d.D[i] * dt for i in range(6)]
        d_e = [0.0 if mk[i] else target[i] - eps_cmd[i] for i in range(6)]
        sig_now = self.rec.rows["stress"][-1]
        tau0 = [(sig_now[i] if new_seg[i] else self.prev_target[i]) if mk[i] else 0.0 for i in range(6)]
        n_e = max(abs(x) for x in d_e) / (rate * dt)
        n_s = max([4.0 * abs(target[i] - tau0[i]) / ((d.C[i, i] + d.C_floor) * rate * dt)
                   for i in range(6) if mk[i]] or [0.0])
        nk = max(self.control["min_steps"], int(math.ceil(min(max(n_e, n_s), 1e8))))
        rates_e = [x / (nk * dt) for x in d_e]
        tau = list(tau0)
        for j in range(1, nk + 1):
            f = j / nk
            for i in range(6):
                if mk[i]:
                    tau[i] = tau0[i] + (target[i] - tau0[i]) * f
            self.step(d.rates(mk, rates_e, tau, rate))
            if self.pending:
                self.rec.record(0.0)
                self.pending = False
        return tau

    def hold(self, k: int, mk: list, target: np.ndarray, tau: list, rate: float) -> None:
        """Strain held, the servo brings every stress-controlled component within
        ``stress_tolerance * p_ref`` of its target; raises :class:`Infeasible` if it cannot."""
        d, control = self.driver, self.control
        s_idx = [i for i in range(6) if mk[i]]
        zero = [0.0] * 6
        hold_eps0 = [d.eps[i] for i in s_idx]
        h = 0
        while True:
            self.step(d.rates(mk, zero, tau, rate))
            h += 1
            err = max(abs(d.sig[i] - target[i]) for i in s_idx) / self.rec.p_ref()
            if err <= control["stress_tolerance"]:
                break
            drift = max(abs(d.eps[i] - e0) for i, e0 in zip(s_idx, hold_eps0))
            if drift > control["max_hold_strain"] or h >= control["max_hold_steps"]:
                worst = max(s_idx, key=lambda i: abs(d.sig[i] - target[i]))
                why = (f"strained {drift:.3g} while holding" if drift > control["max_hold_strain"]
                       else f"not within tolerance after {h} steps")
                raise Infeasible(
                    f"increment {k}: stress target not reachable ({why}); component "
                    f"{COMPONENT_NAMES[worst]}: target {target[worst] / self.unit:.6g}, reached "
                    f"{d.sig[worst] / self.unit:.6g} {self.unit_name} (error {100 * err:.3g} % of p_ref)")
        self.rec.record(err)


def path_arrays(path, unit: float) -> tuple[list, np.ndarray, np.ndarray]:
    """The Mandel components of the path among the cell's 6, and its (n, 6) increments (stress
    increments in Pa) and stress-control masks (components outside the path: strain, 0)."""
    comps = list(range(6)) if path.ncomp == 6 else PLANE
    inc = np.zeros((path.n_increments, 6))
    mask = np.zeros((path.n_increments, 6), dtype=bool)
    inc[:, comps] = path.increments
    mask[:, comps] = path.stress_controlled
    inc[mask] *= unit
    return comps, inc, mask


def response_metadata(job: dict, path, paths: dict, key: str, d_mean: float) -> dict:
    """What the response records of the cell, the job and the measures it uses."""
    cell, control = job["cell"], job["control"]
    metadata = dict(path.metadata)
    metadata.update({
        "model": "yade-unit-cell", "cell_key": key, "shape": cell["shape"],
        "n_grains": sum(1 for b in O.bodies if b.isClump or b.isStandalone),
        "seed": cell["seed"], "p0_Pa": cell["p0_Pa"], "stress_unit": job["units"]["stress"],
        "energy_unit": job["units"]["stress"] + " (per unit volume)",
        "strain_measure": "time integral of the rate of deformation sym(L) (logarithmic "
                          "strain for coaxial paths; small strain to first order)",
        "spin": "none (pure deformation, symmetric velocity gradient)",
        "reference_state": "the consolidated cell (row 0, zero strain)",
        "dt_s": O.dt, "d_mean_m": d_mean, "control": control,
        "energy_tolerance": control["energy_tolerance"],
        "stress_tolerance": control["stress_tolerance"],
        "loading_path_file": os.path.basename(paths["loading_path"]),
    })
    return metadata


def run_path(job: dict, paths: dict, log) -> dict:
    """Apply the job's loading path to its saved cell and write the response; returns the
    job's result summary. Rows done are saved to ``<response>.partial.npz`` every 30 s and
    when the run fails."""
    t_wall = time.time()
    cell, control = job["cell"], job["control"]
    unit = STRESS_UNITS[job["units"]["stress"]]
    path = read_loading_path(paths["loading_path"])
    if not os.path.exists(paths["cell"]):
        raise FileNotFoundError(f"cell file {paths['cell']} does not exist: run a 'prepare' "
                                f"job first")
    key = load_cell(paths["cell"], job["checksums"]["cell"], cell)
    O.trackEnergy = True
    O.dt *= control["dt_safety_factor"]
    rho = cell["density_kg_m3"]
    solid, d_mean = grain_facts(rho)
    driver = Driver(cell["p0_Pa"], control)
    rec = Recorder(driver, solid, d_mean, rho, cell["p0_Pa"], control["p_floor"])
    comps, inc, mask = path_arrays(path, unit)
    metadata = response_metadata(job, path, paths, key, d_mean)
    stem = paths["response"][:-4] if paths["response"].endswith(".npz") else paths["response"]
    partial = stem + ".partial.npz"
    last_save = [time.time()]

    def stamp(status):
        metadata["status"] = status
        metadata["wall_time_s"] = time.time() - t_wall
        metadata["steps_per_s"] = driver.steps / max(metadata["wall_time_s"], 1e-9)

    def checkpoint(status):
        stamp(status)
        rec.write(partial, comps, unit, metadata)
        last_save[0] = time.time()

    run = PathRun(driver, rec, control, rho, d_mean, unit, job["units"]["stress"])
    targets = SegmentTargets(inc, mask)                 # components outside the path: never change
    rec.record(0.0)
    try:
        for k in range(path.n_increments):
            run.increment(k, targets, mask)
            if time.time() - last_save[0] > 30.0:
                checkpoint("running")
    except BaseException:
        checkpoint("failed")
        raise
    stamp("ok")
    W, d_el, d_f, d_d, d_k, res, scale = driver.balance()
    metadata["energy_balance_J"] = {"external_work": W, "elastic_change": d_el,
                                    "frictional": d_f, "damping": d_d, "kinetic_change": d_k,
                                    "residual": res, "scale": scale}
    rec.write(paths["response"], comps, unit, metadata)
    if os.path.exists(partial):
        os.remove(partial)
    g = rec.diag
    return {"n_rows": rec.n(), "steps": driver.steps, "wall_time_s": metadata["wall_time_s"],
            "steps_per_s": metadata["steps_per_s"],
            "max_energy_residual": max(abs(x) for x in g["energy_residual"]),
            "max_stress_error": max(g["stress_error"]),
            "max_stress_asymmetry": max(g["stress_asymmetry"]),
            "max_inertial_number": max(rec.rows["inertial_number"]),
            "energy_tolerance": control["energy_tolerance"]}
