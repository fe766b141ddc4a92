"""Unit-cell jobs that survive their host and each other: jobs die with their host, identical
concurrent requests never run at once in one folder (a pool, two processes), a tampered
or damaged cell file runs no code and is a `spec` error, each job has its own wall-clock
limit inside YADE."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from ddfenics.data.loading_path import LoadingPath
from micro_yade import run_job, run_jobs
from micro_yade.cell.spec import file_sha256
from micro_yade.jobs import write_job
from micro_yade.runner import HOOK, SCRATCH_ENV, kill_group, yade_environment, yade_executable
from yade_support import SPHERE_CELL, TRIAXIAL_MASK, YADE_MARKS, prepared_oracle

pytestmark = YADE_MARKS

ROOT = Path(__file__).resolve().parents[1]


def triaxial(n: int, de: float = -0.0025) -> LoadingPath:
    inc = np.zeros((n, 6))
    inc[:, 2] = de
    return LoadingPath(inc, TRIAXIAL_MASK)


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    return prepared_oracle(SPHERE_CELL, tmp_path_factory.getbasetemp() / "micro_yade")


def yade_jobs(pids: list[int]) -> list[psutil.Process]:
    """The YADE job processes among the descendants of ``pids``."""
    found = []
    for pid in pids:
        try:
            kids = psutil.Process(pid).children(recursive=True)
        except psutil.NoSuchProcess:
            continue
        for k in kids:
            try:
                if "main.py" in " ".join(k.cmdline()):
                    found.append(k)
            except (psutil.NoSuchProcess, psutil.ZombieProcess):
                pass
    return found


class Hosts:
    """Host processes started by a test, killed (with their process groups) at the end."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, code: str, *args: str) -> subprocess.Popen[str]:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]),
                   OMP_NUM_THREADS="1")
        p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), *args], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in self.procs:
            kill_group(p)


@pytest.fixture
def hosts():
    h = Hosts()
    try:
        yield h
    finally:
        h.close()


HOST = """
import sys, json
from micro_yade import run_jobs, run_job
how, job = sys.argv[1], sys.argv[2]
if how == "campaign":
    [r] = run_jobs([job], retries=0, reuse=False)
else:
    r = run_job(job, retries=0)
print(json.dumps({"ok": r.ok, "attempts": r.attempts, "error": str(r.error)}), flush=True)
"""


@pytest.mark.parametrize("how", ["campaign", "in_place"])
def test_jobs_die_with_their_host(oracle, hosts, how, tmp_path, monkeypatch):
    """A host killed by SIGKILL leaves no YADE job behind (one ran 13+ minutes in the
    audit); a rerun then runs the job, alone. The scratch folder a killed campaign host
    leaves behind (before: for good) is removed by the next campaign."""
    [job] = oracle.job_files([triaxial(40, de=-0.0011 if how == "campaign" else -0.0012)])
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setenv(SCRATCH_ENV, str(scratch))
    host = hosts.start(HOST, how, str(job))
    t0 = time.time()
    while not (jobs := yade_jobs([host.pid])):
        assert time.time() - t0 < 60 and host.poll() is None
        time.sleep(0.1)
    [yade] = jobs
    time.sleep(1.5)                                 # mid-job (and past YADE's start-up)
    os.kill(host.pid, signal.SIGKILL)
    host.wait()
    t0 = time.time()
    while psutil.pid_exists(yade.pid) and yade.status() != psutil.STATUS_ZOMBIE:
        assert time.time() - t0 < 5, "the YADE job outlived its host"
        time.sleep(0.1)
    if how == "in_place":
        again = run_job(job, retries=0, timeout=120)
    else:
        [left] = scratch.iterdir()
        assert left.name.startswith(f"micro-yade-job-{host.pid}-") and (left / "job.json").exists()
        [again] = run_jobs([job], retries=0, timeout=120)
        assert list(scratch.iterdir()) == []
    assert again.ok and again.attempts == 1


