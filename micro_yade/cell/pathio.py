"""Loading-path reader and response writer on the YADE side (docs/formats.md).

YADE's Python cannot import :mod:`ddfenics` (it needs Python >= 3.12), so the two shared
files are read and written here with :mod:`json` and :mod:`numpy` only, following
docs/formats.md ("Loading path", "Response path") to the letter. The host re-validates every
response with ``ddfenics.data.response.ResponsePath.load`` before using it.
"""

import json
import os

import numpy as np

PATH_FORMAT = "ddfenics-loading-path"
RESPONSE_FORMAT = "ddfenics-response-path"
FORMAT_VERSION = 1
COMPONENTS = {6: ["xx", "yy", "zz", "yz", "xz", "xy"], 3: ["xx", "yy", "xy"]}
OPTIONAL_ARRAYS = ("free_energy", "dissipation", "frictional_dissipation",
                   "damping_dissipation", "kinetic_energy", "external_work", "inertial_number")


class PathError(ValueError):
    """The loading-path file is malformed; the message names the file and the defect."""


class LoadingPath:
    """Increments and control masks of a loading path, as read from its JSON file."""

    def __init__(self, increments, stress_controlled, metadata, source):
        self.increments = increments          # (n, ncomp) float
        self.stress_controlled = stress_controlled  # (n, ncomp) bool
        self.metadata = metadata
        self.source = source

    @property
    def n_increments(self) -> int:
        return self.increments.shape[0]

    @property
    def ncomp(self) -> int:
        return self.increments.shape[1]


def read_loading_path(path: str) -> LoadingPath:
    """Read and validate a loading path file; raises :class:`PathError`."""
    def bad(defect):
        raise PathError(f"{path}: {defect}")

    try:
        with open(path) as fh:
            d = json.load(fh)
    except (OSError, json.JSONDecodeError) as exc:
        bad(f"cannot read loading path: {exc}")
    if not isinstance(d, dict) or d.get("format") != PATH_FORMAT:
        bad(f"not a loading path (expected format {PATH_FORMAT!r})")
    if d.get("format_version") != FORMAT_VERSION:
        bad(f"unsupported format_version {d.get('format_version')!r} (this version reads 1)")
    if d.get("notation") != "mandel":
        bad(f"unknown notation {d.get('notation')!r} (expected 'mandel')")
    for key in ("increments", "stress_controlled"):
        if key not in d:
            bad(f"missing array {key!r}")
    try:
        inc = np.array(d["increments"], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        bad(f"increments is not a numeric table: {exc}")
    if inc.ndim != 2 or inc.shape[1] not in COMPONENTS or inc.shape[0] == 0:
        bad(f"increments must have shape (n>0, 3 or 6), got {inc.shape}")
    if not np.all(np.isfinite(inc)):
        bad("increments contain NaN or inf")
    comps = d.get("components", COMPONENTS[inc.shape[1]])
    if list(comps) != COMPONENTS[inc.shape[1]]:
        bad(f"components must be {COMPONENTS[inc.shape[1]]}, got {comps!r}")
    try:
        mask = np.array(d["stress_controlled"])
    except (TypeError, ValueError) as exc:
        bad(f"stress_controlled is not a table: {exc}")
    if mask.dtype != bool:
        if mask.dtype.kind not in "iuf" or not np.all(np.isin(mask, (0, 1))):
            bad("stress_controlled must hold booleans (or 0/1)")
        mask = mask.astype(bool)
    if mask.shape == (inc.shape[1],):
        mask = np.broadcast_to(mask, inc.shape).copy()
    if mask.shape != inc.shape:
        bad(f"stress_controlled has shape {mask.shape}, increments {inc.shape}")
    meta = d.get("metadata", {})
    if not isinstance(meta, dict):
        bad("metadata must be a JSON object")
    return LoadingPath(inc, mask, meta, str(path))


def write_response(path: str, strain, stress, metadata: dict, **arrays) -> None:
    """Write a response ``.npz`` atomically (temporary file, fsync, rename).

    ``strain`` and ``stress`` are (n+1, ncomp) Mandel arrays; ``arrays`` holds the optional
    (n+1,) arrays of docs/formats.md (free_energy and dissipation together).
    """
    strain = np.asarray(strain, dtype=np.float64)
    stress = np.asarray(stress, dtype=np.float64)
    if strain.shape != stress.shape or strain.ndim != 2:
        raise ValueError(f"strain {strain.shape} and stress {stress.shape} must match")
    unknown = set(arrays) - set(OPTIONAL_ARRAYS)
    if unknown:
        raise ValueError(f"unknown response arrays {sorted(unknown)}")
    out = {"format": np.array(RESPONSE_FORMAT), "format_version": np.array(FORMAT_VERSION),
           "notation": np.array("mandel"), "metadata": np.array(json.dumps(metadata)),
           "strain": strain, "stress": stress}
    for k, v in arrays.items():
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (strain.shape[0],):
            raise ValueError(f"{k} must have shape ({strain.shape[0]},), got {v.shape}")
        out[k] = v
    tmp = str(path) + ".tmp.npz"
    with open(tmp, "wb") as fh:
        np.savez(fh, **out)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json(path: str, obj) -> None:
    """Write a JSON file atomically (temporary file, fsync, rename)."""
    tmp = str(path) + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1, default=_jsonable)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
