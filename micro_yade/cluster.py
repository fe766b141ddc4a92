"""Dask clusters for unit-cell campaigns: a scheduler address, a local cluster that listens
nowhere, a workstation pool started from the command line, a SLURM recipe.

* :func:`connect` returns a ``distributed.Client`` of a running scheduler given as
  ``tcp://host:port``, ``tls://host:port`` or the path of a scheduler file. A scheduler that
  does not answer within ``timeout`` (20 s) raises :class:`~micro_yade.errors.ClusterError`
  naming the address. An unencrypted (``tcp://``) connection to a scheduler that is not on
  this machine's loopback interface is refused unless ``insecure=True``: anyone who can
  reach an unauthenticated scheduler can run code on its workers. ``tls://`` needs a
  :class:`distributed.security.Security` with certificates (:func:`tls_security`).
* :func:`local_client` is ``--dask local``: a Dask cluster of threads in this process
  (in-process transport), with no HTTP server (no dashboard, no ``/info``, ``/metrics`` or
  ``/health``): it opens no listening socket at all.
* :func:`cli_cluster` starts ``dask scheduler`` and ``dask worker`` processes on
  127.0.0.1 (a workstation pool, and the real cluster of the tests and benchmarks), and
  kills them at the end.
* :func:`slurm_cluster` is the dask-jobqueue recipe for SLURM (docs/micro_yade.md).
* :func:`add_arguments` / :func:`executor_from_args` / :func:`close_executor` are the
  command-line plumbing of the workflows (``--dask ADDRESS``, ``--dask-timeout S``,
  ``--insecure``, ``--tls-*``).
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ClusterError
from .runner import PYTHONPATH_ROOT, kill_group

#: Seconds allowed to reach a scheduler.
CONNECT_TIMEOUT_S = 20.0
#: Dask configuration that empties the HTTP routes of schedulers and workers we start.
NO_HTTP_ROUTES = {"DASK_DISTRIBUTED__SCHEDULER__HTTP__ROUTES": "[]",
                  "DASK_DISTRIBUTED__WORKER__HTTP__ROUTES": "[]"}


def scheduler_address(address: str) -> str:
    """``tcp://host:port`` or ``tls://host:port`` from an address or a scheduler file."""
    if address.startswith(("tcp://", "tls://")):
        return address
    path = Path(address)
    if path.is_file():
        try:
            found = json.loads(path.read_text())["address"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ClusterError(f"scheduler file {address}: cannot read a scheduler address "
                               f"from it ({exc})", address) from exc
        return scheduler_address(found) if isinstance(found, str) else found
    raise ClusterError(f"--dask {address!r}: expected 'local', tcp://HOST:PORT, "
                       f"tls://HOST:PORT or the path of an existing scheduler file", address)


def is_loopback(host: str) -> bool:
    """True if every address ``host`` resolves to is a loopback address."""
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback
                               for i in infos)


def _host(address: str) -> str:
    rest = address.split("://", 1)[1]
    host = rest.rsplit(":", 1)[0] if rest.count(":") == 1 or rest.startswith("[") else rest
    return host.strip("[]")


def tls_security(ca_file: str | os.PathLike, cert: str | os.PathLike,
                 key: str | os.PathLike) -> Any:
    """A ``distributed.security.Security`` for a client with certificates, TLS required."""
    from distributed.security import Security
    for name, f in (("CA file", ca_file), ("certificate", cert), ("key", key)):
        if not Path(f).is_file():
            raise ClusterError(f"TLS {name} {f} does not exist")
    return Security(tls_ca_file=str(ca_file), tls_client_cert=str(cert),
                    tls_client_key=str(key), require_encryption=True)


