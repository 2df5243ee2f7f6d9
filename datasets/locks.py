"""Who may write a demo file, and when a reader may look: POSIX record locks on a lock file
beside it, `.<file>.dqfd-lock` (`demos.h5` -> `.demos.h5.dqfd-lock`).

A writer (`DemoWriter`, and every importer and `merge` through it or `WriterLock`) holds an
exclusive lock on byte 0 of the lock file from before it looks at the demo file (so before it
creates one) to `close()`, so a second process that tries to write to the same file, existing
or not yet, is refused at once, and the lock file holds its pid for the message. A lock file
starts with LOCK_MAGIC: a file at that name that does not is someone else's, and a writer
refuses to touch it (LockCollisionError) rather than overwrite it. While it writes an
episode it also holds byte 1 exclusively; a reader (`DemoFile`) holds byte 1 shared while it
is open, so it waits for the episode being written to be finished, and a writer waits (a
bounded time) for open readers.
Locks are per process: writers and readers in one process never wait for each other, and the
kernel drops every lock of a process that dies, so a crash leaves no stale lock (the lock file
itself is removed by the last writer that closes cleanly). Where `fcntl` is missing
(Windows) nothing is locked.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

SESSION, WRITE = 0, 1  # the bytes of the lock file that stand for "a writer" and "writing now"
READ_WAIT_S = 60.0  # how long a reader waits for an episode being written
WRITE_WAIT_S = 30.0  # how long a writer waits for readers before it writes anyway
POLL_S = 0.05


LOCK_MAGIC = b"dqfd-lock\n"  # the first line of every lock file; the writer's pid follows


class FileBusyError(ValueError):
    """Another process is writing to the demo file."""


class LockCollisionError(FileBusyError):
    """Something that is not a dqfd lock file is where the demo file's lock file goes."""


def lock_path(path: str | os.PathLike) -> Path:
    """The lock file of a demo file: `demos.h5` -> `.demos.h5.dqfd-lock` (hidden, and a name
    no demo file of this tool has)."""
    p = Path(path)
    return p.with_name(f".{p.name}.dqfd-lock")


def _ours(fd: int) -> bool:
    """Whether an open file is a lock file of this tool (or still empty: one being created)."""
    head = os.pread(fd, len(LOCK_MAGIC), 0)
    return head == b"" or head == LOCK_MAGIC


def foreign_lock(path: str | os.PathLike) -> str | None:
    """Why the lock file of demo file `path` cannot be used (its name is taken by something
    that is not a dqfd lock file), in words that leave `path` out; or None."""
    lp = lock_path(path)
    try:
        fd = os.open(lp, os.O_RDONLY)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except IsADirectoryError:
        return _collision_reason(lp)
    except OSError:
        return None  # cannot be read: no lock is taken there (see WriterLock)
    try:
        return None if _ours(fd) else _collision_reason(lp)
    finally:
        os.close(fd)


def _collision_reason(lp: Path) -> str:
    return (
        f"{lp} is where its lock file goes, and it is not one (a file of yours?); move it "
        "away, or write to another file"
    )


class _Entry:
    """This process's one open descriptor of a lock file, and how many of its objects use it.

    POSIX drops all of a process's locks on a file when any descriptor of it is closed, so a
    process keeps exactly one per lock file, and sets the kernel's lock on a byte from counts.
    """

    def __init__(self, path: Path, fd: int, writable: bool):
        self.path, self.fd, self.writable = path, fd, writable
        self.users = 0
        self.sessions = 0  # writers in this process
        self.writes = 0  # episodes being written by this process
        self.reads = 0  # readers open in this process


_entries: dict[str, _Entry] = {}
_mutex = threading.RLock()


def _lock(fd: int, byte: int, kind: int, wait_s: float) -> bool:
    """Set the kernel lock `kind` (LOCK_EX, LOCK_SH, LOCK_UN) on one byte, retrying up to
    `wait_s` seconds; False when another process still holds a conflicting lock."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.lockf(fd, kind | (fcntl.LOCK_NB if kind != fcntl.LOCK_UN else 0), 1, byte)
            return True
        except (BlockingIOError, PermissionError):
            if time.monotonic() >= deadline:
                return False
            time.sleep(POLL_S)


def _open(path: Path, create: bool) -> _Entry | None:
    """This process's entry for a lock file, opened (and created) when needed."""
    key = str(path.absolute())
    entry = _entries.get(key)
    if entry is not None:
        return entry
    while True:
        flags = os.O_RDWR | (os.O_CREAT if create else 0)
        try:
            fd, writable = os.open(path, flags, 0o644), True
        except (FileNotFoundError, NotADirectoryError):
            return None
        except PermissionError:
            if create:
                return None  # a folder we cannot write in: no lock (the write will fail anyway)
            try:
                fd, writable = os.open(path, os.O_RDONLY), False
            except OSError:
                return None
        except IsADirectoryError:
            raise _Foreign from None
        try:
            ours = _ours(fd)
        except OSError:
            ours = False
        if not ours:
            os.close(fd)
            raise _Foreign
        # A writer that closed may have unlinked the file between our open and now: use the
        # lock file that is at the path.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            entry = _entries[key] = _Entry(path, fd, writable)
            return entry
        os.close(fd)
        if not create:
            return None


class _Foreign(Exception):
    """The lock file's name is taken by something that is not a dqfd lock file."""


def _release(entry: _Entry) -> None:
    """Close the entry's descriptor once nothing in this process uses it."""
    if entry.users > 0:
        return
    _forget(entry)
    os.close(entry.fd)


def _forget(entry: _Entry) -> None:
    key = str(entry.path.absolute())
    if _entries.get(key) is entry:
        del _entries[key]


