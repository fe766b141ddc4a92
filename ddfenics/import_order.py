"""h5py before PETSc's HDF5: the one import order ``import ddfenics`` settles for the user.

The process of a dolfinx script holds two HDF5 libraries: h5py's wheel carries its own
(2.0), the dolfinx wheel's PETSc another (1.14), which ``dolfinx.fem.petsc`` loads into the
global symbol scope (a cffi ``dlopen`` of libpetsc). An h5py imported after that binds to
PETSc's HDF5, warns "h5py is running against HDF5 1.14.6 when it was built against 2.0.0"
and fails with ``ValueError: Not a datatype``, at its import or at the first file. h5py
loads every compiled module of its own when it is imported, so what counts is what is
loaded at that moment: :func:`load_h5py` imports h5py plainly if no other HDF5 is mapped
yet, and otherwise with ``RTLD_DEEPBIND``, which makes h5py's modules bind to the HDF5 they
were built with. An h5py already bound to another HDF5 cannot be repaired in the process:
it is refused at once, saying which order works. ``import ddfenics`` calls
:func:`h5py_before_petsc`, which keeps the import cheap: h5py is loaded at the first import
of ``dolfinx.fem.petsc`` or ``petsc4py.PETSc`` (whoever asks for it), or at once if PETSc's
HDF5 is already there.

The other half of the import order, MPI before dolfinx and petsc4py, is the dolfinx wheel's
(``dolfinx_solver``, which ``import ddfenics`` imports), and the startup hook
``ddfenics_startup`` makes ``import ddfenics`` come first in the project's environment
(README, "Import order"). This module imports neither MPI nor dolfinx.
"""

from __future__ import annotations

import importlib.abc
import os
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType


def other_hdf5_loaded(maps: Path = Path("/proc/self/maps")) -> bool:
    """True if this process maps an HDF5 library that is not h5py's own."""
    try:
        lines = maps.read_text().splitlines()
    except OSError:
        return False
    files = {fields[5] for fields in (line.split(maxsplit=5) for line in lines if "/libhdf5" in line)
             if len(fields) == 6}
    return any("/h5py.libs/" not in f for f in files)


def load_h5py() -> ModuleType:
    """Import h5py so that it runs against the HDF5 it was built with (see the module doc);
    returns it. Raises ImportError, saying what to do, if an earlier import of h5py in this
    process bound it to another HDF5 (and failed)."""
    if "h5py" in sys.modules:
        return sys.modules["h5py"]
    if not other_hdf5_loaded():
        import h5py
        return h5py
    flags = sys.getdlopenflags()
    sys.setdlopenflags(flags | os.RTLD_DEEPBIND)
    try:
        import h5py
    except ValueError as exc:         # its modules were loaded (and bound) by an earlier, failed import
        raise ImportError(
            f"h5py cannot be imported in this process: an earlier import bound it to PETSc's HDF5 (loaded by "
            f"dolfinx.fem.petsc) instead of its own, and failed ({exc}). Start Python again and import ddfenics "
            "(or h5py) before dolfinx.fem.petsc; in the project's .venv every order works (README, 'Import "
            "order')") from None
    finally:
        sys.setdlopenflags(flags)
    return h5py


#: the modules that load PETSc (``dolfinx.fem.petsc`` into the global symbol scope); other
#: modules of dolfinx map PETSc's HDF5 too, but privately, and h5py loaded after them with
#: ``RTLD_DEEPBIND`` is sound. (Not the packages: ``dolfinx_solver`` looks petsc4py up at import.)
PETSC_MODULES = frozenset({"dolfinx.fem.petsc", "petsc4py.PETSc", "slepc4py.SLEPc"})


class _H5pyFirst(importlib.abc.MetaPathFinder):
    """Loads h5py at the first import of a module of :data:`PETSC_MODULES`, once."""

    done = False

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        if not self.done and fullname in PETSC_MODULES:
            self.done = True          # (not removed from sys.meta_path while it is being walked)
            load_h5py()
        return None


def h5py_before_petsc() -> None:
    """Make h5py load before PETSc's HDF5: now, if that is already mapped (or h5py is imported),
    else at the first import of a module of :data:`PETSC_MODULES` (a finder at the front of
    ``sys.meta_path``)."""
    if "h5py" in sys.modules or other_hdf5_loaded():
        load_h5py()
    elif not any(isinstance(f, _H5pyFirst) for f in sys.meta_path):
        sys.meta_path.insert(0, _H5pyFirst())
