"""Unit-cell job specification: defaults and validation (docs/formats.md, "Unit-cell job").

Pure Python (no numpy, no YADE), so that the host side (Python >= 3.12) and the cell side
(YADE's embedded Python 3.11) validate a job with the same code and give the same message.

A job is a JSON object::

    {"format": "micro-yade-job", "format_version": 1,
     "task": "prepare" | "run_path",
     "cell": {...},        # the cell: packing, contact law, consolidation (SI units)
     "control": {...},     # how a loading path is applied (quasi-static servo, tolerances)
     "units": {"stress": "kPa"},
     "files": {...},       # paths, relative to the folder of the job file
     "checksums": {...},   # sha256 of input files by role ("cell": required by run_path)
     "metadata": {...}}

:func:`normalise_job` fills the defaults, checks every value and raises :class:`SpecError`
naming the offending key; unknown keys are rejected (a typo must not silently fall back to
a default).
"""

import copy
import hashlib
import json
import math

FORMAT = "micro-yade-job"
FORMAT_VERSION = 1
TASKS = ("prepare", "run_path")
SHAPES = ("clumps", "spheres", "level_sets")

#: Exit code of a unit-cell job by outcome kind (:mod:`micro_yade.cell.main` exits with them,
#: :mod:`micro_yade.jobs` reads them back): 0 done, 1 unexpected error, 2 invalid
#: job/path/cell file, 3 diverged, 4 infeasible (void ratio or stress target unreachable),
#: 5 remote servers not disabled, 6 wall-clock limit reached.
EXIT_CODES = {"ok": 0, "error": 1, "spec": 2, "diverged": 3, "infeasible": 4, "ports": 5, "timeout": 6}

#: Stress units accepted in loading paths and responses, with their value in Pa.
STRESS_UNITS = {"Pa": 1.0, "kPa": 1.0e3, "MPa": 1.0e6}

#: Hostun-like sand (HN31: d50 ~ 0.34 mm, Cu ~ 1.6), by number of particles.
DEFAULT_PSD = {"diameters_m": [0.22e-3, 0.34e-3, 0.50e-3], "passing": [0.0, 0.5, 1.0],
               "by": "count"}

#: Clump templates approximating angular grains: relative radii and positions (in units of
#: the largest member radius), and the fraction of grains of each kind. The grains are
#: bumpy aggregates whose surface concavities interlock like the facets of angular sand.
DEFAULT_CLUMPS = [
    {"name": "tetrahedral", "fraction": 0.4, "radii": [1.0, 0.85, 0.8, 0.75],
     "positions": [[0.0, 0.0, 0.0], [0.8, 0.0, 0.0], [0.35, 0.7, 0.0], [0.35, 0.25, 0.65]]},
    {"name": "bent trimer", "fraction": 0.3, "radii": [1.0, 0.8, 0.7],
     "positions": [[0.0, 0.0, 0.0], [0.85, 0.15, 0.0], [0.15, 0.75, 0.2]]},
    {"name": "elongated dimer", "fraction": 0.3, "radii": [1.0, 0.8],
     "positions": [[0.0, 0.0, 0.0], [0.95, 0.0, 0.0]]},
]

#: Superellipsoid level-set grains (optional; 100-800x dearer per particle than spheres).
DEFAULT_LEVEL_SET = {"aspect": [1.0, 0.8, 0.65], "epsilons": [0.6, 0.6],
                     "grid_cells": 16, "surface_nodes": 102, "size_classes": 3}

