"""Every bad input of issue 2 on `dqfd inspect`: one line naming the file and the problem, a
non-zero exit code, no traceback, and the file unchanged."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import REPO
from synthetic import synthetic_episode, write_synthetic

from cli import main


def sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    eps = [synthetic_episode(40, seed=s, rewards=[1.0] * 40) for s in range(3)]
    return write_synthetic(tmp_path_factory.mktemp("honest") / "demos.h5", eps)


def copy_and_edit(honest: Path, tmp: Path, edit: Callable[[h5py.File], None]) -> Path:
    path = tmp / "demos.h5"
    shutil.copy(honest, path)
    with h5py.File(path, "a") as f:
        edit(f)
    return path


def replace(f: h5py.File, name: str, data: np.ndarray) -> None:
    del f[name]
    f[name] = data


def minari_like(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f.attrs["total_episodes"] = 2
        f.attrs["total_steps"] = 20
        f.attrs["dataset_id"] = "cartpole/expert-v0"
        f.attrs["minari_version"] = "0.5.1"
        for i in range(2):
            g = f.create_group(f"episode_{i}")
            g.attrs["id"] = i
            g.attrs["total_steps"] = 10
            g["observations"] = np.zeros((11, 4), np.float32)
            g["actions"] = np.zeros(10, np.int64)
            g["rewards"] = np.ones(10, np.float64)
            g["terminations"] = np.r_[np.zeros(9, bool), True]
            g["truncations"] = np.zeros(10, bool)


def d4rl_like(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f["observations"] = np.zeros((100, 17), np.float32)
        f["actions"] = np.zeros((100, 6), np.float32)
        f["rewards"] = np.zeros(100, np.float32)
        f["terminals"] = np.zeros(100, bool)
        f["timeouts"] = np.zeros(100, bool)
        f["infos/qpos"] = np.zeros((100, 9), np.float32)
        f["metadata/algorithm"] = "SAC"


def make(case: str, honest: Path, tmp: Path) -> Path:
    """Create the bad input `case` under `tmp` and return its path."""
    if case == "missing path":
        return tmp / "nope.h5"
    if case == "directory":
        (tmp / "dir.h5").mkdir()
        return tmp / "dir.h5"
    if case == "empty file":
        (tmp / "empty.h5").write_bytes(b"")
        return tmp / "empty.h5"
    if case == "text file":
        (tmp / "notes.h5").write_text("episode,score\n1,300\n")
        return tmp / "notes.h5"
    if case == "truncated hdf5":
        data = honest.read_bytes()
        (tmp / "cut.h5").write_bytes(data[: len(data) // 2])
        return tmp / "cut.h5"
    if case == "minari file":
        minari_like(tmp / "minari.h5")
        return tmp / "minari.h5"
    if case == "d4rl file":
        d4rl_like(tmp / "d4rl.h5")
        return tmp / "d4rl.h5"
    edits: dict[str, Callable[[h5py.File], None]] = {
        "unknown format version": lambda f: f.attrs.__setitem__("format_version", 7),
        "wrong dtype": lambda f: replace(f, "episode_1/rewards", np.ones(40, np.float64)),
        "wrong shape": lambda f: replace(f, "episode_0/observations", np.zeros((41, 84), np.uint8)),
        "lengths disagree": lambda f: replace(f, "episode_2/actions", np.zeros(39, np.int32)),
        "nan rewards": lambda f: f["episode_1/rewards"].__setitem__(5, np.nan),
        "log reward mismatch": lambda f: f["episode_0/log_rewards"].__setitem__(3, 1.0),
    }
    return copy_and_edit(honest, tmp, edits[case])


# case: (words the one line must contain, whether the file opens at all)
CASES = {
    "missing path": ("no such file", False),
    "directory": ("is a directory", False),
    "empty file": ("empty file", False),
    "text file": ("not an HDF5 file", False),
    "truncated hdf5": ("truncated", False),
    "minari file": ("it looks like a Minari dataset", False),
    "d4rl file": ("it looks like a D4RL dataset", False),
    "unknown format version": ("format_version 7 is not supported", False),
    "wrong dtype": ("episode_1: rewards: dtype float64, expected float32", True),
    "wrong shape": ("episode_0: observations: shape (41, 84)", True),
    "lengths disagree": ("episode_2: actions: 39 rows, but the episode has 40 steps", True),
    "nan rewards": ("episode_1: rewards: 1 NaN or infinite values (first at step 5", True),
    "log reward mismatch": ("episode_0: log_rewards: 1 values differ", True),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("flags", [[], ["--json", "--replay"]])
def test_bad_input_gets_one_line(case: str, flags: list[str], honest: Path, tmp_path: Path) -> None:
    path = make(case, honest, tmp_path)
    before = sha256(path)
    result = CliRunner().invoke(main, ["inspect", str(path), *flags])
    words, opens = CASES[case]
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    errors = [line for line in result.stderr.splitlines() if line.startswith("Error:")]
    assert errors and errors[0].startswith(f"Error: {path}: "), result.stderr
    assert words in errors[0], errors
    if opens:  # the file's one problem, then the note that --replay was skipped
        assert len(errors) == (2 if flags else 1), errors
        if flags:
            doc = json.loads(result.stdout)
            assert doc["validation"]["ok"] is False and doc["replay"] is None
    else:  # a file that cannot be read: exactly one line (with --json, one JSON object too)
        assert result.stderr.splitlines() == errors and len(errors) == 1
        if flags:
            doc = json.loads(result.stdout)
            assert doc["ok"] is False and doc["error"] == errors[0].removeprefix("Error: ")
        else:
            assert result.stdout == ""
    assert sha256(path) == before
    assert case != "missing path" or not path.exists()


@pytest.mark.parametrize("case", ["truncated hdf5", "minari file", "nan rewards"])
def test_bad_input_in_a_real_process(case: str, honest: Path, tmp_path: Path) -> None:
    path = make(case, honest, tmp_path)
    before = sha256(path)
    proc = subprocess.run(
        [sys.executable, "-m", "cli", "inspect", str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr + proc.stdout
    errors = [line for line in proc.stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and str(path) in errors[0] and CASES[case][0] in errors[0]
    assert sha256(path) == before


def test_honest_file_passes(honest: Path) -> None:
    result = CliRunner().invoke(main, ["inspect", str(honest)])
    assert result.exit_code == 0, result.output
    assert "Validation: OK" in result.stdout and result.stderr == ""
