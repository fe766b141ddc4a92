"""Serial and `mpiexec -n 2` runs of the same DD problem give the same answer."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddfenics.output.results import DDResults

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def _run(n: int, out: Path, strain: str) -> None:
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(HERE), str(HERE.parent)])}
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, str(HERE / "mpi_dd_case.py"), str(out), strain]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]


@pytest.mark.mpi
@pytest.mark.parametrize("strain", ["standard", "b-bar"])
def test_serial_and_two_ranks_agree(tmp_path, strain):
    if not MPIEXEC.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    _run(1, tmp_path / "serial.h5", strain)
    _run(2, tmp_path / "mpi2.h5", strain)
    a, b = DDResults(tmp_path / "serial.h5"), DDResults(tmp_path / "mpi2.h5")
    assert a.complete and b.complete and a.n_steps == b.n_steps == 3
    assert np.array_equal(a.iterations, b.iterations)
    assert np.allclose(a.global_distance, b.global_distance, rtol=1e-10)
    assert np.allclose(a.reactions, b.reactions, rtol=1e-9, atol=1e-12)
    assert np.allclose(a.x, b.x) and np.allclose(a.weight, b.weight)
    assert np.array_equal(a.field("index"), b.field("index"))
    for name in ("eps", "sig", "u", "distance"):
        fa, fb = a.field(name), b.field(name)
        assert np.allclose(fa, fb, rtol=1e-9, atol=1e-12 * np.abs(fa).max()), name
