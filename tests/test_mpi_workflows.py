"""Every workflow under ``mpiexec -n 2`` gives the serial answer (issue 37): summary.json leaf
by leaf within 1e-10 relative, wall times aside (:mod:`ddfenics.comparison`), and the same data
indices at every material point and step.

The history-dependent cases are compared over their first DD simulation: from the second on
(after a data expansion) the interpolated states of the two runs drift apart by 1e-10 to 4e-7
relative (the simplex weights amplify the round-off of the parallel FE solve; the method core,
being reworked, owns that), which the strict test below records. The elastic grid baseline is
left out: its data points tie at the exact solution, and round-off picks one of them.
The sand cylinder (YADE) is compared over its first DD simulation (``-m yade``)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddfenics.comparison import results_differences, run_differences, summary_differences
from ddfenics.output.results import DDResults
from ddfenics.output.runfolder import differences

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
def test_elastic_cylinder_on_two_ranks(tmp_path):
    serial, mpi = _serial_and_two_ranks(tmp_path, "elastic_cylinder.py", "--quick", "--iterations", "2",
                                        "--no-baselines")
    assert run_differences(serial, mpi) == []


@pytest.mark.slow
@pytest.mark.parametrize("case", ["band", "homogeneous", "localise"])
def test_inelastic_cylinder_on_two_ranks(tmp_path, case):
    """It used to hang (a rank without points in the top 15 % raised while the other waited)."""
    serial, mpi = _serial_and_two_ranks(tmp_path, "inelastic_cylinder.py", "--quick", "--iterations", "1",
                                        "--case", case)
    assert summary_differences(serial / "summary.json", mpi / "summary.json") == []
    _same_indices(serial, mpi)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="interpolated history states after a data expansion differ by 1e-10 "
                                       "to 4e-7 between 1 and 2 ranks (issue 37, item 1: the method core)")
def test_inelastic_cylinder_second_iteration_on_two_ranks(tmp_path):
    serial, mpi = _serial_and_two_ranks(tmp_path, "inelastic_cylinder.py", "--quick", "--iterations", "2",
                                        "--case", "homogeneous")
    _same_indices(serial, mpi)
    assert summary_differences(serial / "summary.json", mpi / "summary.json") == []


@pytest.mark.slow
@pytest.mark.yade
def test_sand_cylinder_smoke_on_two_ranks(tmp_path):
    """DD on both ranks, the unit cells from rank 0: the first DD simulation equals the serial
    one. (Its experiments' paths differ from the serial ones by round-off, and the DEM answers
    such a difference with another response, or a failed job: the later iterations are not
    compared.) Both runs share the consolidated cells."""
    import shutil
    if shutil.which("yade") is None:
        pytest.skip("needs the yade executable")
    cells = str(tmp_path / "yade")
    serial, mpi = _serial_and_two_ranks(tmp_path, "sand_cylinder.py", "--smoke", "--yade-workdir", cells)
    first = "iterations/000/results.h5"
    assert results_differences(serial / first, mpi / first) == []
    a, b = (json.loads((d / "summary.json").read_text())["iterations"][0] for d in (serial, mpi))
    for key in ("global_distance", "global_distance_per_step", "mechanical_response", "material_response",
                "n_poorly_covered", "localisation_ratio_dd_per_step"):
        assert differences(a[key], b[key], rel_tol=1e-10) == [], key
