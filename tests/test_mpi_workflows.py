"""Every workflow under ``mpiexec -n 2`` gives the serial answer (issue 37): summary.json leaf
by leaf within 1e-10 relative, wall times aside (:mod:`ddfenics.comparison`), and the same data
indices at every material point and step.

The discrete choices of the method leave round-off alone (docs/parallel.md, "Decisions that
leave round-off alone"), so the elastic workflow agrees with its baselines, and the band case
of the inelastic workflow over all its iterations. Interpolated states are determined to the
tolerance of a pass (1e-3 of the RMS state norm), and a choice made differently inside a pass
moves them by up to it: the homogeneous case agrees in its indices and iteration counts over
two iterations but one summary leaf differs by 5e-10 (its response error, 9e-5, a difference
of two responses), which the strict test below records; the localise case parts at its fourth
iteration. The sand cylinder (YADE) is compared over its first DD simulation (``-m yade``)."""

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
def test_inelastic_cylinder_on_two_ranks(tmp_path, case):
    """It used to hang (a rank without points in the top 15 % raised while the other waited)."""
    serial, mpi = _serial_and_two_ranks(tmp_path, "inelastic_cylinder.py", "--quick", "--iterations", "1",
                                        "--case", case)
    assert summary_differences(serial / "summary.json", mpi / "summary.json") == []
    _same_indices(serial, mpi)


@pytest.mark.slow
def test_inelastic_band_every_iteration_on_two_ranks(tmp_path):
    """The band case over its six iterations (data expansions between them): the summary and
    results files agree (they parted by up to 1.1e-10 in the summary and 1e-8 in the free
    energy and dissipation fields before the simplex ridge was 1e-7)."""
    serial, mpi = _serial_and_two_ranks(tmp_path, "inelastic_cylinder.py", "--quick", "--case", "band")
    assert run_differences(serial, mpi) == []


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="interpolated history states are determined to the pass tolerance: the "
                                       "homogeneous case's response error (9e-5) differs by 5e-10 relative "
                                       "between 1 and 2 ranks in the second iteration (issue 37)")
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
