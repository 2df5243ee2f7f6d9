"""A full disk while recording, training or resuming: one line `No space left on device: PATH`,
exit 1, no traceback, never a segfault, every saved episode kept and a resumed run's files as
they were.

Two ways to fill a disk without root: RLIMIT_FSIZE in a child process (the kernel fails every
write past the limit with EFBIG, through HDF5's own file driver exactly as a full disk does
with ENOSPC: the crash after it is the same), and replacing the one function that writes
bytes (`GuardedFile._write_at`, `dqfd.checkpoint._disk_write`) with one that raises ENOSPC.
"""

from __future__ import annotations

import errno
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from synthetic import SETTINGS, synthetic_episode, write_synthetic

import datasets.writer
from cli import main
from datasets.diskfull import DiskFullError, GuardedFile
from datasets.reader import DemoFile
from datasets.validate import validate
from datasets.writer import DemoWriter

REPO = Path(__file__).resolve().parents[1]


def no_space(*args: object, **kwargs: object) -> int:
    raise OSError(errno.ENOSPC, "No space left on device")


def fill_after(budget: int):
    """A `GuardedFile._write_at` that writes `budget` more bytes, then fails with ENOSPC."""
    left = [budget]
    real = GuardedFile._write_at

    def write_at(self: GuardedFile, data: memoryview, offset: int) -> int:
        if len(data) > left[0]:
            raise OSError(errno.ENOSPC, "No space left on device")
        left[0] -= len(data)
        return real(self, data, offset)

    return write_at


def checked(path: Path) -> list[int]:
    """The ids of a demo file that validates in full (frames and digests read)."""
    with DemoFile(path) as demos:
        report = validate(demos, frames=True)
        assert report.ok, report.problems
        return [e.index for e in demos.episodes]


def limited(limit: int, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """`python -m cli ARGS` with every file it writes limited to `limit` bytes."""

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))

    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy",
           "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}  # fmt: skip
    return subprocess.run(
        [sys.executable, "-m", "cli", *args], cwd=cwd, env=env, preexec_fn=cap,
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip


# --- recording ---------------------------------------------------------------------------------
def test_record_rgb_past_the_file_size_limit_ends_in_one_line_not_a_segfault(tmp_path):
    """Was: the error line, then a segmentation fault at exit (139) from HDF5 closing again a
    dataset whose file had been freed by the failed close."""
    out = tmp_path / "rgb.h5"
    args = ["record", "--headless", "--policy", "random", "--game", "breakout", "--rgb",
            "--episodes", "40", "--seed", "1", "--out", str(out)]  # fmt: skip
    r = limited(1_500_000, *args, cwd=tmp_path)
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr[-2000:]
    errors = [line for line in r.stderr.splitlines() if line.startswith("Error:")]
    assert errors == [f"Error: [Errno 27] File too large: '{out}'"], r.stderr[-2000:]
    saved = [line for line in r.stdout.splitlines() if "] episode " in line]
    assert saved, r.stdout  # some episodes fitted before the limit
    assert checked(out) == list(range(len(saved)))  # every one reported saved is whole


def test_a_full_disk_names_the_file_and_keeps_every_written_episode(tmp_path, monkeypatch):
    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(30, seed=s) for s in range(2)])
    size = path.stat().st_size
    for budget in (0, 100, 5_000, 20_000):  # the disk fills at different points of a write
        monkeypatch.setattr(GuardedFile, "_write_at", fill_after(budget))
        with DemoWriter(path, SETTINGS) as w, pytest.raises(DiskFullError) as e:
            w.write(synthetic_episode(60, seed=9, rgb=True))
        assert str(e.value) == f"No space left on device: {path}"
        monkeypatch.undo()
        assert checked(path) == [0, 1], budget
        assert path.stat().st_size <= size + budget
    with DemoWriter(path, SETTINGS) as w:  # room again: the file takes the episode
        assert w.write(synthetic_episode(60, seed=9, rgb=True)) == 2
    assert checked(path) == [0, 1, 2]


def test_a_new_file_on_a_full_disk_is_named(tmp_path, monkeypatch):
    monkeypatch.setattr(GuardedFile, "_write_at", no_space)
    with pytest.raises(DiskFullError, match=f"^No space left on device: {tmp_path / 'n.h5'}$"):
        DemoWriter(tmp_path / "n.h5", SETTINGS)
    assert not (tmp_path / "n.h5").exists()  # no half-made file left to fail the next open
    monkeypatch.undo()
    with DemoWriter(tmp_path / "n.h5", SETTINGS) as w:  # room again: a new file as usual
        assert w.write(synthetic_episode(3)) == 0


