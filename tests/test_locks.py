"""One writer per output, always: the lock is taken before the output exists, so two writers
started at once into a new file (imports, a recording) never both report success; and the
lock file's name cannot destroy a user's file."""

from __future__ import annotations

import multiprocessing
import traceback
from pathlib import Path
from typing import Any

import pytest
from synthetic import SETTINGS, synthetic_episode, write_synthetic
from test_integrity import sha256

from datasets.importers.common import write_atomically
from datasets.locks import FileBusyError, LockCollisionError, lock_path
from datasets.preflight import check_output
from datasets.reader import DemoFile
from datasets.writer import DemoWriter

OK, BUSY, FAILED = 0, 3, 4
HOLD_S = 5.0  # at most this long a writer keeps writing, until the other has tried


def _write(kind: str, out: Path, start: Any, tried: Any) -> None:
    """A child process: wait for the other (`start`, a barrier), then write one episode into
    `out` as an import (`write_atomically`) or as the recorder does (`DemoWriter`), staying in
    the middle of it until the other has tried too (`tried`, an event); exit OK, BUSY or
    FAILED."""
    ep = synthetic_episode(5, seed=1)
    code = OK
    try:
        start.wait(timeout=10)
        if kind == "import":
            write_atomically(out, SETTINGS, [ep], on_episode=lambda i, e: tried.wait(HOLD_S))
        else:
            with DemoWriter(out, SETTINGS) as w:
                w.write(ep)
                tried.wait(HOLD_S)
    except FileBusyError:
        code = BUSY
    except BaseException:  # noqa: BLE001 - reported through the exit code
        traceback.print_exc()
        code = FAILED
    tried.set()
    raise SystemExit(code)


@pytest.mark.parametrize(
    "kinds", [("import", "import"), ("import", "record"), ("record", "import")]
)
def test_two_writers_into_a_new_file_never_both_succeed(tmp_path: Path, kinds) -> None:
    ctx = multiprocessing.get_context("fork")  # no interpreter start-up: fast
    for r in range(3):
        out = tmp_path / f"new{r}.h5"
        start, tried = ctx.Barrier(2), ctx.Event()
        procs = [ctx.Process(target=_write, args=(k, out, start, tried)) for k in kinds]
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=30)
        codes = sorted(p.exitcode for p in procs)
        assert codes == [OK, BUSY], (kinds, r, codes)  # one writes while the other tries
        with DemoFile(out) as demos:
            assert len(demos) == 1  # the winner's episode, whole
            assert not [k for k in demos.h5.keys() if not k.startswith("episode_") and k != "index"]
        assert not lock_path(out).exists()  # the last writer removed its lock file


def test_a_users_file_named_like_a_lock_is_never_touched(tmp_path: Path) -> None:
    mine = write_synthetic(tmp_path / "x.h5.lock", [synthetic_episode(5)])  # the old lock name
    digest = sha256(mine)
    with DemoWriter(tmp_path / "x.h5", SETTINGS) as w:
        w.write(synthetic_episode(5))
    write_atomically(tmp_path / "x.h5", SETTINGS, [synthetic_episode(6)])
    assert sha256(mine) == digest

    taken = lock_path(tmp_path / "y.h5")  # the lock's own name, taken by something else
    taken.write_text("my notes\n")
    for write in (
        lambda: DemoWriter(tmp_path / "y.h5", SETTINGS),
        lambda: write_atomically(tmp_path / "y.h5", SETTINGS, [synthetic_episode(5)]),
    ):
        with pytest.raises(LockCollisionError, match="is where its lock file goes, and it is not"):
            write()
    assert taken.read_text() == "my notes\n" and not (tmp_path / "y.h5").exists()
    assert check_output(tmp_path / "y.h5", SETTINGS) == (
        f"{taken} is where its lock file goes, and it is not one (a file of yours?); move it "
        "away, or write to another file"
    )
