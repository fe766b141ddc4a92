"""Startup hook of the project's environment: ``import ddfenics`` comes first, whatever the order.

A script in the project's ``.venv`` may import dolfinx, ``dolfinx.fem.petsc``, petsc4py or
mpi4py before ddfenics, as dolfinx scripts do. Left alone, that fails or goes wrong: the
dolfinx wheel needs MPI loaded before dolfinx and petsc4py (``ImportError: libmpi.so.12:
cannot open shared object file`` otherwise), MPI must start with ddfenics's transports (no
network listener, :mod:`ddfenics.mpi_setup`), and h5py must load before PETSc's HDF5
(:mod:`ddfenics.import_order`). ``import ddfenics`` does all three.

The line :data:`PTH_LINE` in ``ddfenics-startup.pth`` of the environment's site-packages
(``make setup`` writes it, by ``python -m ddfenics_startup``) runs :func:`install` when the
interpreter starts: it puts a finder at the front of ``sys.meta_path`` that, at the first
import of one of :data:`TRIGGERS`, takes itself off and imports ddfenics. A module ddfenics
imports meanwhile (mpi4py, dolfinx_solver) is then handed to the import asked for as it is,
never executed twice; the others (dolfinx, petsc4py) are imported as usual afterwards.
Nothing is imported at start-up. ``DDFENICS_STARTUP=0`` in the environment turns the hook off.
"""

from __future__ import annotations

import argparse
import importlib.abc
import os
import sys
import sysconfig
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType

#: top-level modules that load MPI or PETSc
TRIGGERS = frozenset({"dolfinx", "dolfinx_solver", "petsc4py", "slepc4py", "mpi4py"})
#: the environment variable that turns the hook off ("0")
SWITCH = "DDFENICS_STARTUP"
PTH_NAME = "ddfenics-startup.pth"
#: the line of the .pth file: quiet if this module is not importable (the project moved or was removed)
PTH_LINE = ('import importlib.util; importlib.util.find_spec("ddfenics_startup") and '
            '__import__("ddfenics_startup").install()')


class _DDFenicsFirst(importlib.abc.MetaPathFinder):
    """Imports ddfenics at the first import of a module of :data:`TRIGGERS`, once."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        if fullname not in TRIGGERS:
            return None
        sys.meta_path.remove(self)
        if "ddfenics" in sys.modules:       # imported first, or being imported
            return None
        import ddfenics  # noqa: F401
        module = sys.modules.get(fullname)
        if module is None:                  # not imported by ddfenics: its import goes on
            return None
        module.__spec__.loader = _Imported(module.__spec__.loader)
        return module.__spec__


class _Imported(importlib.abc.Loader):
    """The loader of a module ddfenics imported meanwhile: hands the module over as it is."""

    def __init__(self, loader: importlib.abc.Loader | None) -> None:
        self.loader = loader

    def create_module(self, spec: ModuleSpec) -> ModuleType:
        return sys.modules[spec.name]

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__.loader = self.loader


def install() -> None:
    """Put the finder at the front of ``sys.meta_path`` (unless ``DDFENICS_STARTUP=0``, or already there)."""
    if os.environ.get(SWITCH) == "0" or any(isinstance(f, _DDFenicsFirst) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _DDFenicsFirst())


def pth_file(site_packages: str | os.PathLike | None = None) -> Path:
    """The .pth file of the hook in ``site_packages`` (default: this interpreter's)."""
    return Path(site_packages or sysconfig.get_path("purelib")) / PTH_NAME


def main() -> None:
    ap = argparse.ArgumentParser(description="write the .pth file of the ddfenics startup hook")
    ap.add_argument("--site-packages", type=Path, help="default: this interpreter's")
    path = pth_file(ap.parse_args().site_packages)
    if not path.exists() or path.read_text() != PTH_LINE + "\n":
        path.write_text(PTH_LINE + "\n")
        print(f"setup: wrote {path}")


if __name__ == "__main__":
    main()