CELL_DEFAULTS = {
    "shape": "clumps",
    "n_particles": 400,
    "seed": 1,
    "psd": DEFAULT_PSD,
    "clump_templates": DEFAULT_CLUMPS,
    "level_set": DEFAULT_LEVEL_SET,
    "young_Pa": 3.0e8,          # contact modulus: k_n = 2 E r1 r2 / (r1 + r2)  (eq. 19)
    "ks_kn": 0.5,               # k_t / k_n  (eq. 20)
    "friction": 0.5,            # Coulomb coefficient mu of the test (eq. 20)
    "compaction_friction": None,  # mu while compacting (None: the test friction)
    "density_kg_m3": 2650.0,
    "p0_Pa": 1.0e5,             # isotropic consolidation pressure
    "void_ratio": None,         # target void ratio after consolidation (None: as compacted)
    "void_ratio_tol": 0.01,
    "damping": 0.2,             # Cundall non-viscous damping (numerical, reported apart)
    "dt_safety": None,          # fraction of the critical time step (None: by shape)
    "initial_porosity": 0.7,    # porosity of the initial gas of bounding spheres
    "compaction_inertial_number": 0.02,
    "equilibrium_tolerance": None,  # unbalanced force at the end of preparation (None: by shape)
    "max_compaction_steps": 3_000_000,
}

CONTROL_DEFAULTS = {
    "inertial_number": 1.0e-3,   # target (maximum) inertial number of the imposed rates
    "stress_tolerance": 0.005,   # stress-controlled components: |sig - target| <= tol * p_ref
    "p_floor": 0.1,              # p_ref = max(p, p_floor * p0): scale of errors and rates
    "min_steps": 20,             # minimum DEM steps per increment
    "max_hold_steps": 40_000,    # steps allowed to bring stresses to target after a ramp
    "max_hold_strain": 0.05,     # strain allowed while holding (runaway = failure)
    "servo_steps": 20,           # relaxation time of the stress servo, in DEM steps
    "tangent_period": 500,       # steps between refreshes of the tangent stiffness
    "kinetic_ratio_max": 1.0,    # divergence: kinetic energy > ratio * elastic energy
    "stress_blowup": 1000.0,     # divergence: |sig| > blowup * p0
    "energy_tolerance": 0.01,    # stated tolerance of the energy balance (relative)
    "dt_safety_factor": 1.0,     # multiplies the cell's time step (retries use 0.5)
}

FILES_DEFAULTS = {
    "prepare": {"cell": "cell.yade.gz", "cell_info": "cell.json", "status": "status.json"},
    "run_path": {"cell": "cell.yade.gz", "loading_path": "path.json",
                 "response": "response.npz", "status": "status.json"},
}


class SpecError(ValueError):
    """A job specification is invalid; the message names the key and the defect."""


def _fail(where, defect):
    raise SpecError(f"job spec [{where}]: {defect}")


