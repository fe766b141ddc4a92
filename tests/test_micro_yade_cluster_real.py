"""Unit-cell campaigns on a real Dask cluster: `dask scheduler` and two `dask worker`
processes (TCP on 127.0.0.1, each with its own --local-directory, no file system shared by
design: jobs travel as bytes). A worker SIGKILLed mid-job, a lost scheduler, a job at its
wall-clock limit on a worker."""

from __future__ import annotations

import os
import shutil
import signal
import threading
import time

import numpy as np
import psutil
import pytest

from ddfenics.data.loading_path import LoadingPath
from micro_yade import YadeUnitCellOracle
from micro_yade.cluster import cli_cluster, connect
from micro_yade.errors import ClusterError
from yade_support import SPHERE_CELL, TRIAXIAL_MASK, YADE_MARKS, prepared_oracle

pytestmark = YADE_MARKS
distributed = pytest.importorskip("distributed")


def paths(tag: float = 0.0) -> list[LoadingPath]:
    """Four distinct small paths: triaxial compressions and a shear."""
    out = []
    for k in range(4):
        inc = np.zeros((5, 6))
        mask = TRIAXIAL_MASK.copy()
        if k == 3:
            inc[:, 4] = 0.002
            mask = np.ones(6, bool)
            mask[4] = False
        else:
            inc[:, 2] = -0.002 * (1 + 0.25 * k) - tag
        out.append(LoadingPath(inc, mask, metadata={"k": k}))
    return out


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    return prepared_oracle(SPHERE_CELL, tmp_path_factory.getbasetemp() / "micro_yade")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Scheduler + 2 workers (killed at the end, also if a test fails) and a client."""
    with cli_cluster(tmp_path_factory.mktemp("cluster"), n_workers=2) as cl:
        client = connect(cl.address)
        try:
            client.wait_for_workers(2, timeout=60)
            yield cl, client
        finally:
            client.close()


def yade_under(pids: list[int]) -> list[psutil.Process]:
    out = []
    for pid in pids:
        try:
            for k in psutil.Process(pid).children(recursive=True):
                if "main.py" in " ".join(k.cmdline()):
                    out.append(k)
        except (psutil.NoSuchProcess, psutil.ZombieProcess):
            pass
    return out


@pytest.mark.slow   # 29 s (make test-all); the lost scheduler and the wall-clock limit on a worker stay in make test
def test_killed_worker_mid_job_gives_the_results_of_a_clean_local_run(oracle, cluster, tmp_path):
    cl, client = cluster
    local = oracle.results(paths())                       # the local pool, clean
    assert all(r.ok for r in local)
    runs = oracle.workdir / "runs"
    shutil.move(str(runs), str(tmp_path / "local_runs"))  # the cluster runs them afresh
    killed: list[tuple[int, int]] = []

    def kill_a_worker_mid_job() -> None:
        t0 = time.time()
        while time.time() - t0 < 120:
            jobs = yade_under([w.pid for w in cl.workers])
            if jobs:
                time.sleep(1.5)                           # well inside the job
                worker = jobs[0].parent()
                killed.append((worker.pid, jobs[0].pid))
                os.kill(worker.pid, signal.SIGKILL)
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_a_worker_mid_job)
    killer.start()
    o = YadeUnitCellOracle(SPHERE_CELL, workdir=oracle.workdir, executor=client, retries=0,
                           timeout=300)
    got = o.results(paths())
    killer.join()
    assert killed, "no worker was killed"
    assert not psutil.pid_exists(killed[0][1]) or \
        psutil.Process(killed[0][1]).status() == psutil.STATUS_ZOMBIE   # its YADE died too
    assert all(r.ok for r in got), [r.error for r in got]
    for a, b in zip(got, local):
        assert a.response.metadata["k"] == b.response.metadata["k"]
        for name in ("strain", "stress", "free_energy", "dissipation"):
            assert np.array_equal(getattr(a.response, name), getattr(b.response, name)), name
    for r in got:                                         # every output is in the host's folder
        assert os.path.dirname(r.job_file).startswith(str(runs))
        assert (r.job_file and os.path.exists(os.path.join(os.path.dirname(r.job_file),
                                                           "response.npz")))


def test_cluster_processes_listen_on_loopback_only(oracle, cluster):
    """After running jobs (a worker that imported the host stack, ddfenics, would listen on
    the external interface through MPICH)."""
    cl, client = cluster
    inc = np.zeros((1, 6))
    inc[:, 2] = -0.0009
    o = YadeUnitCellOracle(SPHERE_CELL, workdir=oracle.workdir, executor=client, retries=0)
    assert all(r.ok for r in o.results([LoadingPath(inc, TRIAXIAL_MASK),
                                        LoadingPath(2 * inc, TRIAXIAL_MASK)]))
    procs = []
    for p in cl.processes():
        procs += [psutil.Process(p.pid)] + psutil.Process(p.pid).children(recursive=True)
    listen = [c for p in procs for c in p.net_connections("inet") if c.status == psutil.CONN_LISTEN]
    assert listen                                        # the scheduler, nannies, workers
    assert {c.laddr.ip for c in listen} == {"127.0.0.1"}


def test_job_at_its_wall_clock_limit_stops_on_the_worker(oracle, cluster):
    cl, client = cluster
    inc = np.zeros((80, 6))
    inc[:, 2] = -0.0021
    o = YadeUnitCellOracle(SPHERE_CELL, workdir=oracle.workdir, executor=client, retries=0,
                           timeout=3.0)
    [r] = o.results([LoadingPath(inc, TRIAXIAL_MASK)])
    assert not r.ok and r.error.kind == "timeout" and r.error.returncode == 6
    folder = os.path.dirname(r.job_file)
    assert os.path.exists(os.path.join(folder, "response.partial.npz"))   # rows came back
    assert not os.path.exists(os.path.join(folder, "response.npz"))
    assert "wall-clock limit" in open(os.path.join(folder, "stderr.log")).read()
    assert yade_under([w.pid for w in cl.workers]) == []


def test_lost_scheduler_fails_clearly_and_a_rerun_reuses_finished_jobs(oracle, tmp_path):
    """One worker runs two jobs one after the other; the scheduler is killed as soon as one
    has finished: the campaign fails with the scheduler's address, and a rerun reads the
    finished job back."""
    todo = []
    for de in (-0.0017, -0.0018):
        inc = np.zeros((25, 6))
        inc[:, 2] = de
        todo.append(LoadingPath(inc, TRIAXIAL_MASK))
    with cli_cluster(tmp_path / "cluster", n_workers=1) as cl:
        client = connect(cl.address)
        try:
            client.wait_for_workers(1, timeout=60)
            o = YadeUnitCellOracle(SPHERE_CELL, workdir=oracle.workdir, executor=client,
                                   retries=0, timeout=300)
            status = [f.parent / "status.json" for f in o.job_files(todo)]
            outcome: dict[str, BaseException] = {}

            def campaign() -> None:
                try:
                    o.results(todo)
                except BaseException as exc:  # noqa: BLE001 - inspected below
                    outcome["error"] = exc

            t = threading.Thread(target=campaign)
            t.start()
            t0 = time.time()
            while not any(s.exists() for s in status):
                assert time.time() - t0 < 120
                time.sleep(0.05)
            os.killpg(cl.scheduler.pid, signal.SIGKILL)
            t_lost = time.time()
            t.join(120)
            assert not t.is_alive() and time.time() - t_lost < 60
            err = outcome.get("error")
            assert isinstance(err, ClusterError), err
            assert cl.address in str(err) and "rerun" in str(err)
        finally:
            client.close(timeout=5)
    assert sum(s.exists() for s in status) == 1            # nothing partial became a result
    done = [p for p, s in zip(todo, status) if s.exists()]
    again = YadeUnitCellOracle(SPHERE_CELL, workdir=oracle.workdir, retries=0).results(done)
    assert again[0].ok and again[0].attempts == 0          # read back, not run again