def _at_path(entry: _Entry) -> bool:
    """Whether the entry's file is still the one at its path (a closing writer removes it)."""
    try:
        return os.stat(entry.path).st_ino == os.fstat(entry.fd).st_ino
    except FileNotFoundError:
        return False


def holder(path: str | os.PathLike) -> int | None:
    """The pid (-1: unknown) of another process writing to the demo file `path`, or None."""
    if fcntl is None:
        return None
    lp = lock_path(path)
    with _mutex:
        try:
            entry = _open(lp, create=False)
        except _Foreign:
            return None  # not a lock: nobody holds one
        if entry is None or entry.sessions:  # no lock file, or the writer is this process
            return None
        entry.users += 1
        try:
            if _lock(entry.fd, SESSION, fcntl.LOCK_SH, 0.0):
                _lock(entry.fd, SESSION, fcntl.LOCK_UN, 0.0)
                return None
            return _pid(lp)
        finally:
            entry.users -= 1
            _release(entry)


def _pid(lp: Path) -> int:
    try:
        return int(lp.read_bytes()[len(LOCK_MAGIC) :].split()[0])
    except (OSError, ValueError, IndexError):
        return -1


class WriterLock:
    """Held by a writer of `path` from creation to `close()`; FileBusyError if another process
    holds it."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.entry: _Entry | None = None
        if fcntl is None:
            return
        lp = lock_path(self.path)
        with _mutex:
            for _ in range(10):
                try:
                    entry = _open(lp, create=True)
                except _Foreign:
                    raise LockCollisionError(f"{self.path}: {_collision_reason(lp)}") from None
                if entry is None or not entry.writable:
                    return  # cannot lock here; the writer goes on without
                if entry.sessions:  # this process writes to the file already
                    break
                if not _lock(entry.fd, SESSION, fcntl.LOCK_EX, 0.0):
                    pid = _pid(lp)
                    _release(entry)
                    who = f"pid {pid}" if pid > 0 else "another process"
                    raise FileBusyError(
                        f"{self.path}: {who} is writing to it (lock file {lp}); wait for it "
                        "to finish or write to another file"
                    )
                if _at_path(entry):
                    os.ftruncate(entry.fd, 0)  # ours (checked on open), and we hold it
                    os.pwrite(entry.fd, LOCK_MAGIC + f"{os.getpid()}\n".encode(), 0)
                    break
                # the previous writer removed this lock file after we opened it: try again
                _lock(entry.fd, SESSION, fcntl.LOCK_UN, 0.0)
                _forget(entry)
                _release(entry)
            else:
                return
            entry.sessions += 1
            entry.users += 1
            self.entry = entry

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """Mark an episode write: readers of other processes wait until it is done; waits up
        to WRITE_WAIT_S for their open readers, then writes anyway (a write is never lost)."""
        entry = self.entry
        if entry is None:
            yield
            return
        with _mutex:
            if entry.writes == 0:
                _lock(entry.fd, WRITE, fcntl.LOCK_EX, WRITE_WAIT_S)
            entry.writes += 1
        try:
            yield
        finally:
            with _mutex:
                entry.writes -= 1
                if entry.writes == 0:
                    _lock(entry.fd, WRITE, fcntl.LOCK_SH if entry.reads else fcntl.LOCK_UN, 0.0)

    def close(self) -> None:
        """Release the lock; the last writer removes the lock file."""
        entry, self.entry = self.entry, None
        if entry is None:
            return
        with _mutex:
            entry.sessions -= 1
            entry.users -= 1
            if entry.sessions == 0:
                if entry.reads == 0:
                    with contextlib.suppress(OSError):
                        entry.path.unlink()  # we hold the lock: nobody else uses this file
                _lock(entry.fd, SESSION, fcntl.LOCK_UN, 0.0)
            _release(entry)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter exit the module may be gone
            self.close()


class ReaderLock:
    """Held by a reader of `path` while it is open: waits up to `wait_s` for an episode that
    another process is writing. `writer` is that process's pid (-1 unknown) while one writes
    to the file, else None. FileBusyError when the write does not finish in time."""

    def __init__(self, path: str | os.PathLike, wait_s: float = READ_WAIT_S):
        self.path = Path(path)
        self.entry: _Entry | None = None
        self.writer: int | None = None
        if fcntl is None:
            return
        lp = lock_path(self.path)
        with _mutex:
            try:
                entry = _open(lp, create=False)
            except _Foreign:
                return  # not a lock file: no writer of this tool to wait for
            if entry is None:
                return
            entry.users += 1
            if entry.sessions == 0 and not _lock(entry.fd, SESSION, fcntl.LOCK_SH, 0.0):
                self.writer = _pid(lp)
            elif entry.sessions == 0:
                _lock(entry.fd, SESSION, fcntl.LOCK_UN, 0.0)
            if entry.reads == 0 and entry.writes == 0:
                if not _lock(entry.fd, WRITE, fcntl.LOCK_SH, wait_s):
                    entry.users -= 1
                    _release(entry)
                    who = f"pid {self.writer}" if self.writer and self.writer > 0 else "a writer"
                    raise FileBusyError(
                        f"{self.path}: {who} has been writing an episode for over {wait_s:g} s; "
                        "try again when it is done"
                    )
            entry.reads += 1
            self.entry = entry

    def close(self) -> None:
        entry, self.entry = self.entry, None
        if entry is None:
            return
        with _mutex:
            entry.reads -= 1
            entry.users -= 1
            if entry.reads == 0 and entry.writes == 0:
                _lock(entry.fd, WRITE, fcntl.LOCK_UN, 0.0)
            _release(entry)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter exit the module may be gone
            self.close()