def connect(address: str, *, security: Any = None, insecure: bool = False,
            timeout: float = CONNECT_TIMEOUT_S) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address`` (see the module docstring).

    Raises :class:`~micro_yade.errors.ClusterError`: address not understood, ``tcp://`` to
    a non-loopback host without ``insecure``, ``tls://`` without ``security``, or no answer
    within ``timeout`` seconds.
    """
    from distributed import Client
    addr = scheduler_address(address)
    scheme, host = addr.split("://", 1)[0], _host(addr)
    if scheme == "tcp" and not insecure and not is_loopback(host):
        raise ClusterError(
            f"refusing an unencrypted connection to the Dask scheduler at {addr}: it is not "
            f"on this machine's loopback interface, and anyone who reaches an "
            f"unauthenticated scheduler runs code on its workers. Use tls:// with "
            f"certificates (--tls-ca-file, --tls-cert, --tls-key; docs/micro_yade.md), or "
            f"pass --insecure on a network you trust", addr)
    if scheme == "tls" and security is None:
        raise ClusterError(f"the Dask scheduler at {addr} uses TLS: give the certificates "
                           f"(--tls-ca-file, --tls-cert, --tls-key)", addr)
    try:
        return Client(addr, security=security, timeout=timeout, set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - whatever answered, it is not a usable scheduler
        raise ClusterError(f"the Dask scheduler at {addr} could not be reached within "
                           f"{timeout:g} s: {type(exc).__name__}: {exc}", addr) from exc


def _quiet(cls: type) -> type:
    """A Dask server class that starts no HTTP server (distributed always starts one, even
    with dashboard=False and no routes)."""

    from distributed.http.routing import RoutingApplication

    def start_http_server(self: Any, routes: Any, dashboard_address: Any, default_port: int = 0,
                          ssl_options: Any = None) -> None:
        self.http_application = RoutingApplication([])       # routes nothing, serves nowhere
        self.http_server = None

    return type(f"Quiet{cls.__name__}", (cls,), {"start_http_server": start_http_server})


def local_client(n_workers: int) -> Any:
    """``--dask local``: a Dask cluster of ``n_workers`` one-thread workers in this process,
    in-process transport, no HTTP server; nothing listens. :func:`close_executor` closes it."""
    import logging

    from distributed import Client, Scheduler, SpecCluster, Worker
    opts = {"protocol": "inproc://", "dashboard": False, "dashboard_address": None}
    worker = {"cls": _quiet(Worker), "options": {**opts, "nthreads": 1, "memory_limit": 0}}
    cluster = SpecCluster(scheduler={"cls": _quiet(Scheduler), "options": opts},
                          workers={i: worker for i in range(n_workers)},
                          silence_logs=logging.ERROR)
    return Client(cluster, set_as_default=False)


def close_executor(executor: Any) -> None:
    """Close an executor opened by :func:`executor_from_args` (and its local cluster)."""
    if isinstance(executor, Executor):
        executor.shutdown(wait=True)
        return
    cluster = getattr(executor, "cluster", None)
    executor.close()
    if cluster is not None:
        cluster.close()


# ---------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--dask [ADDRESS]``, ``--dask-timeout S``, ``--insecure`` and ``--tls-ca-file/--tls-cert/--tls-key``."""
    g = parser.add_argument_group("unit-cell cluster (docs/micro_yade.md, 'Running on a cluster')")
    g.add_argument("--dask", nargs="?", const="local", metavar="ADDRESS",
                   help="run the unit-cell jobs on Dask: 'local' (the default without ADDRESS; "
                        "threads of this process, nothing listens), tcp://HOST:PORT, "
                        "tls://HOST:PORT or a scheduler file")
    g.add_argument("--dask-timeout", type=_positive_seconds, default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"seconds to wait for the scheduler at ADDRESS (default {CONNECT_TIMEOUT_S:g})")
    g.add_argument("--insecure", action="store_true",
                   help="allow an unencrypted tcp:// scheduler that is not on this machine")
    g.add_argument("--tls-ca-file", help="TLS: certificate of the authority that signed the "
                                         "scheduler's and workers' certificates")
    g.add_argument("--tls-cert", help="TLS: this client's certificate")
    g.add_argument("--tls-key", help="TLS: this client's private key")


def executor_from_args(args: argparse.Namespace, workers: int) -> Any:
    """The campaign executor of the command line: a local pool of ``workers`` jobs, a local
    Dask cluster, or a client of the scheduler at ``--dask``."""
    from .campaign import default_executor
    if args.dask is None:
        return default_executor(workers)
    if args.dask == "local":
        return local_client(workers)
    tls = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if any(tls) and not all(tls):
        raise ClusterError("TLS needs all of --tls-ca-file, --tls-cert and --tls-key")
    security = tls_security(*tls) if all(tls) else None
    return connect(args.dask, security=security, insecure=args.insecure,
                   timeout=getattr(args, "dask_timeout", CONNECT_TIMEOUT_S))


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return value


