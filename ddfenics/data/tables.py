"""Material data tables: strain-stress points in CSV, NPY or NPZ files (docs/formats.md).

A table has one row per data point. Its columns are found in one of two ways:

* **by position**, when the columns have no names: 6 columns are a 2D (plane strain) table
  ``eps_xx, eps_yy, eps_xy, sig_xx, sig_yy, sig_xy``, 12 columns a 3D table
  ``eps_xx, eps_yy, eps_zz, eps_yz, eps_xz, eps_xy, sig_xx, ..., sig_xy``
  (the component order of :mod:`ddfenics.data.notation`);
* **by name**, from a CSV header row, the ``columns`` of an NPZ file or the ``columns=``
  argument, in any order: a strain prefix (``eps``, ``strain``, ``epsilon``, ``e``) or a
  stress prefix (``sig``, ``stress``, ``sigma``, ``s``), an optional ``_``, ``.`` or ``-``,
  and a component as letters (``xx``, ``yz``, ``zy``, ...) or indices (``11``, ``23``, ...),
  case-insensitive: ``eps_xx``, ``SIG.yz``, ``stress12``. The strain and the stress must
  have the same components, either xx, yy, xy (2D) or all six (3D). The optional columns
  ``free_energy`` and ``dissipation`` (both or neither, paper §2.2), ``path_id`` and
  ``step`` (integers) are read too; columns named in ``ignore=`` are skipped, and any other
  name is an error.

The shear components follow ``notation``: ``"mandel"`` (sqrt2 x tensor shear, the storage of
ddfenics), ``"voigt"`` (engineering shear strain gamma = 2 eps_ij and plain shear stress) or
``"tensor"`` (plain tensor components); tables in another notation are converted to Mandel on
reading and from it on writing.

Files, by suffix:

* ``.csv``: comma-separated numbers, with an optional header row of names (a leading ``#``
  is allowed, as ``numpy.savetxt(header=...)`` writes it). :func:`write_table` writes the
  header and 17 significant digits, so a table read back is the same data to the bit.
* ``.npy``: one 2D array, columns by position or ``columns=``.
* ``.npz``: either arrays ``strain`` and ``stress`` (N, ncomp) (plus the optional columns as
  1D arrays; this is what :func:`write_table` writes), or one 2D array ``data`` with an
  optional 1D string array ``columns``, or one 1D array per named column.

A table carries no provenance: the data set read gets one batch with source "table" and the
file's path. Use the HDF5 data files (:mod:`ddfenics.data.dataset`) to keep batches, paths and
provenance. Every defect raises :class:`~ddfenics.errors.FormatError` naming the file, the
column or line, and what is wrong.
"""

from __future__ import annotations

import csv
import os
import re
import warnings
from pathlib import Path

from collections.abc import Mapping

import numpy as np

from ..errors import FormatError
from .notation import COMPONENTS, NOTATIONS, from_mandel, to_mandel

SUFFIXES = (".csv", ".npy", ".npz")
#: Optional columns besides the strain and the stress.
EXTRA_COLUMNS = ("free_energy", "dissipation", "path_id", "step")
_KIND = {"eps": "strain", "strain": "strain", "epsilon": "strain", "e": "strain",
         "sig": "stress", "stress": "stress", "sigma": "stress", "s": "stress"}
_COMPONENT = {"xx": "xx", "yy": "yy", "zz": "zz", "yz": "yz", "zy": "yz", "xz": "xz", "zx": "xz",
              "xy": "xy", "yx": "xy", "11": "xx", "22": "yy", "33": "zz", "23": "yz", "32": "yz",
              "13": "xz", "31": "xz", "12": "xy", "21": "xy"}
_NAME = re.compile(r"^(epsilon|strain|stress|sigma|eps|sig|e|s)[_.\-]?([xyz]{2}|[123]{2})$", re.IGNORECASE)


def column_names(ncomp: int) -> list[str]:
    """The positional layout: strain then stress components (6 columns in 2D, 12 in 3D)."""
    if ncomp not in COMPONENTS:
        raise ValueError(f"number of components must be 3 (plane strain) or 6, got {ncomp}")
    return [f"eps_{c}" for c in COMPONENTS[ncomp]] + [f"sig_{c}" for c in COMPONENTS[ncomp]]


