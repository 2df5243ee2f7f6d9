"""The HDF5 demo format: writer round-trip of every field, appending, refusal of other
settings, and what survives a SIGKILL (mid-episode and in the middle of a write)."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import REPO
from synthetic import (
    SETTINGS,
    assert_same_episode,
    check_survivors,
    synthetic_episode,
    write_synthetic,
)

from datasets.env import EnvSettings
from datasets.format import FORMAT, STEP_FIELDS
from datasets.reader import DemoFile, DemoFileError
from datasets.validate import validate
from datasets.writer import DemoWriter, SettingsMismatchError


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def ale_rom(game: str) -> bytes:
    from ale_py import roms

    return Path(roms.get_rom_path(game)).read_bytes()


def test_round_trip_of_every_field(tmp_path: Path) -> None:
    rewards = [-3.0, 0.0, 1.0, 10.0, 0.5, 0.0, -0.25, 2.0]
    ep = synthetic_episode(8, seed=4, rewards=rewards, rgb=True, end_reason="time_limit")
    ep.speed = 0.5
    path = write_synthetic(tmp_path / "d.h5", [ep])
    with DemoFile(path) as demos:
        assert demos.attrs["format"] == FORMAT and int(demos.attrs["format_version"]) == 4
        for key in ("created", "created_by", "ale_version", "gymnasium_version", "opencv_version"):
            assert demos.attrs[key]
        assert demos.attrs["rom_md5"] == hashlib.md5(ale_rom("breakout")).hexdigest()
        assert demos.attrs["created_by"].startswith("dqfd ")
        assert demos.settings == SETTINGS
        (info,) = demos.episodes
        assert (info.name, info.length, info.score, info.has_rgb) == ("episode_0", 8, 10.25, True)
        assert info.settings == SETTINGS
        back = demos.load(0, rgb=True)
        assert demos.load(0).rgb is None  # screens only on request
        g = demos.group(0)
        # sign(r) * log(1 + |r|), by hand
        expected = [-1.3862944, 0.0, 0.6931472, 2.3978953, 0.4054651, 0.0, -0.2231436, 1.0986123]
        np.testing.assert_allclose(g["log_rewards"][()], expected, rtol=1e-6)
        for name, dtype in STEP_FIELDS.items():
            assert g[name].dtype == dtype and g[name].shape == (8,)
            assert g[name].chunks == (8,) and g[name].compression is None  # one chunk, raw
        for name in g:
            assert g[name].fletcher32, name  # a checksum on every chunk of every dataset
        assert g["observations"].chunks == (9, 84, 84)  # min(32, rows)
        assert g["observations"].compression == "gzip"
        assert g["observations"].compression_opts == 1
        assert g["rgb"].chunks == (8, 210, 160, 3) and g["rgb"].compression == "gzip"
        assert json.loads(g.attrs["meta"]) == ep.meta
    assert_same_episode(back, ep)
    assert validate(path, frames=True).ok


def test_long_episode_chunks(tmp_path: Path) -> None:
    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(100)])
    with h5py.File(path, "r") as f:
        assert f["episode_0/observations"].chunks == (32, 84, 84)
        assert f["episode_0/observations"].shape == (101, 84, 84)


def test_append_keeps_earlier_episodes(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    eps = [synthetic_episode(10 + i, seed=i, rewards=[i] * (10 + i)) for i in range(4)]
    write_synthetic(path, eps[:2])
    writer = DemoWriter(path, SETTINGS)
    assert writer.appending and writer.next_index == 2
    assert writer.write(eps[2]) == 2 and writer.write(eps[3]) == 3
    with DemoFile(path) as demos:
        assert [e.name for e in demos.episodes] == [f"episode_{i}" for i in range(4)]
        for i, ep in enumerate(eps):
            assert_same_episode(demos.load(i), ep)
        assert demos.num_transitions == 10 + 11 + 12 + 13
        # global transition index -> (episode, step), against a brute-force list
        pairs = [(e, s) for e in range(4) for s in range(10 + e)]
        ep_idx, step = demos.locate(np.arange(len(pairs)))
        assert list(zip(ep_idx.tolist(), step.tolist(), strict=True)) == pairs
        with pytest.raises(IndexError):
            demos.locate(len(pairs))


def test_append_with_other_settings_is_refused_and_file_unchanged(tmp_path: Path) -> None:
    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(5)])
    before = digest(path)
    other = EnvSettings(game="breakout", repeat_action_probability=0.25, frame_skip=3)
    with pytest.raises(SettingsMismatchError) as err:
        DemoWriter(path, other)
    assert str(path) in str(err.value)
    assert "frame_skip: 3 != 4" in str(err.value)
    assert "repeat_action_probability: 0.25 != 0.0" in str(err.value)
    assert digest(path) == before


def test_appending_to_a_foreign_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "foreign.h5"
    with h5py.File(path, "w") as f:
        f["observations"] = np.zeros(3)
    before = digest(path)
    with pytest.raises(DemoFileError, match="not a dqfd demo file"):
        DemoWriter(path, SETTINGS)
    assert digest(path) == before


def test_writer_refuses_broken_episodes(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    writer = DemoWriter(path, SETTINGS)
    bad = synthetic_episode(5)
    bad.rewards[2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        writer.write(bad)
    short = synthetic_episode(5)
    short.observations = short.observations[:5]
    with pytest.raises(ValueError, match="observations have 5 rows, expected 6"):
        writer.write(short)
    with DemoFile(path) as demos:
        assert len(demos) == 0


# --- crashes -------------------------------------------------------------------------------
# The child writes episodes made by `synthetic_episode(seed=i)` and prints i after each write
# returns, so the parent knows which episodes the writer reported durable.
CHILD = r"""
import sys, time
sys.path[:0] = ["tests", "."]
import numpy as np
from synthetic import SETTINGS, synthetic_episode
from datasets.episode import EpisodeBuilder
from datasets.writer import DemoWriter

