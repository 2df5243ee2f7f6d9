"""Writing HDF5 files on a disk that may fill up, without the crash HDF5 has after ENOSPC.

When a write of HDF5's own file driver fails (ENOSPC), the failure leaves half-closed objects
behind: the dataset whose chunk cache could not be flushed stays in HDF5's table of open
ids, the file's close fails half-way ("Slist already enabled?") and frees the file, and at
exit `H5_term_library` closes that dataset again and dereferences the freed file: a
segmentation fault (exit 139), after the error message, or in the recorder's writer thread
once the episode's objects are garbage-collected.

`GuardedFile` is the file object h5py writes through instead (h5py's `fileobj` driver). Its
first failed write is remembered and, from then on, writes and truncations are kept in
memory and never reach the disk, while HDF5 sees every call succeed and closes the file
normally. The disk then holds what it held when the write failed, as if the process had been
killed at that moment, which the writer's layout already survives (the episode being written
has a name readers ignore until it is whole; benchmarks/bench_kill_writes.py). The caller
raises `DiskFullError` after HDF5 has closed the file.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path


class DiskFullError(OSError):
    """The disk holding PATH is full: `No space left on device: PATH`."""

    def __init__(self, path: str | os.PathLike, detail: str = ""):
        super().__init__(errno.ENOSPC, "No space left on device", str(path))
        self.detail = detail

    def __str__(self) -> str:
        tail = f" ({self.detail})" if self.detail else ""
        return f"No space left on device: {self.filename}{tail}"


def disk_error(e: BaseException, path: str | os.PathLike) -> OSError | None:
    """A one-line OSError for a write that failed for lack of space (or quota), else None.

    Knows the errno of an OSError and the words torch and HDF5 use in their RuntimeErrors."""
    if isinstance(e, DiskFullError):
        return e
    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
        return DiskFullError(path)
    text = str(e)
    if "No space left on device" in text or "errno = 28" in text or "error code: 28" in text:
        return DiskFullError(path)
    return None


class GuardedFile:
    """A binary file for h5py's `fileobj` driver that absorbs writes after the first failure.

    `error` is the first OSError a write, truncate or flush met (None while all went well).
    After it, the unwritten bytes are kept in `_pending` so that HDF5 reads back what it
    believes it wrote.
    """

    def __init__(self, path: str | os.PathLike, mode: str = "r+b"):
        self.path = Path(path)
        self._f = open(path, mode, buffering=0)  # noqa: SIM115 - closed by close()
        self._pos = 0
        self.error: OSError | None = None
        self._pending: dict[int, bytes] = {}  # offset -> bytes not written (after an error)
        self._size: int | None = None  # the file's size as HDF5 sees it, after an error

    # --- the methods h5py's fileobj driver calls -----------------------------------------
    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if whence == os.SEEK_SET:
            self._pos = offset
        elif whence == os.SEEK_CUR:
            self._pos += offset
        else:
            self._pos = self._length() + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buf: bytearray | memoryview) -> int:
        data = self.read(len(buf))
        memoryview(buf).cast("B")[: len(data)] = data
        return len(data)

    def read(self, n: int = -1) -> bytes:
        size = self._length()
        n = size - self._pos if n < 0 else min(n, max(size - self._pos, 0))
        data = bytearray(os.pread(self._f.fileno(), n, self._pos)) if n > 0 else bytearray()
        data.extend(b"\0" * (n - len(data)))
        for off, chunk in self._pending.items():  # what HDF5 wrote after the failure
            lo, hi = max(off, self._pos), min(off + len(chunk), self._pos + n)
            if lo < hi:
                data[lo - self._pos : hi - self._pos] = chunk[lo - off : hi - off]
        self._pos += n
        return bytes(data)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast("B")
        n = len(view)
        if self.error is None:
            done = 0
            try:
                while done < n:
                    done += self._write_at(view[done:], self._pos + done)
            except OSError as e:
                self._fail(e)
                self._keep(self._pos + done, bytes(view[done:]))
        else:
            self._keep(self._pos, bytes(view))
        if self._size is not None:
            self._size = max(self._size, self._pos + n)
        self._pos += n
        return n

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        if self.error is None:
            try:
                return self._f.truncate(size)
            except OSError as e:
                self._fail(e)
        self._size = size
        return size

    def flush(self) -> None:
        if self.error is None:
            try:
                self._f.flush()
            except OSError as e:
                self._fail(e)

    # --- the rest ------------------------------------------------------------------------
    def _write_at(self, data: memoryview, offset: int) -> int:
        """One write to the disk (tests replace it to fill the disk)."""
        return os.pwrite(self._f.fileno(), data, offset)

    def _keep(self, offset: int, data: bytes) -> None:
        self._pending.pop(offset, None)  # re-inserted last: later writes win in read()
        self._pending[offset] = data

    def _fail(self, e: OSError) -> None:
        self._size = os.fstat(self._f.fileno()).st_size
        self.error = e

    def _length(self) -> int:
        return os.fstat(self._f.fileno()).st_size if self._size is None else self._size

    def close(self) -> None:
        self._f.close()
        self._pending.clear()

    def raise_error(self) -> None:
        """Raise DiskFullError (or the write's own OSError) if a write failed."""
        e = self.error
        if e is not None:
            raise disk_error(e, self.path) or OSError(e.errno, e.strerror, str(self.path))
