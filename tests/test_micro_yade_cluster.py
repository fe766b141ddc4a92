"""Cluster plumbing without YADE: scheduler addresses, refusals, unreachable schedulers,
TLS with certificates made here, the local cluster that listens nowhere, the SLURM recipe."""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import time
from pathlib import Path

import psutil
import pytest

distributed = pytest.importorskip("distributed")

from micro_yade.cluster import (CONNECT_TIMEOUT_S, add_arguments, close_executor, connect,  # noqa: E402
                                executor_from_args, local_client, scheduler_address)
from micro_yade.errors import ClusterError  # noqa: E402


def listening() -> set[tuple[str, int]]:
    return {(c.laddr.ip, c.laddr.port) for c in psutil.Process().net_connections("inet")
            if c.status == psutil.CONN_LISTEN}


def test_scheduler_addresses(tmp_path):
    assert scheduler_address("tcp://127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    f = tmp_path / "scheduler.json"
    f.write_text(json.dumps({"address": "tls://10.0.0.5:8786", "type": "Scheduler"}))
    assert scheduler_address(str(f)) == "tls://10.0.0.5:8786"
    with pytest.raises(ClusterError, match="nowhere.json"):
        scheduler_address(str(tmp_path / "nowhere.json"))
    f.write_text("{")
    with pytest.raises(ClusterError, match="scheduler file"):
        scheduler_address(str(f))


def test_unencrypted_remote_scheduler_is_refused_unless_insecure():
    with pytest.raises(ClusterError, match=r"refusing an unencrypted connection.*192\.0\.2\.7.*--insecure"):
        connect("tcp://192.0.2.7:8786")
    with pytest.raises(ClusterError, match="certificates"):
        connect("tls://127.0.0.1:8786")


def test_unreachable_scheduler_fails_with_its_address():
    """Nothing listens on the port: a clear error naming the address, within the timeout
    (the default, used by the workflows, is under a minute)."""
    assert CONNECT_TIMEOUT_S <= 60
    t0 = time.time()
    with pytest.raises(ClusterError) as exc:
        connect("tcp://127.0.0.1:9", timeout=2.0)
    assert time.time() - t0 < 15
    assert "tcp://127.0.0.1:9" in str(exc.value) and "could not be reached" in str(exc.value)
    assert exc.value.address == "tcp://127.0.0.1:9"


def test_command_line_defaults_to_local_and_checks_tls_options():
    ap = argparse.ArgumentParser()
    add_arguments(ap)
    assert ap.parse_args(["--dask"]).dask == "local"
    assert ap.parse_args([]).dask is None
    args = ap.parse_args(["--dask", "tcp://127.0.0.1:1", "--tls-cert", "x.pem"])
    with pytest.raises(ClusterError, match="all of --tls-ca-file"):
        executor_from_args(args, 1)


def test_plain_local_cluster_listens_but_ours_does_not():
    """distributed serves /info, /metrics, /health even with dashboard_address=None (the
    probe can fail); --dask local opens no socket at all and still runs tasks."""
    before = listening()
    with distributed.LocalCluster(n_workers=1, processes=False, dashboard_address=None) as c, \
            distributed.Client(c):
        assert listening() - before
    before = listening()
    client = local_client(2)
    try:
        assert client.submit(sum, [1, 2]).result() == 3
        assert client.scheduler.address.startswith("inproc://")
        assert listening() - before == set()
    finally:
        close_executor(client)


def _certificates(folder: Path) -> dict[str, Path]:
    """A self-signed CA and one certificate for 127.0.0.1 signed by it (openssl CLI)."""
    def run(*cmd: str) -> None:
        subprocess.run(["openssl", *cmd], cwd=folder, check=True, capture_output=True)
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
        "-days", "1", "-subj", "/CN=micro-yade-test-ca")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "node.key", "-out", "node.csr",
        "-subj", "/CN=127.0.0.1")
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "node.pem", "-days", "1", "-extfile", "ext.cnf")
    return {"ca": folder / "ca.pem", "cert": folder / "node.pem", "key": folder / "node.key"}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_tls_with_certificates(tmp_path):
    from distributed.security import Security
    c = _certificates(tmp_path)
    server = Security(tls_ca_file=str(c["ca"]), tls_scheduler_cert=str(c["cert"]),
                      tls_scheduler_key=str(c["key"]), tls_worker_cert=str(c["cert"]),
                      tls_worker_key=str(c["key"]), tls_client_cert=str(c["cert"]),
                      tls_client_key=str(c["key"]), require_encryption=True)
    with distributed.LocalCluster(n_workers=1, processes=False, protocol="tls://",
                                  host="127.0.0.1", security=server,
                                  dashboard_address="127.0.0.1:0") as cluster:
        address = cluster.scheduler.address
        assert address.startswith("tls://127.0.0.1:")
        ap = argparse.ArgumentParser()
        add_arguments(ap)
        args = ap.parse_args(["--dask", address, "--tls-ca-file", str(c["ca"]),
                              "--tls-cert", str(c["cert"]), "--tls-key", str(c["key"])])
        client = executor_from_args(args, 1)
        try:
            assert client.submit(sum, [2, 3]).result() == 5
        finally:
            close_executor(client)
        with pytest.raises(ClusterError, match="certificates"):
            connect(address)                                   # no certificates: refused
        other = tmp_path / "other"
        other.mkdir()
        rogue = _certificates(other)                           # signed by another CA
        from micro_yade.cluster import tls_security
        with pytest.raises(ClusterError, match="could not be reached"):
            connect(address, security=tls_security(rogue["ca"], rogue["cert"], rogue["key"]),
                    timeout=3.0)