# ---------------------------------------------------------------------- CLI clusters
@dataclass
class CliCluster:
    """A scheduler and workers started as ``dask`` command-line processes."""

    address: str
    scheduler_file: Path
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def processes(self) -> list[subprocess.Popen[bytes]]:
        return [self.scheduler, *self.workers]


def cluster_environment() -> dict[str, str]:
    """Environment of the scheduler and workers we start: this project first on the path,
    one thread per job, no HTTP routes."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(PYTHONPATH_ROOT)] + [
        p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env["OMP_NUM_THREADS"] = "1"
    env.update(NO_HTTP_ROUTES)
    return env


@contextlib.contextmanager
def cli_cluster(folder: str | os.PathLike, n_workers: int = 2, *,
                timeout: float = 60.0) -> Iterator[CliCluster]:
    """Start ``dask scheduler`` and ``n_workers`` ``dask worker`` processes (one thread each,
    TCP on 127.0.0.1, each with its own ``--local-directory`` under ``folder``) and yield
    them; every process (and its children) is killed at the end, also on errors."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    env = cluster_environment()
    sched_file = folder / "scheduler.json"
    sched_file.unlink(missing_ok=True)
    log = open(folder / "cluster.log", "ab")
    common = ["--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0"]
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", *common,
                              "--port", "0", "--no-dashboard", "--scheduler-file",
                              str(sched_file)], env=env, stdout=log, stderr=log,
                             stdin=subprocess.DEVNULL, start_new_session=True)
    cluster = CliCluster("", sched_file, sched)
    try:
        t0 = time.monotonic()
        while not sched_file.exists():
            if sched.poll() is not None or time.monotonic() - t0 > timeout:
                raise ClusterError(f"dask scheduler did not start (see {folder / 'cluster.log'})")
            time.sleep(0.1)
        time.sleep(0.1)
        cluster.address = scheduler_address(str(sched_file))
        for i in range(n_workers):
            local = folder / f"worker-{i}"
            local.mkdir(exist_ok=True)
            cluster.workers.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", cluster.address, *common,
                 "--nthreads", "1", "--nworkers", "1", "--name", f"w{i}", "--memory-limit", "0",
                 "--no-dashboard", "--local-directory", str(local), "--death-timeout", "60"],
                env=env, stdout=log, stderr=log, stdin=subprocess.DEVNULL,
                start_new_session=True))
        yield cluster
    finally:
        for p in reversed(cluster.processes()):
            kill_group(p)
        log.close()


# ---------------------------------------------------------------------- SLURM
def slurm_cluster(*, cores: int = 8, memory: str = "16GB", walltime: str = "04:00:00",
                  yade: str = "/usr/bin/yade", python: str | None = None,
                  security: Any = None, interface: str | None = None,
                  local_directory: str = "$TMPDIR", queue: str | None = None,
                  account: str | None = None, **kwargs: Any) -> Any:
    """A ``dask_jobqueue.SLURMCluster`` for unit-cell jobs: each SLURM job runs ``cores``
    one-thread Dask workers (YADE jobs are single-threaded), with ``memory`` and
    ``walltime``, this project's Python (``python``, default the running one) and code on
    the workers' path, YADE at ``yade``, one OpenMP thread, and scratch job folders in
    ``local_directory`` (node-local disk). With ``security`` (TLS certificates) the
    scheduler and workers talk TLS. Scale it with ``cluster.scale(jobs=N)`` and pass
    ``distributed.Client(cluster)`` as the executor."""
    from dask_jobqueue import SLURMCluster
    prologue = [f"export PYTHONPATH={PYTHONPATH_ROOT}${{PYTHONPATH:+:$PYTHONPATH}}",
                "export OMP_NUM_THREADS=1", f"export MICRO_YADE_YADE={yade}",
                *(f"export {k}='{v}'" for k, v in NO_HTTP_ROUTES.items())]
    return SLURMCluster(cores=cores, processes=cores, memory=memory, walltime=walltime,
                        python=python or sys.executable, job_script_prologue=prologue,
                        local_directory=local_directory, queue=queue, account=account,
                        interface=interface, security=security,
                        protocol="tls://" if security is not None else None,
                        worker_extra_args=["--dashboard-address", "127.0.0.1:0"],
                        scheduler_options={"dashboard_address": "127.0.0.1:0"}, **kwargs)
