"""A failure on one MPI rank ends the job (ddfenics.abort): within seconds, with the failing
rank's message and a non-zero exit status, for the workflows' runner and for scripts of
one's own."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ddfenics.abort import aborting, exit_status, world_size

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"
ENV = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(HERE), str(HERE.parent)])}


@pytest.mark.mpi
@pytest.mark.parametrize("mode", ["run_cli", "hook", "aborting"])
def test_a_failure_on_rank_1_ends_the_job(mode):
    """Rank 1 raises while rank 0 waits in an allreduce (unguarded, such a job spins until it
    is killed): the job ends in under 30 s, non-zero, with rank 1's message."""
    if not MPIEXEC.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    t0 = time.perf_counter()
    p = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, str(HERE / "mpi_abort_case.py"), mode],
                       env=ENV, capture_output=True, text=True, timeout=120)
    elapsed = time.perf_counter() - t0
    assert elapsed < 30, f"{mode}: the job took {elapsed:.1f} s to end"
    assert p.returncode != 0, p.stderr
    assert "ddfenics: rank 1 of 2 failed; aborting all ranks" in p.stderr, p.stderr
    assert "rank 1 failed on purpose" in p.stderr, p.stderr
    if mode == "run_cli":   # a RunFolderError: its message, not a traceback
        assert "error: rank 1 failed on purpose" in p.stderr and "Traceback" not in p.stderr, p.stderr
    else:
        assert "RuntimeError: rank 1 failed on purpose" in p.stderr, p.stderr


def test_serial_failures_propagate_unchanged():
    """In a process alone in its MPI world the exception leaves :func:`aborting` as it came."""
    assert world_size() == 1
    with pytest.raises(KeyError, match="kept"), aborting():
        raise KeyError("kept")
    with pytest.raises(SystemExit) as info, aborting():
        raise SystemExit("error: a message")
    assert exit_status(info.value) == 1


def test_exit_status():
    assert [exit_status(SystemExit(c)) for c in (None, 0, 3, "text")] == [0, 0, 3, 1]
    assert exit_status(RuntimeError("x")) == 1