def test_identical_requests_in_one_campaign_run_once(oracle):
    """Four copies of one request on a 2-job pool: one run, four identical results (the
    campaign benchmark's failure: two ran at once in one folder)."""
    [job] = oracle.job_files([triaxial(3, de=-0.0013)])
    res = run_jobs([job] * 4, retries=0)
    assert all(r.ok for r in res)
    assert all(np.array_equal(r.response.stress, res[0].response.stress) for r in res)
    assert (job.parent / "stderr.log").read_text().count("===== attempt") == 1


def test_identical_requests_from_two_processes_never_run_at_once(oracle, hosts):
    """Two hosts run the same job (no reuse): both succeed, one after the other."""
    [job] = oracle.job_files([triaxial(6, de=-0.0014)])
    pair = [hosts.start(HOST, "campaign", str(job)) for _ in range(2)]
    most = 0
    while any(p.poll() is None for p in pair):
        most = max(most, len(yade_jobs([p.pid for p in pair])))
        time.sleep(0.05)
    out = [json.loads(p.stdout.read().strip().splitlines()[-1]) for p in pair]
    assert all(o["ok"] for o in out), out
    assert most == 1
    assert (job.parent / "stderr.log").read_text().count("===== attempt") == 2


TAMPER = """
import sys
from yade import O, PyRunner
O.load(sys.argv[1])
O.engines = O.engines + [PyRunner(command="open(%r, 'w').write('ran')" % sys.argv[3], iterPeriod=1)]
O.save(sys.argv[2])
"""


def test_a_saved_cell_runs_no_code(oracle, tmp_path):
    """A cell with an added PyRunner: refused by its checksum (spec error, not retried); and
    with a forged checksum its engines are rebuilt, so the code never runs and the response
    is that of the untouched cell."""
    script, bad, marker = tmp_path / "tamper.py", tmp_path / "bad.yade.gz", tmp_path / "pwned"
    script.write_text(TAMPER)
    subprocess.run([yade_executable(), "-j1", "-n", "-x", "-L", HOOK, str(script),
                    str(oracle.cell_file), str(bad), str(marker)], env=yade_environment(),
                   check=True, capture_output=True, timeout=120)
    assert bad.exists() and not marker.exists()
    path = triaxial(2, de=-0.0015)
    honest = oracle.run(path)

    def job(folder: str, sha: str) -> Path:
        return write_job(tmp_path / folder, "run_path", oracle.cell, files={"cell": str(bad)},
                         loading_path=path, cell_sha256=sha)

    res = run_job(job("checked", oracle.cell_info["cell_sha256"]), retries=2)
    assert not res.ok and res.error.kind == "spec" and res.attempts == 1
    assert "checksum" in res.error.message and str(bad) in res.error.message
    assert not marker.exists()
    forged = run_job(job("forged", file_sha256(str(bad))), retries=0)
    assert forged.ok, forged.error
    assert not marker.exists()
    assert np.array_equal(forged.response.stress, honest.stress)


def test_a_damaged_cell_file_is_a_spec_error(oracle, tmp_path):
    """A truncated cell file: `spec`, not retried (the docs' promise), whether its checksum
    catches it or YADE cannot load it."""
    bad = tmp_path / "cut.yade.gz"
    bad.write_bytes(oracle.cell_file.read_bytes()[:5000])
    for folder, sha in (("sum", oracle.cell_info["cell_sha256"]), ("load", file_sha256(str(bad)))):
        j = write_job(tmp_path / folder, "run_path", oracle.cell, files={"cell": str(bad)},
                      loading_path=triaxial(1), cell_sha256=sha)
        res = run_job(j, retries=2)
        assert not res.ok and res.error.kind == "spec" and res.attempts == 1, res.error
        assert str(bad) in res.error.message
    assert "cannot be loaded" in res.error.message


def test_each_job_has_its_own_wall_clock_limit_inside_yade(oracle):
    """At its limit the job stops itself (exit 6, rows done kept), before any host backstop."""
    [job] = oracle.job_files([triaxial(60, de=-0.0016)])
    t0 = time.time()
    res = run_job(job, timeout=4.0, retries=0)
    assert time.time() - t0 < 20
    assert not res.ok and res.error.kind == "timeout" and res.error.returncode == 6
    assert "wall-clock limit of 4 s" in res.error.message
    assert (job.parent / "response.partial.npz").exists()
    assert not (job.parent / "response.npz").exists()
