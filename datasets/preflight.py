"""Checks that a demo file can take a recording, run before anyone plays: a person's play must
never be lost to a problem that could have been found first."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from datasets.env import EnvSettings
from datasets.locks import foreign_lock, holder

WRITE_BITS = stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH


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
    if p.is_dir():
        return "is a folder, not a demo file"
    foreign = foreign_lock(p)
    if foreign is not None:
        return foreign
    pid = holder(p)  # also while another process is creating it
    if pid is not None:
        return f"{'pid ' + str(pid) if pid > 0 else 'another process'} is recording into it"
    if not p.exists():
        parent = p.parent
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            return f"{parent} is a file, not a folder"
        if not os.access(parent, os.W_OK):
            return f"cannot create it: the folder {parent} is not writable"
        return None
    if not _writable(p):
        return "the file is read-only, so nothing could be saved to it"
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