def _number(d, key, where, lo=None, hi=None, lo_open=False, integer=False, allow_none=False):
    v = d[key]
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _fail(f"{where}.{key}", f"must be a number, got {v!r}")
    if not math.isfinite(v):
        _fail(f"{where}.{key}", f"must be finite, got {v!r}")
    if integer and int(v) != v:
        _fail(f"{where}.{key}", f"must be an integer, got {v!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        _fail(f"{where}.{key}", f"must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        _fail(f"{where}.{key}", f"must be <= {hi}, got {v!r}")
    return int(v) if integer else float(v)


def _merge(defaults, given, where):
    if given is None:
        given = {}
    if not isinstance(given, dict):
        _fail(where, f"must be a JSON object, got {type(given).__name__}")
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        _fail(where, f"unknown key(s) {unknown}; known keys: {sorted(defaults)}")
    out = copy.deepcopy(defaults)
    out.update(copy.deepcopy(given))
    return out


def _check_psd(psd, where):
    if not isinstance(psd, dict):
        _fail(where, "must be an object {diameters_m, passing, by}")
    psd = _merge(DEFAULT_PSD, psd, where)
    d, c = psd["diameters_m"], psd["passing"]
    if not (isinstance(d, list) and isinstance(c, list) and len(d) == len(c) >= 2):
        _fail(where, "diameters_m and passing must be lists of the same length >= 2")
    for i, (di, ci) in enumerate(zip(d, c)):
        if isinstance(di, bool) or not isinstance(di, (int, float)) or not di > 0:
            _fail(f"{where}.diameters_m[{i}]", f"must be a positive diameter in m, got {di!r}")
        if isinstance(ci, bool) or not isinstance(ci, (int, float)) or not 0 <= ci <= 1:
            _fail(f"{where}.passing[{i}]", f"must lie in [0, 1], got {ci!r}")
    if any(b <= a for a, b in zip(d, d[1:])):
        _fail(f"{where}.diameters_m", "must be strictly increasing")
    if any(b < a for a, b in zip(c, c[1:])) or c[0] != 0 or c[-1] != 1:
        _fail(f"{where}.passing", "must be non-decreasing from 0 to 1")
    if d[-1] / d[0] > 20:
        _fail(f"{where}.diameters_m", "d_max/d_min > 20 is too wide for a unit cell")
    if psd["by"] not in ("count", "mass"):
        _fail(f"{where}.by", f"must be 'count' or 'mass', got {psd['by']!r}")
    psd["diameters_m"] = [float(x) for x in d]
    psd["passing"] = [float(x) for x in c]
    return psd


def _check_clumps(templates, where):
    if not isinstance(templates, list) or not templates:
        _fail(where, "must be a non-empty list of {radii, positions, fraction}")
    out = []
    for i, t in enumerate(templates):
        w = f"{where}[{i}]"
        if not isinstance(t, dict):
            _fail(w, "must be an object")
        t = _merge({"name": f"template {i}", "fraction": None, "radii": None,
                    "positions": None}, t, w)
        r, p = t["radii"], t["positions"]
        if not isinstance(r, list) or len(r) < 2:
            _fail(f"{w}.radii", "needs at least 2 member radii")
        if not isinstance(p, list) or len(p) != len(r):
            _fail(f"{w}.positions", "needs one [x, y, z] per member radius")
        for j, rj in enumerate(r):
            if isinstance(rj, bool) or not isinstance(rj, (int, float)) or not rj > 0:
                _fail(f"{w}.radii[{j}]", f"must be positive, got {rj!r}")
        for j, pj in enumerate(p):
            if (not isinstance(pj, list) or len(pj) != 3
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                               and math.isfinite(x) for x in pj)):
                _fail(f"{w}.positions[{j}]", f"must be [x, y, z], got {pj!r}")
        f = t["fraction"]
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f <= 1:
            _fail(f"{w}.fraction", f"must lie in (0, 1], got {f!r}")
        out.append(t)
    total = sum(t["fraction"] for t in out)
    if abs(total - 1.0) > 1e-6:
        _fail(where, f"fractions must sum to 1, got {total:g}")
    return out


def _check_level_set(ls, where):
    ls = _merge(DEFAULT_LEVEL_SET, ls, where)
    a = ls["aspect"]
    if (not isinstance(a, list) or len(a) != 3
            or not all(isinstance(x, (int, float)) and 0.2 <= x <= 1.0 for x in a)):
        _fail(f"{where}.aspect", f"must be 3 half-axis ratios in [0.2, 1], got {a!r}")
    e = ls["epsilons"]
    if (not isinstance(e, list) or len(e) != 2
            or not all(isinstance(x, (int, float)) and 0.1 <= x <= 2.0 for x in e)):
        _fail(f"{where}.epsilons", f"must be 2 exponents in [0.1, 2], got {e!r}")
    _number(ls, "grid_cells", where, lo=6, hi=64, integer=True)
    _number(ls, "surface_nodes", where, lo=10, hi=2000, integer=True)
    _number(ls, "size_classes", where, lo=1, hi=10, integer=True)
    return ls


