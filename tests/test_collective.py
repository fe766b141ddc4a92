"""ddfenics.collective.on_root and the rank-summed triaxial measures under ``mpiexec -n 2``
(tests/mpi_collective_case.py), and on_root alone in a process."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ddfenics.collective import on_root

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"
ENV = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(HERE), str(HERE.parent)])}


@pytest.mark.mpi
def test_on_root_and_rank_sums_on_two_ranks():
    """Rank 0's result and exception on every rank, rank 1 idle (not spinning) meanwhile; the
    triaxial response and localisation ratio of points split over two ranks (all top points on
    one) equal those of all points in one process."""
    if not MPIEXEC.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    p = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, str(HERE / "mpi_collective_case.py")],
                       env=ENV, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert p.stdout.strip().endswith("ok"), p.stdout


def test_on_root_without_mpi_calls_the_function():
    assert on_root(None, lambda a, b=0: a + b, 2, b=3) == 5
    with pytest.raises(ZeroDivisionError):
        on_root(None, lambda: 1 / 0)