path, mode = sys.argv[1], sys.argv[2]
writer = DemoWriter(path, SETTINGS)
if mode == "mid-episode":
    for i in range(2):
        writer.write(synthetic_episode(30 + i, seed=i))
        print(i, flush=True)
    ep = EpisodeBuilder(np.zeros((84, 84), np.uint8), seed=9, source="policy:test")
    print("playing", flush=True)
    while True:  # an episode in progress that never ends
        ep.add(0, 0.0, np.zeros((84, 84), np.uint8), False, False, 3)
        time.sleep(0.001)
elif mode == "big-write":
    writer.write(synthetic_episode(30, seed=0))
    print(0, flush=True)
    rng = np.random.default_rng(0)
    big = synthetic_episode(400, seed=1)
    big.rgb = rng.integers(0, 255, (401, 210, 160, 3), dtype=np.uint8)  # slow to compress
    print("writing", flush=True)
    writer.write(big)
    print(1, flush=True)
else:  # "loop": write episodes back to back until killed
    i = 0
    while True:
        writer.write(synthetic_episode(5 + (i * 7) % 60, seed=i))
        print(i, flush=True)
        i += 1
"""


def run_and_kill(path: Path, mode: str, wait_for: str | None, delay: float) -> list[str]:
    """Start the child, wait for line `wait_for` (or the first line), sleep, SIGKILL it."""
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), mode],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    lines: list[str] = []
    try:
        while True:
            line = proc.stdout.readline().strip()
            assert line, f"child ended before {wait_for!r}"
            lines.append(line)
            if wait_for is None or line == wait_for:
                break
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        lines += proc.stdout.read().split()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    return lines


def test_sigkill_mid_episode_keeps_earlier_episodes(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    lines = run_and_kill(path, "mid-episode", "playing", 0.3)
    assert lines[:2] == ["0", "1"]
    assert check_survivors(path, "mid-episode", 2) == 2
    # and the file takes new episodes afterwards
    DemoWriter(path, SETTINGS).write(synthetic_episode(7, seed=7))
    with DemoFile(path) as demos:
        assert len(demos) == 3 and demos.episodes[2].length == 7


def test_sigkill_during_a_write_keeps_earlier_episodes(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    lines = run_and_kill(path, "big-write", "writing", 0.2)
    assert "1" not in lines, "the big write finished before the kill; make it bigger"
    assert check_survivors(path, "big-write", 1) == 1
    DemoWriter(path, SETTINGS).write(synthetic_episode(7, seed=7))
    assert validate(path).ok


def test_sigkill_at_random_moments_of_repeated_writes(tmp_path: Path) -> None:
    """Kills land anywhere in back-to-back writes (open, write, flush, close)."""
    rng = random.Random(20180201)
    for trial in range(4):
        path = tmp_path / f"loop{trial}.h5"
        delay = rng.uniform(0.05, 0.8)
        lines = run_and_kill(path, "loop", None, delay)
        durable = len([x for x in lines if x.isdigit()])
        n = check_survivors(path, "loop", durable)
        assert n <= durable + 1, (trial, delay)


# --- what an interrupted write leaves behind -------------------------------------------------
def rewind_end_of_file(path: Path, size: int) -> None:
    """Set the superblock's end-of-file address back to `size`, as when a kill lands after
    the metadata of a new object reached the disk but before the superblock did (the state
    2 of 150 random kills left with a single-flush writer)."""
    data = bytearray(path.read_bytes())
    assert data[:8] == b"\x89HDF\r\n\x1a\n" and data[8] == 0  # superblock version 0
    data[40:48] = size.to_bytes(8, "little")  # end-of-file address field
    path.write_bytes(bytes(data))


def test_leftover_temp_group_is_replaced_by_the_next_write(tmp_path: Path) -> None:
    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(10, seed=0)])
    with h5py.File(path, "a") as f:  # a kill after the first flush of a write
        write_group = f.create_group("_writing_1")
        write_group["observations"] = np.zeros((3, 84, 84), np.uint8)
    assert validate(path).ok  # a warning only
    DemoWriter(path, SETTINGS).write(synthetic_episode(8, seed=1))
    with h5py.File(path, "r") as f:
        assert sorted(f.keys()) == ["episode_0", "episode_1", "index"]
    assert validate(path, frames=True).problems == []


def test_dangling_temp_group_does_not_block_appending(tmp_path: Path) -> None:
    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(10, seed=0)])
    size = path.stat().st_size
    with h5py.File(path, "a") as f:
        f.create_group("_writing_1")["x"] = np.arange(1000)
    rewind_end_of_file(path, size)  # `_writing_1` now points past the end of the file
    writer = DemoWriter(path, SETTINGS)
    assert writer.write(synthetic_episode(8, seed=1)) == 1
    with DemoFile(path) as demos:
        assert [e.length for e in demos.episodes] == [10, 8]
        assert_same_episode(demos.load(1), synthetic_episode(8, seed=1))
    report = validate(path, frames=True)
    assert report.ok and [p.field for p in report.warnings] == ["_writing_1"]


def test_dangling_episode_group_is_named(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from cli import main

    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(10, seed=0)])
    size = path.stat().st_size
    with h5py.File(path, "a") as f:
        f.create_group("episode_1")["x"] = np.arange(1000)
    rewind_end_of_file(path, size)
    with pytest.raises(DemoFileError, match="episode_1 cannot be opened"):
        DemoFile(path)
    report = validate(path)
    assert [(p.episode, p.field) for p in report.errors] == [("episode_1", "group")]
    before = digest(path)
    result = CliRunner().invoke(main, ["inspect", str(path)])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert result.stderr.startswith(f"Error: {path}: episode_1: group: cannot be read")
    assert digest(path) == before