def normalise_cell(cell: dict | None) -> dict:
    """Cell spec with defaults filled in, validated; raises :class:`SpecError`."""
    c = _merge(CELL_DEFAULTS, cell, "cell")
    if c["shape"] not in SHAPES:
        _fail("cell.shape", f"must be one of {list(SHAPES)}, got {c['shape']!r}")
    c["n_particles"] = _number(c, "n_particles", "cell", lo=20, hi=200_000, integer=True)
    if c["shape"] == "level_sets" and c["n_particles"] < 150:
        _fail("cell.n_particles", f"a level-set cell needs >= 150 grains (got "
                                  f"{c['n_particles']}): the bounding box of a level-set "
                                  f"grid must stay well below half the period of the cell "
                                  f"(with 120 grains the compaction stalls)")
    c["seed"] = _number(c, "seed", "cell", lo=0, hi=2**31 - 1, integer=True)
    c["psd"] = _check_psd(c["psd"], "cell.psd")
    c["clump_templates"] = _check_clumps(c["clump_templates"], "cell.clump_templates")
    c["level_set"] = _check_level_set(c["level_set"], "cell.level_set")
    c["young_Pa"] = _number(c, "young_Pa", "cell", lo=0, lo_open=True)
    c["ks_kn"] = _number(c, "ks_kn", "cell", lo=0, hi=1.0, lo_open=True)
    c["friction"] = _number(c, "friction", "cell", lo=0, hi=10)
    c["compaction_friction"] = _number(c, "compaction_friction", "cell", lo=0, hi=10,
                                       allow_none=True)
    c["density_kg_m3"] = _number(c, "density_kg_m3", "cell", lo=0, lo_open=True)
    c["p0_Pa"] = _number(c, "p0_Pa", "cell", lo=0, lo_open=True)
    if c["p0_Pa"] > 1e-2 * c["young_Pa"]:
        _fail("cell.p0_Pa", f"p0 = {c['p0_Pa']:g} Pa is more than 1 % of young_Pa = "
                            f"{c['young_Pa']:g} Pa: overlaps would not be small")
    c["void_ratio"] = _number(c, "void_ratio", "cell", lo=0.2, hi=2.0, allow_none=True)
    c["void_ratio_tol"] = _number(c, "void_ratio_tol", "cell", lo=1e-4, hi=0.2)
    c["damping"] = _number(c, "damping", "cell", lo=0, hi=0.9)
    c["dt_safety"] = _number(c, "dt_safety", "cell", lo=0, hi=1.0, lo_open=True,
                             allow_none=True)
    c["initial_porosity"] = _number(c, "initial_porosity", "cell", lo=0.45, hi=0.95)
    c["compaction_inertial_number"] = _number(c, "compaction_inertial_number", "cell",
                                              lo=0, hi=0.2, lo_open=True)
    c["max_compaction_steps"] = _number(c, "max_compaction_steps", "cell", lo=1000,
                                        integer=True)
    c["equilibrium_tolerance"] = _number(c, "equilibrium_tolerance", "cell", lo=1e-6, hi=1.0,
                                         allow_none=True)
    return c


def normalise_control(control: dict | None) -> dict:
    """Control spec with defaults filled in, validated; raises :class:`SpecError`."""
    c = _merge(CONTROL_DEFAULTS, control, "control")
    c["inertial_number"] = _number(c, "inertial_number", "control", lo=0, hi=0.1, lo_open=True)
    c["stress_tolerance"] = _number(c, "stress_tolerance", "control", lo=1e-5, hi=0.2)
    c["p_floor"] = _number(c, "p_floor", "control", lo=1e-3, hi=1.0)
    c["min_steps"] = _number(c, "min_steps", "control", lo=2, integer=True)
    c["max_hold_steps"] = _number(c, "max_hold_steps", "control", lo=0, integer=True)
    c["max_hold_strain"] = _number(c, "max_hold_strain", "control", lo=0, lo_open=True)
    c["servo_steps"] = _number(c, "servo_steps", "control", lo=2, hi=10_000)
    c["tangent_period"] = _number(c, "tangent_period", "control", lo=1, integer=True)
    c["kinetic_ratio_max"] = _number(c, "kinetic_ratio_max", "control", lo=0, lo_open=True)
    c["stress_blowup"] = _number(c, "stress_blowup", "control", lo=2)
    c["energy_tolerance"] = _number(c, "energy_tolerance", "control", lo=1e-6, hi=10.0)
    c["dt_safety_factor"] = _number(c, "dt_safety_factor", "control", lo=0, hi=1.0,
                                    lo_open=True)
    return c


