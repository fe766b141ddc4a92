"""Atomic replacement of a file: write a temporary file next to it, fsync, rename, fsync the folder.

A reader sees the old file or the new one, never a part of either, and a crash at any
moment leaves one of the two (the temporary file left by a crash is named
``.<name>.<pid>.tmp``). Every JSON record, summary and option file of the project goes
through :func:`write_json` (the YADE side, which cannot import ddfenics, has its own twin in
``micro_yade.cell.pathio.write_json``).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def temporary_name(path: Path) -> Path:
    """The temporary file of this process for ``path``."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def fsync_dir(folder: str | os.PathLike) -> None:
    """Make a rename or unlink in ``folder`` durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def replacing(path: str | os.PathLike, *, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path to write; when the block ends without an exception, fsync it,
    give it ``mode`` (if given) and rename it over ``path``. The temporary file is removed
    in any case."""
    path = Path(path)
    tmp = temporary_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: str | os.PathLike, obj: Any, *, default: Callable[[Any], Any] | None = None) -> Path:
    """Write ``obj`` as indented JSON to ``path``, atomically."""
    text = json.dumps(obj, indent=1, default=default)
    with replacing(path) as tmp:
        tmp.write_text(text)
    return Path(path)
