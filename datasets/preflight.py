"""Checks that a demo file can take a recording, run before anyone plays: a person's play must
never be lost to a problem that could have been found first."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from datasets.env import EnvSettings
from datasets.locks import foreign_lock, holder, lock_path
from datasets.text import escape_controls

WRITE_BITS = stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH
FILE_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
              (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))  # fmt: skip


def available_bytes() -> int | None:
    """Memory this process can take now: the system's MemAvailable, or less where an address
    space limit (RLIMIT_AS, `ulimit -v`) leaves less room; None when unknown."""
    have = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    have = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if have is None:
        try:
            have = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            pass
    try:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_AS)[0]
        if limit != resource.RLIM_INFINITY:
            with open("/proc/self/statm") as f:
                used = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
            room = max(0, limit - used)
            have = room if have is None else min(have, room)
    except (ImportError, OSError, ValueError, IndexError):
        pass
    return have


def memory_problem(need: int, what: str) -> str | None:
    """Why `need` bytes for `what` ("reading it") cannot be taken now, naming both amounts;
    None when they fit (or the memory is unknown)."""
    have = available_bytes()
    if have is None or need <= have:
        return None
    return f"{what} needs {_size(need)} of memory, and {_size(have)} is available"


def _size(n: int) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def output_problem(path: str | os.PathLike, what: str = "demo file") -> str | None:
    """What stops `path` from being written as an output `what` (a new file, or one replaced or
    appended to), in one line without the path: control characters in its name (it could not
    be shown on one line), a symbolic link (writing through it would change the file it points
    to), a folder, a FIFO or other special file (opening one blocks or writes elsewhere), a
    read-only file, or a file where a folder of its path should be. None when none of these."""
    p = Path(path)
    text = os.fspath(path)
    if escape_controls(text) != text:
        return "the name has control characters; choose a name without them"
    if p.is_symlink():
        return f"is a symbolic link (to {escape_controls(os.readlink(p))}); name the file itself"
    if p.is_dir():
        return f"is a folder, not a {what}"
    try:
        mode = p.stat().st_mode
    except (FileNotFoundError, NotADirectoryError):  # not there (or under a file: below)
        mode = None
    except OSError as e:
        return f"cannot be looked at ({e.strerror or e})"
    if mode is not None:
        kind = next((k for test, k in FILE_KINDS if test(mode)), None)
        if kind is not None:
            return f"is {kind}, not a {what}"
        if not _writable(p):
            return "the file is read-only, so nothing could be saved to it"
        return None
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return f"{parent} is a file, not a folder"
    if not os.access(parent, os.W_OK):
        return f"cannot create it: the folder {parent} is not writable"
    probe = parent / f".dqfd-probe-{os.getpid()}"  # what os.access cannot tell (root in /sys)
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except FileExistsError:
        return None
    except OSError as e:
        return f"cannot create it: the folder {parent} is not writable ({e.strerror or e})"
    os.unlink(probe)
    return None


def refuse_output(option: str, path: str, what: str = "demo file") -> None:
    """ValueError, naming the flag `option` (`--out`) and the path on one line, for an output
    `output_problem` refuses; run first, before any input is read."""
    problem = output_problem(path, what)
    if problem is not None:
        raise ValueError(f"{option} {escape_controls(path)}: {problem}")


def temp_prefix(path: str | os.PathLike, what: str) -> str:
    """The start of the names of `path`'s temporary outputs: `.NAME.WHAT-`."""
    return f".{Path(path).name}.{what}-"


def temp_path(path: str | os.PathLike, what: str) -> Path:
    """Where an output is written before it is renamed to `path`: `.NAME.WHAT-PID.SUFFIX`
    beside it (hidden, saying what it is and which process writes it; the suffix kept for
    writers that choose a format by it). `remove_stale` clears those of processes that died:
    `remove_stale(path.parent, temp_prefix(path, what))`."""
    p = Path(path)
    return p.with_name(f"{temp_prefix(p, what)}{os.getpid()}{p.suffix}")


def remove_stale(folder: str | os.PathLike, prefix: str) -> list[Path]:
    """Remove what processes that no longer run left in `folder` under `prefix` + their pid
    (a temporary output of a process killed by SIGKILL or a power cut); returns the paths."""
    import shutil

    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        digits = entry.name[len(prefix) :]
        digits = digits[: len(digits) - len(digits.lstrip("0123456789"))]
        if not digits or _alive(int(digits)):
            continue
        path = Path(entry.path)
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
            lock_path(path).unlink(missing_ok=True)  # a demo file's, which nobody holds now
        removed.append(path)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process
        return True
    return True


def _writable(path: Path) -> bool:
    """Writable by this process, and not marked read-only for everyone (root ignores modes)."""
    return os.access(path, os.W_OK) and bool(path.stat().st_mode & WRITE_BITS)


def check_output(path: str | os.PathLike, settings: EnvSettings) -> str | None:
    """What stops `path` from being recorded into with `settings` (one line, without the path),
    or None when it can be: created, or appended to as a valid file of the same settings that
    no other process is writing to. Reads every chunk of an existing file."""
    from datasets.reader import DemoFile, DemoFileError
    from datasets.validate import validate

    p = Path(path)
    problem = output_problem(p)
    if problem is not None:
        return problem
    foreign = foreign_lock(p)
    if foreign is not None:
        return foreign
    pid = holder(p)  # also while another process is creating it
    if pid is not None:
        return f"{'pid ' + str(pid) if pid > 0 else 'another process'} is recording into it"
    if not p.exists():
        return None
    report = validate(p, frames=True)
    if not report.ok:
        first = report.errors[0]
        where = ": ".join(x for x in (first.episode, first.field) if x and x != "file")
        n = len(report.errors) - 1
        more = f" and {n} more problem{'s' * (n != 1)}" if n else ""
        return (
            f"not a valid demo file ({where + ': ' if where else ''}{first.message}{more}; "
            f"dqfd inspect {p} lists them): record into another file"
        )
    try:
        with DemoFile(p) as demos:
            diff = settings.differences(demos.settings)
    except DemoFileError as e:
        return str(e)
    if diff:
        return (
            f"recorded with other settings ({'; '.join(diff)}); record with the file's "
            "settings or into another file"
        )
    return None
