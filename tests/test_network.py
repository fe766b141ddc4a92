"""What our processes open: no listening socket, no shared-memory file left by a killed process
(docs/reliability.md, "What listens")."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

#: run in a fresh interpreter: import as a user would, start MPI, report the listening sockets
_REPORT = """
import json, os, psutil
{imports}
from mpi4py import MPI
def listening(p):
    return sorted(f"{{c.laddr.ip}}:{{c.laddr.port}}" for c in p.net_connections("inet") if c.status == psutil.CONN_LISTEN)
me = psutil.Process()
launcher = sorted({{a for q in me.parents() if q.name().startswith("mpiexec") for a in listening(q)}})
shm = sorted(l.split()[-1] for l in open("/proc/self/maps") if "/dev/shm/mpich_shm_" in l and "(deleted)" not in l)
# every socket: family, type, bound to an abstract name (laddr "@..."), connected (a peer address)
sockets = sorted([c.family.name, c.type.name, str(c.laddr).startswith("@"), bool(c.raddr)]
                 for c in me.net_connections("all"))
print(json.dumps({{"rank": MPI.COMM_WORLD.rank, "listen": listening(me), "launcher": launcher, "shm": shm,
                  "ucx_tls": os.environ.get("UCX_TLS"), "sockets": sockets}}), flush=True)
"""


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment of a user who never heard of UCX."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("UCX_")}
    return env | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"} | extra


def _report(imports: str, launcher: list[str] = (), env: dict | None = None) -> list[dict]:
    code = _REPORT.format(imports=imports)
    p = subprocess.run([*launcher, sys.executable, "-c", code], env=env or _clean_env(), capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    # ranks write concurrently: their lines may interleave without a newline between reports
    reports, text, dec = [], p.stdout, json.JSONDecoder()
    pos = text.find("{")
    while pos >= 0:
        report, end = dec.raw_decode(text, pos)
        reports.append(report)
        pos = text.find("{", end)
    return sorted(reports, key=lambda r: r["rank"])


def test_import_ddfenics_opens_no_listener():
    """Serial: `import ddfenics` then MPI: no LISTEN socket at all (before: one on the external
    address and one on 127.0.0.1), and no named MPICH segment in /dev/shm."""
    (r,) = _report("import ddfenics")
    assert r["listen"] == [] and r["ucx_tls"] == "self,sm"
    assert r["shm"] == []
    # what it does hold (docs/reliability.md): the two local datagram sockets of UCX's shared-memory
    # transport, bound to abstract names and unconnected; no internet socket of any kind
    assert r["sockets"] == [["AF_UNIX", "SOCK_DGRAM", True, False]] * 2


def test_micro_yade_host_side_opens_no_listener():
    """The host half of micro_yade (imported by pool and Dask workers) goes through ddfenics."""
    (r,) = _report("import micro_yade.campaign")
    assert r["listen"] == []


def test_user_setting_wins():
    """UCX_TLS set by the user is kept (setdefault): with TCP allowed, UCX listens again,
    here on the loopback device only."""
    (r,) = _report("import ddfenics", env=_clean_env(UCX_TLS="self,sm,tcp", UCX_NET_DEVICES="lo"))
    assert r["ucx_tls"] == "self,sm,tcp"
    assert r["listen"] and all(a.startswith("127.0.0.1:") for a in r["listen"])


def test_mpi_first_goes_through_ddfenics():
    """A script that starts MPI before it imports ddfenics: the environment's startup hook
    (ddfenics_startup) imports ddfenics first, so MPI starts with no listener all the same."""
    (r,) = _report("")
    assert r["listen"] == [] and r["ucx_tls"] == "self,sm"
    assert r["sockets"] == [["AF_UNIX", "SOCK_DGRAM", True, False]] * 2


def test_mpi_started_first_is_warned_about():
    """Without the startup hook (DDFENICS_STARTUP=0, or another environment)."""
    p = subprocess.run([sys.executable, "-W", "error", "-c", "from mpi4py import MPI\nimport ddfenics"],
                       env=_clean_env(DDFENICS_STARTUP="0"), capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "MPI was initialised before `import ddfenics`" in p.stderr


_POOL = """
import json, os, psutil
from micro_yade.campaign import default_executor
from micro_yade.jobs import yade_environment
with default_executor(1) as ex:
    ex.submit(yade_environment).result()          # the worker imports micro_yade.jobs -> ddfenics
    pid = ex.submit(os.getpid).result()
    listen = [c.laddr for c in psutil.Process(pid).net_connections("inet") if c.status == psutil.CONN_LISTEN]
    print(json.dumps({"pid": pid, "listen": listen}))
"""


def test_spawn_pool_worker_opens_no_listener():
    p = subprocess.run([sys.executable, "-c", _POOL], env=_clean_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.splitlines()[-1])
    assert r["pid"] != os.getpid() and r["listen"] == []


def test_killed_process_leaves_no_shared_memory_file():
    """SIGKILL a serial process that imported ddfenics: nothing of it is left in /dev/shm
    (before: a 1 MB /dev/shm/mpich_shm_<pid>_0 per killed process)."""
    code = "import ddfenics, sys, time; print('up', flush=True); time.sleep(60)"
    p = subprocess.Popen([sys.executable, "-c", code], env=_clean_env(), stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "up"
        name = f"mpich_shm_{p.pid:x}_"
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        p.kill()
    assert not [f for f in os.listdir("/dev/shm") if f.startswith(name)]


@pytest.mark.mpi
def test_two_ranks_open_no_listener_of_their_own():
    """`mpiexec.gforker -n 2` (single host): no socket in any rank. With Hydra's `mpiexec -n 2`
    the only listening socket a rank holds is the launcher's own control port, inherited from
    mpiexec (which listens on all interfaces whatever HYDRA_IFACE or -localhost say)."""
    gforker, hydra = BIN / "mpiexec.gforker", BIN / "mpiexec"
    if not (gforker.exists() and hydra.exists()):
        pytest.skip("the mpich wheel's launchers are missing")
    ranks = _report("import ddfenics", [str(gforker), "-n", "2"])
    assert [r["rank"] for r in ranks] == [0, 1]
    assert all(r["listen"] == [] for r in ranks)
    for r in ranks:   # UCX's two datagram sockets, and unnamed stream sockets to the launcher (PMI)
        assert [s for s in r["sockets"] if s[1] == "SOCK_DGRAM"] == [["AF_UNIX", "SOCK_DGRAM", True, False]] * 2
        assert {tuple(s) for s in r["sockets"] if s[1] != "SOCK_DGRAM"} <= {("AF_UNIX", "SOCK_STREAM", False, False)}
    ranks = _report("import ddfenics", [str(hydra), "-n", "2"])
    assert [r["rank"] for r in ranks] == [0, 1]
    for r in ranks:
        assert r["launcher"] and set(r["listen"]) <= set(r["launcher"]), r
