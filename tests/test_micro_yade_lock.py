"""The job-folder lock (micro_yade.lock): exclusive across processes, released when its
holder is killed, and a live owner recognised by pid *and* start time (no twin run even when
the flock cannot see the owner; a reused pid is not an owner)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from micro_yade.lock import LOCK_NAME, OWNER_NAME, JobLock, is_alive, process_identity

HOLD = """
import sys, time
from micro_yade.lock import JobLock
lock = JobLock(sys.argv[1])
lock.acquire()
print("held", flush=True)
time.sleep(60)
"""


@pytest.fixture
def holder(tmp_path):
    """A process holding the lock of tmp_path/'job' (killed at the end)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / "job")],
                         stdout=subprocess.PIPE, env=env)
    try:
        assert p.stdout.readline().strip() == b"held"
        yield p
    finally:
        p.kill()
        p.wait()


def test_lock_is_exclusive_across_processes_and_dies_with_its_holder(tmp_path, holder):
    lock = JobLock(tmp_path / "job")
    assert not lock.try_acquire()
    rec = lock.owner()
    assert rec["host"] == socket.gethostname() and rec["processes"][0]["pid"] == holder.pid
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert lock.try_acquire()                 # the kernel released the flock, the record is stale
    assert lock.owner()["processes"][0]["pid"] == os.getpid()
    lock.release()
    assert not (tmp_path / "job" / OWNER_NAME).exists()


def test_live_owner_is_recognised_by_pid_and_start_time(tmp_path):
    """The flock of a folder can be lost (its lock file deleted while a job runs): a record
    naming a live process of this machine still makes the folder busy."""
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        folder = tmp_path / "job"
        folder.mkdir()
        ident = process_identity(sleeper.pid)
        record = {"host": socket.gethostname(), "processes": [ident]}
        (folder / OWNER_NAME).write_text(json.dumps(record))
        lock = JobLock(folder)
        assert is_alive(ident) and not lock.try_acquire()
        # the same pid with another start time is a reused pid: not the owner
        (folder / OWNER_NAME).write_text(json.dumps(
            {"host": socket.gethostname(),
             "processes": [{"pid": sleeper.pid, "start_time": ident["start_time"] - 100}]}))
        assert lock.try_acquire()
        lock.release()
        (folder / OWNER_NAME).write_text(json.dumps(record))
        sleeper.kill()
        sleeper.wait()
        assert not is_alive(ident) and lock.try_acquire()   # a dead owner's record is stale
        lock.release()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_acquire_waits_for_the_holder(tmp_path, holder):
    lock = JobLock(tmp_path / "job")
    t0 = time.time()
    killer = subprocess.Popen([sys.executable, "-c",
                                       f"import os, time; time.sleep(1.5); os.kill({holder.pid}, 9)"])
    lock.acquire(poll=0.1)
    assert time.time() - t0 > 1.0 and lock.held
    lock.release()
    killer.wait()
    assert (tmp_path / "job" / LOCK_NAME).exists()
    assert not psutil.pid_exists(holder.pid) or psutil.Process(holder.pid).status() == psutil.STATUS_ZOMBIE


SCRATCH_HOLDER = """
import time
from pathlib import Path
from micro_yade.runner import new_scratch_folder
print(new_scratch_folder(), flush=True)
time.sleep(60)
"""


def test_scratch_folders_of_dead_owners_are_removed_and_the_others_kept(tmp_path, monkeypatch):
    """Before: every SIGKILL of a campaign host left its in-flight micro-yade-job-* folders in
    the temporary folder for good. A scratch folder is named after the process that made it;
    one of a killed process goes, those of live processes, of other hosts and of other names stay."""
    from micro_yade.runner import SCRATCH_ENV, new_scratch_folder, remove_stale_scratch
    monkeypatch.setenv(SCRATCH_ENV, str(tmp_path))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    procs = [subprocess.Popen([sys.executable, "-c", SCRATCH_HOLDER], stdout=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]
    try:
        killed, alive = (Path(p.stdout.readline().strip()) for p in procs)
        (killed / "job.json").write_text("{}")
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait()
        mine = new_scratch_folder()
        pid, start = killed.name.split("-")[3:5]
        other_host = tmp_path / f"micro-yade-job-{pid}-{start}-not-{socket.gethostname()}-abc123"
        unknown = tmp_path / "micro-yade-job-q1w2e3"            # a name this version does not write
        for d in (other_host, unknown):
            d.mkdir()
        assert killed.parent == alive.parent == mine.parent == tmp_path and killed.exists()
        assert remove_stale_scratch() == [killed]
        assert sorted(tmp_path.iterdir()) == sorted([alive, mine, other_host, unknown])
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert remove_stale_scratch() == [alive]                    # its owner has ended now
