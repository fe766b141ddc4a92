"""Atomic in-place modification of a file through a rollback journal.

:class:`JournaledFile` is a binary file object for ``h5py.File(obj, "r+")`` (h5py's
``fileobj`` driver): every write goes to an in-memory copy of the pages it touches, and the
file itself is not changed until :meth:`JournaledFile.commit`, which

1. writes the journal ``<file>.journal``: the original size of the file and the original
   bytes of every page that is about to be overwritten, then a trailer, and fsyncs it;
2. writes the modified pages (and the new tail) in place, truncates to the new size, fsyncs;
3. unlinks the journal and fsyncs the folder: the commit point.

A crash (SIGKILL, power loss) before step 3 leaves a complete journal; :func:`recover` then
writes the original pages back and truncates the file to its original size, so the file is
always either the old one or the new one. A journal without its trailer was interrupted in
step 1, before the file was touched: it is deleted. The cost of a commit is proportional to
the pages written, not to the size of the file; the file keeps its inode, mode, links.

The caller serialises writers and readers (an advisory lock, see :mod:`ddfenics.data.dataset`)
and calls :func:`recover` before reading or modifying the file.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from pathlib import Path

from .atomic import fsync_dir

PAGE = 4096
_MAGIC = b"DDJRNL01"
_TRAILER = struct.Struct("<8sQQI")     # magic, number of pages, original size, crc32 of the records
_RECORD = struct.Struct("<Q")          # page index, then PAGE bytes


def journal_path(path: str | os.PathLike) -> Path:
    """The journal of ``path`` (next to the file itself, not to a symbolic link to it)."""
    real = Path(os.path.realpath(path))
    return real.with_name(real.name + ".journal")


def recover(path: str | os.PathLike) -> bool:
    """Roll back an interrupted commit of ``path``, if its journal says there was one.
    Returns True if the file was restored. The caller holds the writers' lock."""
    jpath = journal_path(path)
    if not jpath.exists():
        return False
    data = jpath.read_bytes()
    restored = False
    if len(data) >= _TRAILER.size:
        magic, n_pages, size, crc = _TRAILER.unpack_from(data, len(data) - _TRAILER.size)
        body = data[: len(data) - _TRAILER.size]
        if magic == _MAGIC and len(body) == n_pages * (_RECORD.size + PAGE) and zlib.crc32(body) == crc:
            with open(os.path.realpath(path), "r+b") as f:
                for k in range(n_pages):
                    off = k * (_RECORD.size + PAGE)
                    (page,) = _RECORD.unpack_from(body, off)
                    f.seek(page * PAGE)
                    f.write(body[off + _RECORD.size: off + _RECORD.size + PAGE][: max(0, size - page * PAGE)])
                f.truncate(size)
                f.flush()
                os.fsync(f.fileno())
            restored = True
    jpath.unlink()
    fsync_dir(jpath.parent)
    return restored


class JournaledFile(io.RawIOBase):
    """A file opened for an atomic modification (see the module docstring)."""

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__()
        self.path = Path(os.path.realpath(path))
        self._base = open(self.path, "rb")
        self._base_size = os.fstat(self._base.fileno()).st_size
        self._base_valid = self._base_size   # the original bytes below this still show (truncate lowers it)
        self._size = self._base_size
        self._pages: dict[int, bytearray] = {}
        self._originals: dict[int, bytes] = {}     # the file's bytes of the pages modified, as read
        self._pos = 0

    # ------------------------------------------------------------------ file protocol
    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        self._pos = base + offset
        return self._pos

    def _original(self, page: int, *, valid: bool = True) -> bytes:
        """The file's own bytes of ``page`` (with ``valid``: only those a truncation left)."""
        start = page * PAGE
        end = min(start + PAGE, self._base_valid if valid else self._base_size)
        if start >= end:
            return b""
        self._base.seek(start)
        return self._base.read(end - start)

    def _page(self, page: int) -> bytearray:
        buf = self._pages.get(page)
        if buf is None:
            buf = bytearray(PAGE)
            old = self._original(page)
            buf[: len(old)] = old
            self._pages[page] = buf
            if page * PAGE < self._base_valid:
                self._originals[page] = old
        return buf

    def readinto(self, b) -> int:
        view = memoryview(b).cast("B")
        n = max(0, min(len(view), self._size - self._pos))
        done = 0
        while done < n:
            page, off = divmod(self._pos + done, PAGE)
            k = min(PAGE - off, n - done)
            buf = self._pages.get(page)
            if buf is None:
                old = self._original(page)[off: off + k]
                view[done: done + len(old)] = old
                view[done + len(old): done + k] = bytes(k - len(old))
            else:
                view[done: done + k] = buf[off: off + k]
            done += k
        self._pos += n
        return n

    def write(self, b) -> int:
        data = memoryview(b).cast("B")
        done = 0
        while done < len(data):
            page, off = divmod(self._pos + done, PAGE)
            k = min(PAGE - off, len(data) - done)
            self._page(page)[off: off + k] = data[done: done + k]
            done += k
        self._pos += len(data)
        self._size = max(self._size, self._pos)
        return len(data)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        self._base_valid = min(self._base_valid, size)
        if size < self._size:
            last = size // PAGE
            for page in [p for p in self._pages if p > last or p * PAGE >= size]:
                del self._pages[page]
            if size % PAGE:
                buf = self._page(last)
                buf[size % PAGE:] = bytes(PAGE - size % PAGE)
        self._size = size
        return size

    def flush(self) -> None:
        """Nothing reaches the file before :meth:`commit`."""

    # ------------------------------------------------------------------ commit
    def commit(self) -> None:
        """Write the modifications to the file atomically (journal, write, fsync, unlink)."""
        jpath = journal_path(self.path)
        lost = range(self._base_valid // PAGE, -(-self._base_size // PAGE))   # cut off by a truncation
        overwritten = sorted({p for p in self._pages if p * PAGE < self._base_size} | set(lost))
        body = bytearray()
        for page in overwritten:
            old = self._originals.get(page)
            if old is None or len(old) < min(PAGE, self._base_size - page * PAGE):
                old = self._original(page, valid=False)
            body += _RECORD.pack(page) + old + bytes(PAGE - len(old))
        with open(jpath, "wb") as j:
            j.write(body)
            j.write(_TRAILER.pack(_MAGIC, len(overwritten), self._base_size, zlib.crc32(body)))
            j.flush()
            os.fsync(j.fileno())
        fsync_dir(jpath.parent)
        with open(self.path, "r+b") as f:
            for page in sorted(self._pages):
                start = page * PAGE
                if start < self._size:
                    f.seek(start)
                    f.write(self._pages[page][: self._size - start])
            f.truncate(self._size)
            f.flush()
            os.fsync(f.fileno())
        jpath.unlink()
        fsync_dir(jpath.parent)

    def close(self) -> None:
        if not self.closed:
            self._base.close()
        super().close()