# ---------------------------------------------------------------------- reading
def read_table(path: str | os.PathLike, *, notation: str = "mandel", columns: list[str] | None = None,
               ignore: tuple[str, ...] | list[str] = (), delimiter: str = ",") -> dict[str, np.ndarray]:
    """Read a material data table (module docstring): its columns by name, ``strain`` and
    ``stress`` (N, ncomp) in Mandel notation, the optional ones 1D (``path_id`` and ``step`` as
    integers). :meth:`ddfenics.data.dataset.MaterialDataSet.from_table` makes a data set of them.

    Parameters
    ----------
    path : a ``.csv``, ``.npy`` or ``.npz`` file.
    notation : "mandel", "voigt" or "tensor": the notation of the table's shear components.
    columns : names of the columns of a table that has none (a CSV without header, an NPY, an
        NPZ ``data`` array without ``columns``); default: by position.
    ignore : names of columns to skip.
    delimiter : the CSV field separator.
    """
    p = Path(path)
    if notation not in NOTATIONS:
        raise ValueError(f"unknown notation {notation!r}; expected one of {NOTATIONS}")
    if p.suffix.lower() not in SUFFIXES:
        raise FormatError(p, f"unknown table suffix {p.suffix!r} (expected one of {SUFFIXES})")
    if not p.is_file():
        raise FormatError(p, "file does not exist")
    ignore = {_key(n) for n in ignore}
    suffix = p.suffix.lower()
    if suffix == ".csv":
        arrays = _split(p, *_read_csv(p, columns, delimiter, ignore), ignore)
    elif suffix == ".npy":
        arrays = _split(p, columns, _load_array(p), ignore)
    else:
        arrays = _read_npz(p, columns, ignore)
    return _columns(p, arrays, notation)


def _key(name: str) -> str:
    return str(name).strip().lower()


def _read_csv(p: Path, columns: list[str] | None, delimiter: str, ignore: set[str]
              ) -> tuple[list[str] | None, np.ndarray]:
    with open(p, newline="") as fh:
        first = next(((i, line) for i, line in enumerate(fh) if line.strip()), None)
    if first is None:
        raise FormatError(p, "the file is empty")
    index, line = first
    fields = [f.strip() for f in next(csv.reader([line.lstrip().lstrip("#")], delimiter=delimiter))]
    header = not all(_is_number(f) for f in fields)
    if header and columns is not None:
        raise FormatError(p, "the file has a header row; columns= is for tables without one")
    names = fields if header else columns
    if names is not None:   # a wrong name is reported before a wrong number
        _layout(p, names, len(names), ignore)
    keep = None if names is None else [j for j, n in enumerate(names) if _key(n) not in ignore]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)   # "input contained no data": reported below
        try:
            data = np.loadtxt(p, delimiter=delimiter, skiprows=index + 1 if header else 0, ndmin=2,
                              dtype=np.float64, comments="#", usecols=keep)
        except ValueError:
            raise FormatError(p, _csv_defect(p, delimiter, names or [str(j + 1) for j in range(len(fields))],
                                             keep)) from None
    if data.size == 0:
        raise FormatError(p, "the table has no data rows")
    return None if names is None else [names[j] for j in keep], data


