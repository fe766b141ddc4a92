"""Every workflow under ``mpiexec -n 2`` gives the serial answer (issue 37): summary.json leaf
by leaf within 1e-10 relative, wall times aside (:mod:`ddfenics.comparison`), and the same data
indices at every material point and step.

The discrete choices of the method leave round-off alone (docs/parallel.md, "Decisions that
leave round-off alone"), so the elastic workflow agrees with its baselines, and every case of
the inelastic workflow over all its iterations: interpolated states are determined to round-off
by the ridge of their weights (:data:`ddfenics.method.convex.RIDGE`). The sand cylinder (YADE)
puts the experiments' paths on a grid (:meth:`ddfenics.data.loading_path.LoadingPath.quantised`),
so the DEM, which answers round-off with another response, is asked the same paths on both.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddfenics.comparison import run_differences
from ddfenics.output.results import DDResults

ROOT = Path(__file__).resolve().parents[1]
MPIEXEC = Path(sys.executable).parent / "mpiexec"
ENV = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}

pytestmark = pytest.mark.mpi


def _run(script: str, out: Path, ranks: int, *args: str, timeout: int = 900) -> None:
    cmd = [sys.executable, str(ROOT / "workflows" / script), "--out", str(out), *args]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    p = subprocess.run(cmd, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{ranks} rank(s): " + p.stdout[-2000:] + p.stderr[-3000:]


def _serial_and_two_ranks(tmp_path: Path, script: str, *args: str) -> tuple[Path, Path]:
    if not MPIEXEC.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    serial, mpi = tmp_path / "serial", tmp_path / "mpi2"
    _run(script, serial, 1, *args)
    _run(script, mpi, 2, *args)
    return serial, mpi


def _same_indices(serial: Path, mpi: Path) -> None:
    files = sorted(serial.rglob("results.h5"))
    assert files
    for path in files:
        a, b = DDResults(path), DDResults(mpi / path.relative_to(serial))
        assert np.array_equal(a.field("index"), b.field("index")), path
        assert np.array_equal(a.iterations, b.iterations), path


@pytest.mark.slow
def test_quickstart_on_two_ranks(tmp_path):
    serial, mpi = _serial_and_two_ranks(tmp_path, "quickstart.py", "--points", "2000")
    assert run_differences(serial, mpi) == []


@pytest.mark.slow
def test_tutorial_on_two_ranks(tmp_path):
    serial, mpi = _serial_and_two_ranks(tmp_path, "tutorial_plate.py", "--quick")
    assert (serial / "summary.json").exists()
    assert run_differences(serial, mpi) == []


@pytest.mark.slow
def test_tutorial_cyclic_on_two_ranks(tmp_path):
    """History-dependent DD of one's own model (J2), all paths and 30 % of them."""
    serial, mpi = _serial_and_two_ranks(tmp_path, "tutorial_cyclic.py", "--quick")
    assert (serial / "summary.json").exists()
    assert run_differences(serial, mpi) == []


@pytest.mark.slow
def test_elastic_cylinder_on_two_ranks(tmp_path):
    serial, mpi = _serial_and_two_ranks(tmp_path, "elastic_cylinder.py", "--quick", "--iterations", "2",
                                        "--no-baselines")
    assert run_differences(serial, mpi) == []


@pytest.mark.slow
@pytest.mark.parametrize("case", ["band", "homogeneous", "localise"])
def test_inelastic_cylinder_every_iteration_on_two_ranks(tmp_path, case):
    """The six iterations of ``--quick`` (data expansions between them): the summary and
    results files agree, and the same data indices at every point and step. It used to hang
    (a rank without points in the top 15 % raised while the other waited); the band case parted
    by up to 1.1e-10 in the summary and 1e-8 in the free energy and dissipation fields before
    the simplex ridge was 1e-7, the homogeneous case by 5e-10 (its response error) and the
    localise case from its fourth iteration on before it was 1e-5 (:data:`ddfenics.method.convex.RIDGE`)."""
    serial, mpi = _serial_and_two_ranks(tmp_path, "inelastic_cylinder.py", "--quick", "--case", case)
    assert run_differences(serial, mpi) == []
    _same_indices(serial, mpi)


@pytest.mark.slow
@pytest.mark.yade
def test_sand_cylinder_smoke_on_two_ranks(tmp_path):
    """DD on both ranks, the unit cells from rank 0, both runs with one YADE work folder: the
    whole run equals the serial one. The experiments' paths differ from the serial ones by
    round-off (1e-14) before they are put on their grid, and the DEM answered such a
    difference with another response (71 leaves of the second DD simulation differed): on the
    grid they are the serial run's requests, answered from its job folders."""
    import shutil
    if shutil.which("yade") is None:
        pytest.skip("needs the yade executable")
    cells = str(tmp_path / "yade")
    serial, mpi = _serial_and_two_ranks(tmp_path, "sand_cylinder.py", "--smoke", "--yade-workdir", cells)
    assert run_differences(serial, mpi) == []
