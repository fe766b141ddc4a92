"""Host-side job handling with real YADE jobs: killed and timed-out jobs, retries,
divergence, errors reported from inside YADE, no open port, data sets never touched by
failures."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from ddfenics.data.dataset import MaterialDataSet, load_dataset
from ddfenics.data.loading_path import LoadingPath
from micro_yade import DivergenceError, YadeUnitCellOracle, append_to_dataset, run_job
from yade_support import SPHERE_CELL, TRIAXIAL_MASK, YADE_MARKS, prepared_oracle

pytestmark = YADE_MARKS

CELL = SPHERE_CELL
FREE = TRIAXIAL_MASK


def triaxial(n, de=-0.0025):
    inc = np.zeros((n, 6))
    inc[:, 2] = de
    return LoadingPath(inc, FREE)


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    return prepared_oracle(CELL, tmp_path_factory.getbasetemp() / "micro_yade")


def inet_sockets(pid: int) -> list:
    """Internet sockets (any state) of a process and all its descendants."""
    proc = psutil.Process(pid)
    found = []
    for p in [proc] + proc.children(recursive=True):
        try:
            found += p.net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.ZombieProcess):
            pass
    return found


def test_socket_probe_sees_a_listening_child():
    """The probe used below can fail: it sees a child that listens on a port."""
    code = ("import socket, time; s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen();"
            "print('up', flush=True); time.sleep(30)")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline().strip() == b"up"
        socks = inet_sockets(child.pid)
        assert any(s.status == psutil.CONN_LISTEN for s in socks)
    finally:
        child.kill()
        child.wait()


def test_running_job_opens_no_port(oracle):
    [job] = oracle.job_files([triaxial(12)])
    seen, pids = [], []

    def watch(pid):
        pids.append(pid)

        def loop():
            t0 = time.time()
            while time.time() - t0 < 20:
                try:
                    seen.append(inet_sockets(pid))
                except psutil.NoSuchProcess:
                    return
                time.sleep(0.2)
        threading.Thread(target=loop, daemon=True).start()

    res = run_job(job, retries=0, on_start=watch)
    assert res.ok, res.error
    assert len(seen) >= 5                       # sampled while YADE was running
    assert all(s == [] for s in seen), [s for s in seen if s]
    assert "remote servers" not in (job.parent / "stderr.log").read_text()


def test_killed_job_is_reported_and_never_reaches_the_data_set(oracle, tmp_path):
    ds_file = tmp_path / "data.h5"
    MaterialDataSet(np.zeros((2, 6)), np.ones((2, 6)), np.zeros(2), np.zeros(2)).save(ds_file, "cell")
    digest = hashlib.sha256(ds_file.read_bytes()).hexdigest()
    [job] = oracle.job_files([triaxial(40)])

    def kill_soon(pid):
        threading.Timer(2.5, lambda: os.kill(pid, signal.SIGKILL)).start()

    res = run_job(job, retries=0, on_start=kill_soon)
    assert not res.ok and res.error.kind == "killed"
    assert "SIGKILL" in str(res.error) and res.error.returncode == -9
    assert not (job.parent / "response.npz").exists()
    assert append_to_dataset(ds_file, "cell", [res]) == 0
    assert hashlib.sha256(ds_file.read_bytes()).hexdigest() == digest


def test_killed_job_is_retried(oracle):
    [job] = oracle.job_files([triaxial(3)])
    calls = []

    def kill_first(pid):
        calls.append(pid)
        if len(calls) == 1:
            os.kill(pid, signal.SIGKILL)          # dies at start-up, whatever the speed

    res = run_job(job, retries=1, on_start=kill_first)
    assert res.ok and res.attempts == 2 and len(calls) == 2
    assert res.response.n_states == 4
    log = (job.parent / "stderr.log").read_text()
    assert "attempt 1" in log and "attempt 2" in log


def test_timeout_kills_the_job(oracle):
    [job] = oracle.job_files([triaxial(60)])
    pids = []
    t0 = time.time()
    res = run_job(job, timeout=3.0, retries=0, on_start=pids.append)
    assert time.time() - t0 < 15
    assert not res.ok and res.error.kind == "timeout"
    assert not psutil.pid_exists(pids[0]) or psutil.Process(pids[0]).status() == psutil.STATUS_ZOMBIE


def test_divergence_is_detected_and_retried_with_half_the_time_step(oracle):
    o = YadeUnitCellOracle(CELL, workdir=oracle.workdir, control={"kinetic_ratio_max": 1e-12},
                           retries=1)
    [job] = o.job_files([triaxial(2)])
    res = run_job(job, retries=1)
    assert not res.ok and isinstance(res.error, DivergenceError)
    assert res.error.kind == "diverged" and res.attempts == 2
    assert "kinetic energy exploded" in res.error.message
    assert json.loads(job.read_text())["control"]["dt_safety_factor"] == 0.5


def test_bad_loading_path_file_is_rejected_inside_yade(oracle):
    [job] = oracle.job_files([triaxial(2)])
    d = json.loads((job.parent / "path.json").read_text())
    d["notation"] = "voigt"
    (job.parent / "path.json").write_text(json.dumps(d))
    res = run_job(job, retries=3)
    assert not res.ok and res.error.kind == "spec" and res.attempts == 1    # not retried
    assert "path.json" in res.error.message and "notation" in res.error.message
    assert res.error.returncode == 2
    assert "micro_yade job spec" in res.error.stderr_tail      # YADE's stderr kept
    assert "end of YADE stderr" in str(res.error)


def test_cell_file_of_another_spec_is_rejected(oracle, tmp_path):
    other = YadeUnitCellOracle(dict(CELL, seed=99), workdir=tmp_path, retries=0)
    from micro_yade.jobs import write_job
    job = write_job(tmp_path / "job", "run_path", other.cell, loading_path=triaxial(1),
                    files={"cell": str(oracle.cell_file)},
                    cell_sha256=oracle.cell_info["cell_sha256"])
    res = run_job(job, retries=0)
    assert not res.ok and res.error.kind == "spec"
    assert "another cell spec" in res.error.message


def test_good_results_are_appended_with_their_energies(oracle, tmp_path):
    ds_file = tmp_path / "data.h5"
    MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1)).save(ds_file, "cell")
    results = oracle.results([triaxial(2), triaxial(3)])
    assert all(r.ok for r in results)
    n = append_to_dataset(ds_file, "cell", results, iteration=1)
    assert n == 3 + 4
    ds = load_dataset(ds_file, "cell")
    assert len(ds) == 8 and ds.provenance[-1]["iteration"] == 1
    assert np.array_equal(ds.dissipation[1:4], results[0].response.dissipation)
    assert sorted(set(ds.path_id[1:].tolist())) == [1, 2]


def test_finished_requests_are_read_back_not_rerun(oracle):
    """Content-addressed job folders: an identical request (from any oracle of the same cell, or
    equal on the grid of LoadingPath.quantised) returns the earlier response without running
    YADE; an interrupted one runs again."""
    path = triaxial(2, de=-0.0015)
    first = oracle.results([path, path])           # a repeated path runs once
    assert first[0].job_file == first[1].job_file and first[0].attempts == 1
    again = YadeUnitCellOracle(CELL, workdir=oracle.workdir, retries=0).results([path])[0]
    assert again.ok and again.attempts == 0 and again.job_file == first[0].job_file
    assert np.array_equal(again.response.stress, first[0].response.stress)
    log = (Path(again.job_file).parent / "stderr.log").read_text()
    assert log.count("===== attempt") == 1
    # a path that differs by round-off (a DD solution on another partition) is the same request
    noisy = oracle.results([LoadingPath(path.increments * (1 + 3e-15), path.stress_controlled)])[0]
    assert noisy.ok and noisy.attempts == 0 and noisy.job_file == first[0].job_file
    (Path(again.job_file).parent / "status.json").unlink()      # as after a crash mid-run
    rerun = oracle.results([path])[0]
    assert rerun.ok and rerun.attempts == 1
    assert np.allclose(rerun.response.stress, first[0].response.stress, rtol=1e-6, atol=1e-3)
    other = oracle.results([triaxial(2, de=-0.001)])[0]          # another request, another folder
    assert other.job_file != first[0].job_file
