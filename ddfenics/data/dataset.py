"""Material data sets (paper §2.1: the local data set D_e; §2.2: augmented by A and D).

A :class:`MaterialDataSet` is a finite collection of strain-stress points of one material
region, in Mandel notation (:mod:`ddfenics.data.notation`), optionally augmented by the free
energy A and dissipation D of eq. (16), and organised in response paths ``(path_id, step)``.
Each appended batch records its provenance (iteration, source, what produced it).

Files: one HDF5 file holds several named data sets (docs/formats.md, "Material data set").
Their arrays are chunked and resizable. :func:`append_batch` extends them in place through a
rollback journal (:mod:`ddfenics.data.journal`): it reads and writes only the file's metadata and
the last, partly filled chunk of each array (at most ``CHUNK_ROWS`` rows), never the points
before it, so its cost does not grow with the data set, and a crash at any moment leaves the
file with or without the whole batch. :meth:`MaterialDataSet.save` and :func:`save_datasets`
write a copy and rename it over the original. Writers hold an exclusive advisory lock on
``<file>.lock``, readers a shared one; both act on the file a symbolic link points to.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import shutil
import stat
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

from ..errors import FormatError
from .atomic import replacing
from .journal import JournaledFile, journal_path, recover
from .notation import COMPONENTS, NOTATIONS, to_mandel
from .tables import read_table, write_table

FORMAT = "ddfenics-material-data"
FORMAT_VERSION = 1
_GROUP = "datasets"
_ARRAYS = ("strain", "stress", "free_energy", "dissipation", "path_id", "step", "batch")
#: rows per HDF5 chunk: the power of two nearest the size a data set is saved with, in this range
CHUNK_ROWS = (256, 4096)
#: the group attribute holding 1 + the largest path id (an append numbers its paths from it)
NEXT_PATH_ID = "next_path_id"


@dataclass
class MaterialDataSet:
    """Strain-stress data of one material region.

    Parameters
    ----------
    strain, stress : (N, ncomp) arrays in Mandel notation (ncomp = 6 in 3D, 3 in plane strain).
    free_energy, dissipation : (N,) arrays or None (both or neither).
    path_id, step : (N,) int arrays; default: every point is its own path (step 0).
    batch : (N,) int array indexing ``provenance``; default: all points in batch 0.
    provenance : one dict per batch.
    """

    strain: np.ndarray
    stress: np.ndarray
    free_energy: np.ndarray | None = None
    dissipation: np.ndarray | None = None
    path_id: np.ndarray | None = None
    step: np.ndarray | None = None
    batch: np.ndarray | None = None
    provenance: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.strain = np.ascontiguousarray(as_floats(self.strain, "strain"))
        self.stress = np.ascontiguousarray(as_floats(self.stress, "stress"))
        n = self.strain.shape[0] if self.strain.ndim == 2 else 0
        if self.path_id is None:
            self.path_id = np.arange(n, dtype=np.int64)
        if self.step is None:
            self.step = np.zeros(n, dtype=np.int64)
        if self.batch is None:
            self.batch = np.zeros(n, dtype=np.int64)
        if not self.provenance:
            self.provenance = [_provenance(0, n, source="user")]
        for name in ("path_id", "step", "batch"):
            setattr(self, name, as_index(getattr(self, name), name))
        for name in ("free_energy", "dissipation"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, as_floats(v, name))
        defect = self.defect()
        if defect:
            raise ValueError(defect)

    # ------------------------------------------------------------------ properties
    def __len__(self) -> int:
        return self.strain.shape[0]

    @property
    def ncomp(self) -> int:
        return self.strain.shape[1]

    @property
    def has_history(self) -> bool:
        """True if the points carry free energy and dissipation (paper §2.2)."""
        return self.free_energy is not None

    def defect(self) -> str | None:
        """Describe the first inconsistency of the arrays, or return None."""
        if self.strain.ndim != 2 or self.strain.shape[1] not in COMPONENTS:
            return f"strain must have shape (N, 6) or (N, 3) (plane strain), got {self.strain.shape}"
        n = self.strain.shape[0]
        if n == 0:
            return "the data set is empty (0 points): give at least one strain-stress point"
        if self.stress.shape != self.strain.shape:
            return f"stress has shape {self.stress.shape} but strain has {self.strain.shape}"
        if (self.free_energy is None) != (self.dissipation is None):
            return "free_energy and dissipation must be given together"
        for name in _ARRAYS[2:]:
            v = getattr(self, name)
            if v is not None and v.shape != (n,):
                return f"{name} must have shape ({n},), got {v.shape}"
        for name in _ARRAYS[:4]:
            v = getattr(self, name)
            if v is not None and not np.all(np.isfinite(v)):
                rows = np.flatnonzero(~np.isfinite(v).reshape(n, -1).all(axis=1))
                first = ", ".join(str(r) for r in rows[:5]) + (", ..." if len(rows) > 5 else "")
                return f"{name} has NaN/inf values in {len(rows)} of {n} row(s): row(s) {first}"
        if self.path_id.min() < 0 or self.step.min() < 0:
            return "path_id and step must be >= 0"
        if self.batch.min() < 0 or self.batch.max() >= len(self.provenance):
            return f"batch indices must lie in [0, {len(self.provenance)}) (one provenance record per batch)"
        if n > 1:
            order = np.lexsort((self.step, self.path_id))
            same = (np.diff(self.path_id[order]) == 0) & (np.diff(self.step[order]) == 0)
            if same.any():
                i = order[np.argmax(same)]
                return (f"(path_id, step) pairs are not unique: ({self.path_id[i]}, {self.step[i]}) occurs "
                        f"{int(np.count_nonzero((self.path_id == self.path_id[i]) & (self.step == self.step[i])))} times")
        return None

    # ------------------------------------------------------------------ growth
    def appended(self, strain: npt.ArrayLike, stress: npt.ArrayLike,
                 free_energy: npt.ArrayLike | None = None,
                 dissipation: npt.ArrayLike | None = None,
                 path_id: npt.ArrayLike | None = None, step: npt.ArrayLike | None = None,
                 **provenance: Any) -> "MaterialDataSet":
        """A new data set with one more batch. ``path_id`` values are local to the batch and
        are renumbered after the existing paths; default: every point its own path."""
        _check_history(self.has_history, free_energy)
        batch = _batch(strain, stress, free_energy, dissipation, path_id, step, len(self.provenance),
                       int(self.path_id.max()) + 1, provenance)
        cat = lambda a, x: None if a is None else np.concatenate([a, x])  # noqa: E731
        return MaterialDataSet(*(cat(getattr(self, k), getattr(batch, k)) for k in _ARRAYS),
                               self.provenance + batch.provenance[-1:])

    def subset(self, index: npt.ArrayLike) -> "MaterialDataSet":
        """The points ``index`` (provenance kept whole)."""
        i = np.asarray(index)
        pick = lambda a: None if a is None else a[i]
        return MaterialDataSet(self.strain[i], self.stress[i], pick(self.free_energy),
                               pick(self.dissipation), self.path_id[i], self.step[i],
                               self.batch[i], list(self.provenance))

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike, name: str, description: str = "") -> Path:
        """Write (or replace) data set ``name`` in ``path``, atomically."""
        with _locked_copy(path) as tmp:
            with h5py.File(tmp, "a") as f:
                _write_group(f, name, self, description)
        return Path(path)

    @classmethod
    def from_table(cls, path: str | os.PathLike, notation: str = "mandel", *, columns: list[str] | None = None,
                   ignore: tuple[str, ...] | list[str] = (), delimiter: str = ",") -> "MaterialDataSet":
        """Read a CSV, NPY or NPZ table of strain-stress points (:func:`ddfenics.data.tables.read_table`:
        layouts by position or by column name, Mandel, Voigt or tensor shear components)."""
        table = read_table(path, notation=notation, columns=columns, ignore=ignore, delimiter=delimiter)
        try:
            ds = cls(table["strain"], table["stress"], table.get("free_energy"), table.get("dissipation"),
                     table.get("path_id"), table.get("step"))
        except ValueError as exc:
            raise FormatError(Path(path), str(exc)) from None
        ds.provenance[0].update(source="table", produced_by=f"read from {Path(path)} ({notation} notation)")
        return ds

    def to_table(self, path: str | os.PathLike, notation: str = "mandel", *, delimiter: str = ",") -> Path:
        """Write the data as a CSV, NPY or NPZ table (:func:`ddfenics.data.tables.write_table`):
        strain and stress in ``notation``, free energy and dissipation when the data set has
        them, ``path_id`` and ``step`` unless every point is its own path at step 0."""
        columns = {"strain": self.strain, "stress": self.stress}
        if self.has_history:
            columns |= {"free_energy": self.free_energy, "dissipation": self.dissipation}
        if not (np.array_equal(self.path_id, np.arange(len(self))) and not np.any(self.step)):
            columns |= {"path_id": self.path_id, "step": self.step}
        return write_table(columns, path, notation=notation, delimiter=delimiter)


def as_floats(values: npt.ArrayLike, name: str) -> np.ndarray:
    """``values`` as a float64 array; a ValueError names the array that holds something else
    than numbers (a string, an object)."""
    try:
        return np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must hold numbers: {exc}") from None


def as_index(values: npt.ArrayLike, name: str) -> np.ndarray:
    """``values`` as an int64 array; a ValueError names the first value that is not an
    integer (a float such as 0.5 is refused, never truncated; 2.0 is 2)."""
    a = np.asarray(values)
    if a.dtype.kind in "iu":
        return a.astype(np.int64, copy=False)   # no copy of an int64 array (1e6 points: 8 MB each)
    if a.dtype.kind == "f":
        bad = np.flatnonzero(~(np.isfinite(a) & (a == np.round(a))).reshape(-1))
        if len(bad) == 0:
            return a.astype(np.int64)
        raise ValueError(f"{name} must hold integers; row {bad[0]} is {float(a.reshape(-1)[bad[0]])!r}"
                         f"{f' ({len(bad)} such rows)' if len(bad) > 1 else ''}")
    raise ValueError(f"{name} must hold integers, got an array of dtype {a.dtype}")


def _check_history(has_history: bool, free_energy: object) -> None:
    if (free_energy is None) == has_history:
        raise ValueError("the batch must carry free_energy and dissipation exactly when "
                         f"the data set does (has_history={has_history})")


def _batch(strain: npt.ArrayLike, stress: npt.ArrayLike, free_energy: npt.ArrayLike | None,
           dissipation: npt.ArrayLike | None, path_id: npt.ArrayLike | None, step: npt.ArrayLike | None,
           batch: int, first_path_id: int, provenance: Mapping[str, Any]) -> "MaterialDataSet":
    """One batch as a validated data set: its ``path_id`` values (local to the batch; default:
    every point its own path) renumbered from ``first_path_id``, its points in batch
    ``batch``, its provenance record last in ``provenance`` (the earlier ones empty)."""
    eps = np.atleast_2d(as_floats(strain, "strain"))
    m = eps.shape[0] if eps.size else 0
    if m == 0:
        raise ValueError("the batch is empty (0 points): nothing to append")
    pid = np.arange(m) if path_id is None else as_index(path_id, "path_id")
    if pid.shape != (m,) or pid.min() < 0:
        raise ValueError(f"path_id must be ({m},) non-negative integers")
    _, pid = np.unique(pid, return_inverse=True)

    def vec(x: npt.ArrayLike | None, name: str) -> np.ndarray | None:
        return None if x is None else as_floats(x, name).reshape(-1)

    return MaterialDataSet(eps, np.atleast_2d(as_floats(stress, "stress")), vec(free_energy, "free_energy"),
                           vec(dissipation, "dissipation"), pid.reshape(-1) + first_path_id,
                           np.zeros(m, np.int64) if step is None else step,
                           np.full(m, batch, np.int64),
                           [{}] * batch + [_provenance(batch, m, **provenance)])


def _provenance(batch: int, n: int, **info: Any) -> dict[str, Any]:
    rec: dict[str, Any] = {"batch": batch, "n_points": n, "iteration": None, "source": "user",
                           "produced_by": "", "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
    rec.update(info)
    json.dumps(rec)  # provenance must be JSON-serialisable
    return rec


# ---------------------------------------------------------------------- reading
def list_datasets(path: str | os.PathLike) -> list[str]:
    """Names of the data sets in a file."""
    with _open_checked(path) as f:
        return sorted(f[_GROUP].keys())


def load_dataset(path: str | os.PathLike, name: str) -> MaterialDataSet:
    """Read and validate data set ``name``; any defect raises :class:`FormatError`."""
    with _open_checked(path) as f:
        if name not in f[_GROUP]:
            raise FormatError(path, f"no data set named {name!r} (file has {sorted(f[_GROUP].keys())})")
        return _read_group(path, f[_GROUP][name], name)


def load_datasets(path: str | os.PathLike) -> dict[str, MaterialDataSet]:
    """Read and validate every data set of a file."""
    with _open_checked(path) as f:
        return {n: _read_group(path, g, n) for n, g in f[_GROUP].items()}


def save_datasets(path: str | os.PathLike, datasets: Mapping[str, MaterialDataSet]) -> Path:
    """Write several data sets into one file (replacing those of the same names), atomically."""
    with _locked_copy(path) as tmp:
        with h5py.File(tmp, "a") as f:
            for name, ds in datasets.items():
                _write_group(f, name, ds)
    return Path(path)


def append_batch(path: str | os.PathLike, name: str, strain: npt.ArrayLike, stress: npt.ArrayLike,
                 free_energy: npt.ArrayLike | None = None, dissipation: npt.ArrayLike | None = None,
                 path_id: npt.ArrayLike | None = None, step: npt.ArrayLike | None = None,
                 **provenance: Any) -> int:
    """Append one batch to data set ``name`` of ``path``, atomically; returns the new number of
    points of the data set.

    The batch is validated in full before the file is touched. The arrays are extended in
    place (see the module docstring): the existing points are neither read nor rewritten,
    except those sharing the last chunk of an array with the new ones. A crash at any point
    leaves the data set with or without the whole batch. ``path_id`` values are local to the
    batch and numbered after the existing paths. A file written by an earlier version
    (contiguous arrays) is rewritten once in the appendable layout.
    """
    real = Path(os.path.realpath(path))
    with _lock(real, exclusive=True):
        if not real.exists():
            raise FormatError(path, "file does not exist")
        with _open_checked(real, locked=True) as f:
            appendable = _GROUP in f and name in f[_GROUP] and _appendable(f[_GROUP][name])
        if not appendable:
            _rewrite_appendable(real, name)
        jf = JournaledFile(real)
        try:
            with h5py.File(jf, "r+") as f:
                n = _append_group(path, f[_GROUP][name], name, strain, stress, free_energy, dissipation,
                                  path_id, step, provenance)
            jf.commit()
        finally:
            jf.close()
    return n


def _appendable(g: h5py.Group) -> bool:
    """True if every array of the data set can grow in place (chunked, unlimited rows), its
    notation is Mandel and it records the next path id."""
    arrays = [g[k] for k in (*_ARRAYS, "provenance") if k in g]
    return (_plain(g.attrs.get("notation")) == "mandel" and NEXT_PATH_ID in g.attrs
            and all(isinstance(a, h5py.Dataset) and a.chunks is not None and a.maxshape[0] is None for a in arrays))


def _rewrite_appendable(path: Path, name: str) -> None:
    """Rewrite the data sets of an older file in the appendable layout (once; lock held)."""
    datasets = {}
    with _open_checked(path, locked=True) as f:
        if name not in f[_GROUP]:
            raise FormatError(path, f"no data set named {name!r} to append to (file has {sorted(f[_GROUP].keys())})")
        for n, g in f[_GROUP].items():
            datasets[n] = (_read_group(path, g, n), _plain(g.attrs.get("description", "")))
    with _locked_copy(path, locked=True) as tmp:
        with h5py.File(tmp, "a") as f:
            for n, (ds, description) in datasets.items():
                _write_group(f, n, ds, description)


def _append_group(path: object, g: h5py.Group, name: str, strain, stress, free_energy, dissipation, path_id, step,
                  provenance: Mapping[str, Any]) -> int:
    """Extend the arrays of group ``g`` by one validated batch; returns the new size."""
    where = f"data set {name!r}"
    n, b = g["strain"].shape[0], g["provenance"].shape[0]
    lengths = {k: g[k].shape[0] for k in _ARRAYS if k in g}
    if set(lengths.values()) != {n}:
        raise FormatError(path, f"arrays of different lengths {lengths}", where)
    _check_history("free_energy" in g, free_energy)
    batch = _batch(strain, stress, free_energy, dissipation, path_id, step, b,
                   int(_plain(g.attrs[NEXT_PATH_ID])), provenance)
    if batch.ncomp != g["strain"].shape[1]:
        raise ValueError(f"the batch has {batch.ncomp} components, data set {name!r} of {path} has "
                         f"{g['strain'].shape[1]}")
    m = len(batch)
    for k in _ARRAYS:
        if k in g:
            g[k].resize(n + m, axis=0)
            g[k][n:] = getattr(batch, k)
    g["provenance"].resize(b + 1, axis=0)
    g["provenance"][b] = json.dumps(batch.provenance[-1])
    g.attrs[NEXT_PATH_ID] = int(batch.path_id.max()) + 1
    return n + m


@contextlib.contextmanager
def _lock(real: Path, *, exclusive: bool) -> Iterator[None]:
    """The advisory lock of a data file (``real``: its resolved path): exclusive for writers,
    shared for readers. Whoever holds it first rolls back an interrupted append. A reader that
    may not create the lock file reads without it (it cannot share the folder with writers)."""
    try:
        lock = open(real.with_name(real.name + ".lock"), "a")
    except OSError:
        if exclusive:
            raise
        lock = None
    try:
        if lock is not None:
            mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
            fcntl.flock(lock, mode)
            while journal_path(real).exists():
                fcntl.flock(lock, fcntl.LOCK_EX)    # (a reader upgrades to roll back, then looks again)
                recover(real)
                fcntl.flock(lock, mode)
        elif journal_path(real).exists():
            raise FormatError(real, f"an append was interrupted and its journal {journal_path(real).name} must be "
                                    "rolled back: open the file once with write permission to its folder")
        yield
    finally:
        if lock is not None:
            lock.close()


@contextlib.contextmanager
def _open_checked(path: str | os.PathLike, *, locked: bool = False) -> Iterator[h5py.File]:
    """Open a data file for reading and check its header (under the shared lock, unless the
    caller holds the exclusive one: ``locked``)."""
    p = Path(path)
    if not p.exists():
        raise FormatError(p, "file does not exist")
    real = Path(os.path.realpath(p))
    with contextlib.nullcontext() if locked else _lock(real, exclusive=False):
        try:
            f = h5py.File(real, "r")
        except OSError as exc:
            raise FormatError(p, f"not a readable HDF5 file ({exc})") from exc
        with f:
            fmt, version = _plain(f.attrs.get("format")), _plain(f.attrs.get("format_version"))
            if fmt != FORMAT:
                raise FormatError(p, f"not a material data file (attribute format={fmt!r}, expected {FORMAT!r})")
            if version != FORMAT_VERSION:
                raise FormatError(p, f"unsupported format_version {version!r} (this version reads {FORMAT_VERSION})")
            if _GROUP not in f:
                raise FormatError(p, f"missing group /{_GROUP}")
            yield f


def _plain(v: Any) -> Any:
    """HDF5 attribute value as a plain Python object (for messages and comparisons)."""
    return v.item() if isinstance(v, np.generic) else v


def _read_group(path: object, g: h5py.Group, name: str) -> MaterialDataSet:
    where = f"data set {name!r}"
    notation = _plain(g.attrs.get("notation"))
    if notation not in NOTATIONS:
        raise FormatError(path, f"unknown notation {notation!r} (expected one of {NOTATIONS})", where)
    for req in ("strain", "stress", "path_id", "step", "batch", "provenance"):
        if req not in g:
            raise FormatError(path, f"missing array {req!r}", where)
    arrays = {k: g[k][()] for k in _ARRAYS if k in g}
    for k in ("strain", "stress"):
        if arrays[k].ndim != 2 or arrays[k].shape[1] not in COMPONENTS:
            raise FormatError(path, f"{k} must have shape (N, 6) or (N, 3), got {arrays[k].shape}", where)
    if _plain(g.attrs.get("ncomp", -1)) != arrays["strain"].shape[1]:
        raise FormatError(path, f"attribute ncomp={_plain(g.attrs.get('ncomp'))!r} does not match strain shape "
                                f"{arrays['strain'].shape}", where)
    try:
        provenance = [json.loads(s) for s in g["provenance"].asstr()[()]]
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        raise FormatError(path, f"provenance is not a list of JSON strings ({exc})", where) from exc
    try:
        return MaterialDataSet(
            to_mandel(arrays["strain"], notation, "strain"), to_mandel(arrays["stress"], notation, "stress"),
            arrays.get("free_energy"), arrays.get("dissipation"), arrays["path_id"], arrays["step"],
            arrays["batch"], provenance)
    except ValueError as exc:
        raise FormatError(path, str(exc), where) from exc


def _chunk_rows(n: int) -> int:
    lo, hi = CHUNK_ROWS
    return int(min(hi, max(lo, 2 ** int(np.ceil(np.log2(max(n, 1)))))))


def _write_group(f: h5py.File, name: str, ds: MaterialDataSet, description: str = "") -> None:
    """Write data set ``ds`` as group ``name`` in the appendable layout (chunked arrays with
    unlimited rows)."""
    if not name or "/" in name:
        raise ValueError(f"data set name must be non-empty without '/', got {name!r}")
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = FORMAT_VERSION
    root = f.require_group(_GROUP)
    if name in root:
        del root[name]
    g = root.create_group(name)
    g.attrs["notation"] = "mandel"
    g.attrs["ncomp"] = ds.ncomp
    g.attrs["description"] = description
    g.attrs[NEXT_PATH_ID] = int(ds.path_id.max()) + 1
    rows = _chunk_rows(len(ds))
    for k in _ARRAYS:
        v = getattr(ds, k)
        if v is not None:
            g.create_dataset(k, data=v, chunks=(rows, *v.shape[1:]), maxshape=(None, *v.shape[1:]))
    g.create_dataset("provenance", data=[json.dumps(p) for p in ds.provenance], dtype=h5py.string_dtype("utf-8"),
                     chunks=(64,), maxshape=(None,))


@contextlib.contextmanager
def _locked_copy(path: str | os.PathLike, *, locked: bool = False) -> Iterator[Path]:
    """Yield a private copy of ``path`` (or a new file) to modify; on success, fsync it and
    rename it over the file ``path`` is or points to, with the file's mode. An exception or
    a crash leaves the file as it was. ``locked``: the caller holds the exclusive lock."""
    real = Path(os.path.realpath(path))
    real.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.nullcontext() if locked else _lock(real, exclusive=True):
        for stale in real.parent.glob(f".{real.name}.*.tmp"):  # left by a writer that crashed
            stale.unlink(missing_ok=True)
        mode = None
        if real.exists():
            with _open_checked(real, locked=True):
                pass
            mode = stat.S_IMODE(os.stat(real).st_mode)
        with replacing(real, mode=mode) as tmp:
            if mode is not None:
                shutil.copyfile(real, tmp)
            yield tmp
