"""`dqfd train --out` never writes into a folder of the user's, and one process trains in a run
directory at a time (an flock that the kernel releases when the process dies)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import write_demos

from cli import main
from dqfd.runlog import LOCK_NAME, RunDir

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    return write_demos(tmp_path_factory.mktemp("d") / "cp.h5", "CartPole-v1", 2, max_steps=80,
                       scripted="cartpole")  # fmt: skip


def sha(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


def test_a_folder_that_is_not_a_run_is_refused_and_left_alone(demos, tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "model.pt").write_bytes(b"my own model")
    (mine / "metrics.csv").write_text("phase\nmine\n")
    before = sha(mine)
    r = CliRunner().invoke(main, ["train", "--no-verdict",
                                  "--demos", str(demos), "--out", str(mine),
                                  "--steps", "1", "--pretrain-updates", "1", "--quiet"])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 1 and len(lines) == 1 and "Traceback" not in r.output
    assert lines[0] == (f"Error: {mine}: holds files (metrics.csv, model.pt) and is not a run "
                        "directory (no config.json); choose a new or empty --out")  # fmt: skip
    assert sha(mine) == before
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        RunDir(a_file)
    (tmp_path / "empty").mkdir()
    RunDir(tmp_path / "empty")  # an empty folder is fine


def test_a_second_trainer_in_the_same_run_is_refused_while_the_first_lives(demos, tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen(
        [sys.executable, "-m", "cli", "train", "--no-verdict",
                                      "--demos", str(demos), "--out", str(out),
         "--pretrain-updates", "100000", "--steps", "0", "--quiet", "--threads", "1"],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (out / "config.json").exists():  # written under the lock
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        for args in (["--resume", str(out)], ["--out", str(out)]):
            r = CliRunner().invoke(main, ["train", "--no-verdict",
                                          "--demos", str(demos), *args, "--quiet"])
            assert r.exit_code == 1, r.output
            if args[0] == "--resume":
                assert r.output.strip() == (f"Error: {out}: another process (pid {first.pid}) "
                                            "is training in it; wait for it to end or choose "
                                            "another --out")  # fmt: skip
            else:
                assert "already holds a run" in r.output
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
    import fcntl

    with (out / LOCK_NAME).open("r+") as f:  # the kernel released the dead process's lock
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_a_new_run_whose_folder_gained_a_run_meanwhile_is_stopped_at_the_lock(tmp_path):
    late = RunDir(tmp_path / "x")  # the check passed: no run there yet
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "config.json").write_text("{}")  # another process's run, finished since
    with pytest.raises(ValueError, match="already holds a run"):
        late.write_config({"mine": 1})
    assert (tmp_path / "x" / "config.json").read_text() == "{}"
