"""How this package starts MPI: no network listener, nothing left in /dev/shm by a killed process.

The MPICH of the dolfinx wheel uses UCX (ch4:ucx). By default UCX opens a TCP listener on
every network interface (a random port on the external address, and one on 127.0.0.1) in
every process that initialises MPI, serial runs included. :data:`LOCAL_TRANSPORTS` restricts
UCX to the in-process and shared-memory transports (``UCX_TLS=self,sm``): a serial process, a
pool worker and every rank of a single-host ``mpiexec`` run then open no internet socket of
their own, only the two local Unix datagram sockets of the shared-memory transport.
The variables are set with ``os.environ.setdefault`` before MPI initialises (by
``import ddfenics``), so a user who sets them keeps them: a run over several hosts needs a
network transport, e.g. ``UCX_TLS=self,sm,tcp UCX_NET_DEVICES=eth0`` (docs/reliability.md).

MPICH also names a 1 MB shared-memory segment ``/dev/shm/mpich_shm_*`` and removes the name only
in ``MPI_Finalize``, so every killed process used to leave one behind. A process alone in its
MPI world (serial run, pool worker) is the only one that can ever attach it: its name is
removed at once (:func:`unlink_private_segments`); the mapping lives on until the process ends.
Under ``mpiexec`` the other ranks attach the segment by name, and MPICH removes it at the end.

This module imports neither MPI nor dolfinx.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import MutableMapping
from pathlib import Path

#: UCX transports of a host-local MPI: in-process and shared memory, no TCP listener.
LOCAL_TRANSPORTS = {"UCX_TLS": "self,sm"}

SHM_DIR = Path("/dev/shm")
SHM_PREFIX = "mpich_shm_"


def confine_transports(environ: MutableMapping[str, str] = os.environ) -> dict[str, str]:
    """Default :data:`LOCAL_TRANSPORTS` into ``environ`` (values already set win); returns the
    values in force. Effective only before MPI initialises: if mpi4py has started MPI already
    with none of them set, warn."""
    if "mpi4py.MPI" in sys.modules and not any(key in environ for key in LOCAL_TRANSPORTS):
        warnings.warn("MPI was initialised before `import ddfenics`: UCX_TLS=self,sm (docs/reliability.md) "
                      "does not apply and this process may listen on the network", stacklevel=3)
    for key, value in LOCAL_TRANSPORTS.items():
        environ.setdefault(key, value)
    return {key: environ[key] for key in LOCAL_TRANSPORTS}


def mapped_segments(maps: Path = Path("/proc/self/maps")) -> list[Path]:
    """The MPICH shared-memory files this process maps that still have a name."""
    try:
        lines = maps.read_text().splitlines()
    except OSError:
        return []
    fields = (line.split(maxsplit=5) for line in lines)
    names = {Path(f[5]) for f in fields if len(f) == 6 and not f[5].endswith(" (deleted)")}
    return sorted(p for p in names if p.parent == SHM_DIR and p.name.startswith(SHM_PREFIX))


def unlink_private_segments(world_size: int) -> list[Path]:
    """Remove the names of this process's MPICH segments if it is alone in its MPI world
    (``world_size == 1``); returns the names removed."""
    if world_size != 1:
        return []
    removed = []
    for path in mapped_segments():
        try:
            path.unlink()
            removed.append(path)
        except FileNotFoundError:
            pass
    return removed
