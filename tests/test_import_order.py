"""Every import order of ddfenics and the dolfinx stack works (issue 36, item 1).

Each order runs in a fresh interpreter of the project's environment (tests/import_order_case.py),
which then writes and reads a data set and an XDMF file and reports what it read back. Without
the environment's startup hook (ddfenics_startup) the orders that cannot work fail at once with
a message that says what to do.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import ddfenics_startup

CASE = Path(__file__).with_name("import_order_case.py")
#: what a dolfinx script imports; ``petsc4py.PETSc`` and ``mpi4py.MPI`` are the imports that load the libraries
MODULES = ("ddfenics", "dolfinx", "dolfinx.fem.petsc", "petsc4py.PETSc", "mpi4py.MPI", "h5py", "meshio")
#: the rotations of MODULES: every module comes first once, and every pair of modules comes in both orders
ROTATIONS = [MODULES[k:] + MODULES[:k] for k in range(len(MODULES))]
#: every ordered pair of modules imported first, the others after (test-all)
PAIRS = [(a, b) + tuple(m for m in MODULES if m not in (a, b)) for a, b in itertools.permutations(MODULES, 2)]
EXPECTED = {"strain_equal": True, "stress_equal": True, "cells_dolfinx": 8, "points_meshio": 27, "cells_meshio": 8}


def run(args: list[str], tmp_path: Path, hook: bool = True) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != ddfenics_startup.SWITCH}
    if not hook:
        env[ddfenics_startup.SWITCH] = "0"
    return subprocess.run([sys.executable, *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)


def check_order(order: tuple[str, ...], tmp_path: Path, hook: bool = True) -> None:
    proc = run([str(CASE), str(tmp_path), *order], tmp_path, hook)
    assert proc.returncode == 0, f"order {order}:\n{proc.stderr[-3000:]}"
    assert json.loads(proc.stdout.splitlines()[-1]) == EXPECTED
    assert "HDF5" not in proc.stderr, proc.stderr  # h5py's warning of a foreign HDF5


@pytest.fixture(scope="module", autouse=True)
def hook_installed() -> None:
    pth = ddfenics_startup.pth_file()
    if not pth.is_file() or pth.read_text().strip() != ddfenics_startup.PTH_LINE:
        pytest.fail(f"{pth} is missing or out of date: run `make setup` (it writes the startup hook)")


@pytest.mark.parametrize("order", ROTATIONS, ids=lambda o: "-".join(o))
def test_import_order(order: tuple[str, ...], tmp_path: Path) -> None:
    check_order(order, tmp_path)


def test_the_wheels_own_bootstrap_first(tmp_path: Path) -> None:
    """``import dolfinx_solver`` (the wheel's documented first import) brings ddfenics in through the hook."""
    check_order(("dolfinx_solver", "dolfinx.fem.petsc", "h5py", "meshio"), tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("order", PAIRS, ids=lambda o: f"{o[0]}-{o[1]}-rest")
def test_import_order_pairs(order: tuple[str, ...], tmp_path: Path) -> None:
    check_order(order, tmp_path)


def test_without_hook_ddfenics_first_works(tmp_path: Path) -> None:
    check_order(MODULES, tmp_path, hook=False)


def test_without_hook_after_petsc_works(tmp_path: Path) -> None:
    """MPI loaded by hand (dolfinx_solver), then PETSc's HDF5, then ddfenics: h5py still binds to its own."""
    check_order(("dolfinx_solver", "dolfinx.fem.petsc", "ddfenics", "h5py", "meshio"), tmp_path, hook=False)


def test_without_hook_h5py_bound_to_petsc_fails_at_once(tmp_path: Path) -> None:
    """An h5py the user imported after PETSc's HDF5 is broken for the process: ddfenics refuses at import."""
    code = ("import dolfinx_solver, dolfinx.fem.petsc\n"
            "try:\n    import h5py\nexcept ValueError:\n    pass\n"
            "else:\n    raise SystemExit('h5py imported against PETSc HDF5: the premise of this test is gone')\n"
            "import ddfenics\n")
    proc = run(["-c", code], tmp_path, hook=False)
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: h5py cannot be imported in this process"), proc.stderr
    assert "import ddfenics (or h5py) before dolfinx.fem.petsc" in last


def test_without_hook_dolfinx_first_is_the_wheels_error(tmp_path: Path) -> None:
    """What the hook prevents (README, "Import order"): the dolfinx wheel needs MPI loaded first."""
    proc = run(["-c", "import dolfinx"], tmp_path, hook=False)
    assert proc.returncode == 1 and "libmpi" in proc.stderr, proc.stderr


def test_hook_imports_nothing_at_start_up(tmp_path: Path) -> None:
    proc = run(["-c", "import sys; print(sorted(m for m in ('ddfenics', 'mpi4py', 'h5py', 'dolfinx') if m in sys.modules))"],
               tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stderr


def test_pth_line_is_quiet_without_the_module(tmp_path: Path) -> None:
    """If the project moves or is removed, the line left in site-packages does nothing."""
    proc = subprocess.run([sys.executable, "-S", "-c", f"exec({ddfenics_startup.PTH_LINE!r}); import sys; "
                           "print([type(f).__name__ for f in sys.meta_path])"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "_DDFenicsFirst" not in proc.stdout, proc.stdout + proc.stderr


def test_setup_writes_the_pth_file_once(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "ddfenics_startup", "--site-packages", str(tmp_path)]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    assert (tmp_path / ddfenics_startup.PTH_NAME).read_text() == ddfenics_startup.PTH_LINE + "\n"
    assert "wrote" in first.stdout and again.stdout == ""