def test_slurm_job_script_starts_workers_with_the_project_environment():
    pytest.importorskip("dask_jobqueue")
    import sys

    from micro_yade.cluster import slurm_cluster
    from micro_yade.runner import PYTHONPATH_ROOT
    cluster = slurm_cluster(cores=4, memory="8GB", walltime="02:00:00", yade="/usr/bin/yade",
                            interface="lo")
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "#SBATCH -t 02:00:00" in script and "#SBATCH --mem=" in script
    assert f"export PYTHONPATH={PYTHONPATH_ROOT}" in script
    assert "export OMP_NUM_THREADS=1" in script and "export MICRO_YADE_YADE=/usr/bin/yade" in script
    worker = [ln for ln in script.splitlines() if "distributed.cli.dask_worker" in ln]
    assert len(worker) == 1 and worker[0].startswith(sys.executable)
    assert "--nthreads 1" in worker[0] and "--nworkers 4" in worker[0]
    assert "--local-directory $TMPDIR" in worker[0]


WORKFLOWS = Path(__file__).resolve().parents[1] / "workflows"


def _workflow(name: str, *args: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    import os
    import sys
    env = dict(os.environ, PYTHONPATH=str(WORKFLOWS.parent), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(WORKFLOWS / name), "--out", str(tmp_path / "o"),
                           *args], capture_output=True, text=True, env=env, timeout=120)


def test_workflow_refuses_an_unencrypted_remote_scheduler(tmp_path):
    r = _workflow("calibrate_unit_cell.py", "--dask", "tcp://192.0.2.7:8786", tmp_path=tmp_path)
    assert r.returncode != 0 and "--insecure" in r.stderr and "192.0.2.7" in r.stderr
    assert "Traceback" not in r.stderr


def test_workflow_with_an_unreachable_scheduler_fails_within_its_timeout(tmp_path):
    """The default wait is CONNECT_TIMEOUT_S (under a minute: test_unreachable_scheduler_fails_with_its_address);
    ``--dask-timeout`` shortens it, and a bad value is refused by the parser."""
    t0 = time.time()
    r = _workflow("calibrate_unit_cell.py", "--dask", "tcp://127.0.0.1:9", "--dask-timeout", "2", tmp_path=tmp_path)
    assert time.time() - t0 < 30
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "tcp://127.0.0.1:9" in r.stderr and "could not be reached within 2 s" in r.stderr, r.stderr
    bad = _workflow("calibrate_unit_cell.py", "--dask", "tcp://127.0.0.1:9", "--dask-timeout", "0", tmp_path=tmp_path)
    assert bad.returncode == 2 and "positive number of seconds" in bad.stderr


def test_a_worker_with_other_cell_code_refuses_the_job():
    from micro_yade.runner import execute
    bundle = {"spec": {"task": "prepare"}, "inputs": {}, "code": "0" * 64}
    out = execute(bundle, None, 10.0)
    assert out["returncode"] is None and "other unit-cell code" in out["error"]
    assert out["files"] == {}
