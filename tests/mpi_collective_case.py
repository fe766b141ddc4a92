"""``mpiexec -n 2 python mpi_collective_case.py``: :func:`ddfenics.collective.on_root` and the
rank-summed triaxial measures on two ranks. Prints ``ok`` on rank 0 when every check holds;
an assertion error otherwise (which ends the job through :func:`ddfenics.aborting`)."""

import os
import time

import ddfenics as dd  # noqa: I001  (MPI before anything else)
import numpy as np
from mpi4py import MPI

from ddfenics.collective import on_root
from ddfenics.cases.triaxial_loading import localisation_ratio, macroscopic_response


def root_only(value):
    assert MPI.COMM_WORLD.rank == 0, "on_root ran the function on another rank"
    return {"value": value, "pid": os.getpid()}


def fails():
    raise KeyError("raised on rank 0")


def slow():
    time.sleep(1.0)
    return time.process_time()


def main() -> None:
    comm = MPI.COMM_WORLD
    rank = comm.rank
    # the result of rank 0 on every rank
    got = on_root(comm, root_only, 7)
    pids = comm.allgather(os.getpid())
    assert got == {"value": 7, "pid": pids[0]}, got
    assert on_root(comm, root_only, 8, broadcast=False) == ({"value": 8, "pid": pids[0]} if rank == 0 else None)
    # an exception of rank 0 on every rank
    try:
        on_root(comm, fails)
    except KeyError as exc:
        assert "raised on rank 0" in str(exc), exc
    else:
        raise AssertionError("on_root did not raise on rank %d" % rank)
    # the others wait without spinning: rank 1 uses little CPU while rank 0 sleeps 1 s
    c0 = time.process_time()
    on_root(comm, slow)
    used = time.process_time() - c0
    if rank == 1:
        assert used < 0.5, f"rank 1 used {used:.2f} s of CPU waiting for rank 0"

    # triaxial measures: the points split over the ranks, all top points on rank 0
    rng = np.random.default_rng(3)
    steps, m = 4, 40
    strain, stress = rng.normal(size=(steps, m, 6)), rng.normal(size=(steps, m, 6)) - 5.0
    weight, z = rng.uniform(0.5, 1.5, m), np.linspace(0.0, 2.0, m)
    inside = np.arange(m) % 3 == 0
    whole = macroscopic_response(strain, stress, weight, z, 2.0)
    ratio = localisation_ratio(strain, weight, inside)
    mine = slice(m // 2, m) if rank == 0 else slice(0, m // 2)   # the top 15 % are on rank 0 only
    part = macroscopic_response(strain[:, mine], stress[:, mine], weight[mine], z[mine], 2.0, comm=comm)
    for key, value in whole.items():
        assert np.allclose(part[key], value, rtol=1e-13), key
    assert np.allclose(localisation_ratio(strain[:, mine], weight[mine], inside[mine], comm=comm), ratio, rtol=1e-13)
    assert np.isclose(localisation_ratio(strain[0, mine], weight[mine], inside[mine], comm=comm), ratio[0], rtol=1e-13)
    # a rank with no point in the band: still the global ratio; no band anywhere: every rank raises
    band = inside & (np.arange(m) >= m // 2)
    r_band = localisation_ratio(strain, weight, band)
    assert np.allclose(localisation_ratio(strain[:, mine], weight[mine], band[mine], comm=comm), r_band, rtol=1e-13)
    try:
        localisation_ratio(strain[:, mine], weight[mine], np.zeros(m // 2, bool), comm=comm)
    except ValueError:
        pass
    else:
        raise AssertionError("no point inside on any rank: no error")
    if rank == 0:
        print("ok")


with dd.aborting():
    main()