def normalise_job(job: dict) -> dict:
    """Full job spec with defaults filled in; raises :class:`SpecError` on any defect."""
    if not isinstance(job, dict):
        _fail("<root>", f"must be a JSON object, got {type(job).__name__}")
    if job.get("format") != FORMAT:
        _fail("format", f"must be {FORMAT!r}, got {job.get('format')!r}")
    if job.get("format_version") != FORMAT_VERSION:
        _fail("format_version", f"this version reads {FORMAT_VERSION}, got "
                                f"{job.get('format_version')!r}")
    known = {"format", "format_version", "task", "cell", "control", "units", "files",
             "checksums", "metadata"}
    unknown = sorted(set(job) - known)
    if unknown:
        _fail("<root>", f"unknown key(s) {unknown}; known keys: {sorted(known)}")
    task = job.get("task")
    if task not in TASKS:
        _fail("task", f"must be one of {list(TASKS)}, got {task!r}")
    out = {"format": FORMAT, "format_version": FORMAT_VERSION, "task": task,
           "cell": normalise_cell(job.get("cell")),
           "control": normalise_control(job.get("control"))}
    units = _merge({"stress": "kPa"}, job.get("units"), "units")
    if units["stress"] not in STRESS_UNITS:
        _fail("units.stress", f"must be one of {sorted(STRESS_UNITS)}, got {units['stress']!r}")
    out["units"] = units
    files = _merge(FILES_DEFAULTS[task], job.get("files"), "files")
    for k, v in files.items():
        if not isinstance(v, str) or not v:
            _fail(f"files.{k}", f"must be a non-empty path string, got {v!r}")
    out["files"] = files
    out["checksums"] = _check_checksums(job.get("checksums", {}), task, files)
    meta = job.get("metadata", {})
    if not isinstance(meta, dict):
        _fail("metadata", "must be a JSON object")
    out["metadata"] = meta
    return out


def _check_checksums(sums, task, files):
    """``checksums``: sha256 (64 hex digits) of input files by their role in ``files``. A
    run_path job must carry the checksum of its cell, recorded when the cell was prepared:
    the cell file is checked against it before YADE loads it."""
    if not isinstance(sums, dict):
        _fail("checksums", f"must be a JSON object, got {type(sums).__name__}")
    for role, digest in sums.items():
        if role not in files:
            _fail(f"checksums.{role}", f"names no file of the job; files: {sorted(files)}")
        if not (isinstance(digest, str) and len(digest) == 64
                and all(ch in "0123456789abcdef" for ch in digest)):
            _fail(f"checksums.{role}", f"must be a sha256 in 64 lower-case hex digits, got "
                                       f"{digest!r}")
    if task == "run_path" and "cell" not in sums:
        _fail("checksums.cell", "a run_path job needs the sha256 of its cell file, recorded "
                                "at preparation (cell.json: facts.cell_sha256)")
    return dict(sums)


def file_sha256(path: str) -> str:
    """sha256 of a file's content (hex), read in 1 MB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def cell_key(cell: dict | None) -> str:
    """Short hash identifying a (normalised) cell spec: equal specs give the same cell."""
    text = json.dumps(normalise_cell(cell), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def default_dt_safety(shape: str) -> float:
    """Fraction of the critical time step used when ``cell.dt_safety`` is None."""
    return {"spheres": 0.5, "clumps": 0.3, "level_sets": 0.2}[shape]


def default_equilibrium_tolerance(shape: str) -> float:
    """Unbalanced force required at the end of preparation when ``cell.equilibrium_tolerance``
    is None. Level-set contacts (surface nodes against a distance field) keep a noisy
    unbalanced force of 0.2-0.35 at p0 in YADE 2023.02a, so their cells can only be settled
    in the mean."""
    return {"spheres": 1e-3, "clumps": 1e-3, "level_sets": 0.4}[shape]