def _is_number(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def _csv_defect(p: Path, delimiter: str, names: list[str], keep: list[int] | None) -> str:
    """The first line of a CSV table that is not a row of numbers (for the error message)."""
    n = len(names)
    with open(p, newline="") as fh:
        rows = csv.reader(fh, delimiter=delimiter)
        data_started = False
        for row in rows:
            if not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            cells = [c.strip() for c in row]
            if not data_started:
                data_started = True
                if not all(_is_number(c) for c in cells):   # the header row
                    continue
            if len(cells) != n:
                return f"line {rows.line_num} has {len(cells)} fields, the table {n}"
            bad = next((j for j in (range(n) if keep is None else keep) if not _is_number(cells[j])), None)
            if bad is not None:
                return f"line {rows.line_num}, column {names[bad]!r}: {cells[bad]!r} is not a number"
    return "not a table of numbers"


def _load_array(p: Path) -> np.ndarray:
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise FormatError(p, f"not a readable NPY file ({exc})") from None
    return _numeric_2d(p, a, "the array")


def _numeric_2d(p: Path, a: np.ndarray, what: str) -> np.ndarray:
    if a.ndim != 2:
        raise FormatError(p, f"{what} must be 2D (rows = data points), got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise FormatError(p, f"{what} must hold real numbers, got dtype {a.dtype}")
    if a.shape[0] == 0:
        raise FormatError(p, "the table has no data rows")
    return a.astype(np.float64)


def _read_npz(p: Path, columns: list[str] | None, ignore: set[str]) -> dict[str, np.ndarray]:
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError) as exc:
        raise FormatError(p, f"not a readable NPZ file ({exc})") from None
    if "strain" in arrays or "stress" in arrays:
        if columns is not None:
            raise FormatError(p, "the file has strain and stress arrays; columns= is for a data array without names")
        unknown = sorted(set(arrays) - {"strain", "stress", *EXTRA_COLUMNS} - ignore)
        if unknown or "strain" not in arrays or "stress" not in arrays:
            raise FormatError(p, f"an NPZ table with strain and stress arrays holds strain, stress and optionally "
                                 f"{', '.join(EXTRA_COLUMNS)}; got {sorted(arrays)}")
        out = {k: _numeric_2d(p, arrays[k], f"array {k!r}") for k in ("strain", "stress")}
        if out["strain"].shape != out["stress"].shape or out["strain"].shape[1] not in COMPONENTS:
            raise FormatError(p, f"strain and stress must both have shape (N, 3) or (N, 6), got "
                                 f"{out['strain'].shape} and {out['stress'].shape}")
        for k in EXTRA_COLUMNS:
            if k in arrays and k not in ignore:
                out[k] = _column(p, arrays[k], k, out["strain"].shape[0])
        return out
    if "data" in arrays:
        names = columns
        if "columns" in arrays:
            if columns is not None:
                raise FormatError(p, "the file names its columns; columns= is for a data array without names")
            names = [str(n) for n in np.atleast_1d(arrays["columns"])]
        unknown = sorted(set(arrays) - {"data", "columns"})
        if unknown:
            raise FormatError(p, f"an NPZ table with a data array holds data and columns only; also got {unknown}")
        return _split(p, names, _numeric_2d(p, arrays["data"], "array 'data'"), ignore)
    if not arrays:
        raise FormatError(p, "the file holds no arrays")
    if columns is not None:
        raise FormatError(p, "the file's arrays are its named columns; columns= is for a data array without names")
    n = len(next(iter(arrays.values())).reshape(-1))
    cols = [_column(p, a, k, n) for k, a in arrays.items()]
    return _split(p, list(arrays), np.stack(cols, axis=1), ignore)


def _column(p: Path, a: np.ndarray, name: str, n: int) -> np.ndarray:
    if a.ndim != 1 or a.shape[0] != n:
        raise FormatError(p, f"column {name!r} must be a 1D array of {n} values, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise FormatError(p, f"column {name!r} must hold real numbers, got dtype {a.dtype}")
    return a.astype(np.float64)


def _split(p: Path, names: list[str] | None, data: np.ndarray, ignore: set[str]) -> dict[str, np.ndarray]:
    """The strain, stress and optional columns of a 2D table, by name or by position."""
    return {k: data[:, j] for k, j in _layout(p, names, data.shape[1], ignore).items()}


def _layout(p: Path, names: list[str] | None, ncols: int, ignore: set[str]) -> dict[str, list[int] | int]:
    """Where the strain, the stress (column lists) and the optional columns (one each) are."""
    if names is None:
        if ncols not in (6, 12):
            raise FormatError(p, f"a table without column names must have 6 columns (2D) or 12 (3D), got "
                                 f"{ncols}; name the columns (a header row, or columns=)")
        return {"strain": list(range(ncols // 2)), "stress": list(range(ncols // 2, ncols))}
    names = [str(n).strip() for n in names]
    if len(names) != ncols:
        raise FormatError(p, f"{len(names)} column names for {ncols} columns")
    strain: dict[str, int] = {}
    stress: dict[str, int] = {}
    out: dict[str, list[int] | int] = {}
    seen: dict[tuple[str, str], str] = {}
    unknown = []
    for j, name in enumerate(names):
        key = _key(name)
        if key in ignore:
            continue
        if key in EXTRA_COLUMNS:
            if key in out:
                raise FormatError(p, f"column {name!r} appears twice")
            out[key] = j
            continue
        m = _NAME.match(key)
        if m is None:
            unknown.append(name)
            continue
        kind, comp = _KIND[m.group(1)], _COMPONENT[m.group(2)]
        if (kind, comp) in seen:
            raise FormatError(p, f"columns {seen[kind, comp]!r} and {name!r} are the same {kind} component {comp}")
        seen[kind, comp] = name
        (strain if kind == "strain" else stress)[comp] = j
    if unknown:
        raise FormatError(p, f"unknown column name(s) {unknown}: expected strain and stress components such as "
                             f"eps_xx or sig_xy, or {', '.join(EXTRA_COLUMNS)} (pass ignore= to skip columns)")
    for comps in COMPONENTS.values():
        if set(strain) == set(comps) and set(stress) == set(comps):
            return out | {"strain": [strain[c] for c in comps], "stress": [stress[c] for c in comps]}
    raise FormatError(p, f"the strain columns give components {sorted(strain)} and the stress columns "
                         f"{sorted(stress)}; a 2D (plane strain) table has xx, yy, xy for both and a 3D table "
                         f"all six (pass ignore= to skip columns)")


def _columns(p: Path, arrays: dict[str, np.ndarray], notation: str) -> dict[str, np.ndarray]:
    ints = {}
    for k in ("path_id", "step"):
        if k in arrays:
            v = arrays[k]
            if not np.all(np.isfinite(v)) or np.any(v != np.round(v)):
                raise FormatError(p, f"column {k!r} must hold integers")
            ints[k] = v.astype(np.int64)
    for k in ("strain", "stress", "free_energy", "dissipation"):
        if k in arrays and not np.all(np.isfinite(arrays[k])):
            rows = np.flatnonzero(~np.isfinite(arrays[k]).reshape(len(arrays[k]), -1).all(axis=1))
            raise FormatError(p, f"{k} is NaN or inf in {rows.size} row(s), the first data row {rows[0] + 1}")
    try:
        mandel = {k: to_mandel(arrays[k], notation, k) for k in ("strain", "stress")}
    except ValueError as exc:
        raise FormatError(p, str(exc)) from None
    return arrays | mandel | ints


# ---------------------------------------------------------------------- writing
def write_table(columns: Mapping[str, np.ndarray], path: str | os.PathLike, *, notation: str = "mandel",
                delimiter: str = ",") -> Path:
    """Write ``columns`` as a table (module docstring), atomically (a temporary file renamed).

    ``columns`` holds ``strain`` and ``stress`` (N, ncomp) in Mandel notation, written in
    ``notation``, and optional columns of :data:`EXTRA_COLUMNS` (1D), written as they are
    (:meth:`ddfenics.data.dataset.MaterialDataSet.to_table` chooses them). An NPY file holds
    the strain and stress only (by position): more columns raise ValueError (write CSV or NPZ
    instead).
    """
    p = Path(path)
    if notation not in NOTATIONS:
        raise ValueError(f"unknown notation {notation!r}; expected one of {NOTATIONS}")
    suffix = p.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{p}: unknown table suffix {p.suffix!r} (expected one of {SUFFIXES})")
    eps = from_mandel(columns["strain"], notation, "strain")
    sig = from_mandel(columns["stress"], notation, "stress")
    extras = {k: v for k, v in columns.items() if k not in ("strain", "stress")}
    ncomp = eps.shape[1]
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp{suffix}")
    try:
        if suffix == ".npz":
            np.savez(tmp, strain=eps, stress=sig, **extras)
        elif suffix == ".npy":
            if extras:
                raise ValueError(f"{p}: an NPY table holds strain and stress only, these columns also have "
                                 f"{sorted(extras)}; write .csv or .npz to keep them")
            np.save(tmp, np.concatenate([eps, sig], axis=1))
        else:
            names = column_names(ncomp) + list(extras)
            table = np.concatenate([eps, sig] + [np.asarray(v, dtype=np.float64)[:, None] for v in extras.values()],
                                   axis=1)
            fmt = ["%.17g"] * (2 * ncomp) + ["%d" if k in ("path_id", "step") else "%.17g" for k in extras]
            np.savetxt(tmp, table, delimiter=delimiter, header=delimiter.join(names), comments="", fmt=fmt)
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
    return p