def test_the_recorders_writer_thread_stops_cleanly_on_a_full_disk(tmp_path, monkeypatch):
    """The keyboard recorder writes in a thread: its second episode meets a full disk; the run
    ends with the one-line error, the first episode kept, no file left half-written."""
    from test_recorder import Script, recorder, tap

    real_write = DemoWriter.write
    calls = []

    def write(self: DemoWriter, episode):
        calls.append(episode)
        if len(calls) == 2:
            monkeypatch.setattr(GuardedFile, "_write_at", fill_after(3_000))
        return real_write(self, episode)

    monkeypatch.setattr(datasets.writer.DemoWriter, "write", write)
    out = tmp_path / "kb.h5"
    script = Script({(0, 3): tap("return"), (1, 2): tap("return"), (2, 2): tap("escape")})
    with pytest.raises(DiskFullError, match=f"^No space left on device: {out}$"):
        recorder(out, script, keep_rgb=True).run()
    monkeypatch.undo()
    assert len(calls) >= 2
    assert checked(out) == [0]


# --- training and resuming ---------------------------------------------------------------------
TRAIN = ("train", "--game", "CartPole-v1", "--preset", "pdd-dqn", "--pretrain-updates", "0",
         "--steps", "30", "--mlp-hidden", "8", "--batch-size", "4", "--quiet")  # fmt: skip


def test_train_on_a_full_disk_says_so_in_one_line(tmp_path, monkeypatch):
    """Was: torch's RuntimeError `unexpected pos 28288 vs 28184` with a traceback."""
    monkeypatch.setattr("dqfd.checkpoint._disk_write", no_space)
    r = CliRunner().invoke(main, [*TRAIN, "--out", str(tmp_path / "run")])
    assert r.exit_code == 1 and not isinstance(r.exception, RuntimeError), r.output
    assert "Traceback" not in r.output
    assert r.output.splitlines()[-1] == (
        f"Error: No space left on device: {tmp_path / 'run' / 'checkpoint.pt'}"
    )
    assert not list((tmp_path / "run").glob("*.tmp"))


def test_train_past_the_file_size_limit_gets_one_line(tmp_path):
    r = limited(60_000, *TRAIN, "--mlp-hidden", "64", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert r.stderr.splitlines()[-1] == "Error: [Errno 27] File too large: 'run/checkpoint.pt'"


RUN_FILES = ("config.json", "metrics.csv", "episodes.csv", "evals.csv", "checkpoint.pt",
             "model.pt")  # fmt: skip


def snapshot(run_dir: Path) -> dict[str, bytes]:
    return {name: (run_dir / name).read_bytes() for name in RUN_FILES}


@pytest.fixture
def finished_run(tmp_path: Path) -> Path:
    from conftest import tiny_cartpole_run

    return tiny_cartpole_run(tmp_path, steps=20)


def test_a_resume_that_cannot_write_leaves_the_run_as_it_was(finished_run, monkeypatch):
    """The resume trains on to 60 steps (config.json gets the new steps, metrics.csv new rows)
    and fails at its checkpoint: config.json and the CSV files are put back byte for byte."""
    before = snapshot(finished_run)
    monkeypatch.setattr("dqfd.checkpoint._disk_write", no_space)
    r = CliRunner().invoke(main, ["train", "--no-verdict",
                                  "--resume", str(finished_run), "--steps", "60",
                                  "--quiet"])  # fmt: skip
    assert r.exit_code == 1 and "Traceback" not in r.output, r.output
    assert r.output.splitlines()[-1] == (
        f"Error: No space left on device: {finished_run / 'checkpoint.pt'}"
    )
    assert snapshot(finished_run) == before
    assert not list(finished_run.glob("*.tmp")) and not list(finished_run.glob("*.restore"))
    monkeypatch.undo()  # room again: the resume goes through
    r = CliRunner().invoke(main, ["train", "--no-verdict",
                                  "--resume", str(finished_run), "--steps", "60",
                                  "--quiet"])  # fmt: skip
    assert r.exit_code == 0, r.output


def test_a_resume_without_room_for_its_checkpoint_is_refused_before_writing(
    finished_run, monkeypatch
):
    import shutil

    before = snapshot(finished_run)
    usage = shutil.disk_usage(finished_run)
    monkeypatch.setattr("dqfd.train.shutil.disk_usage", lambda p: usage._replace(free=1000))
    r = CliRunner().invoke(main, ["train", "--no-verdict",
                                  "--resume", str(finished_run), "--steps", "60",
                                  "--quiet"])  # fmt: skip
    assert r.exit_code == 1 and "Traceback" not in r.output, r.output
    line = r.output.splitlines()[-1]
    assert line.startswith(f"Error: No space left on device: {finished_run} (a checkpoint needs")
    assert snapshot(finished_run) == before
