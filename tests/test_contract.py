"""The input contract for every command: bad flags and files get one clear line naming the flag
or file, a non-zero exit code, no traceback, and every input is left as it was."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner, Result
from conftest import REPO
from synthetic import SETTINGS, synthetic_episode, write_synthetic

from cli import main
from datasets.reader import DemoFile
from datasets.validate import validate

V1 = REPO / "tests" / "data" / "v1_demos.h5"  # two short real Breakout episodes


def sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def run(*args: str) -> Result:
    result = CliRunner().invoke(main, list(args))
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def error_line(result: Result) -> str:
    lines = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(lines) == 1, result.output
    return lines[0]


HEADLESS = ("record", "--game", "breakout", "--policy", "random", "--headless")


@pytest.fixture
def no_play(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Fails the test if a recording (keyboard or headless) starts."""
    started: list[str] = []

    def refuse(*args, **kwargs):
        started.append("play")
        raise AssertionError("the recording started")

    monkeypatch.setattr("recorder.play.KeyboardRecorder.run", refuse)
    monkeypatch.setattr("recorder.headless.record_policy", refuse)
    return started


# --- record: flags checked before anything is played ------------------------------------------
@pytest.mark.parametrize(
    "flag, value, words",
    [
        ("--seed", "9223372036854775807", "is not in the range 0<=x<=4294967295"),
        ("--seed", "18446744073709551616", "is not in the range 0<=x<=4294967295"),
        ("--seed", "-5", "is not in the range 0<=x<=4294967295"),
        ("--max-minutes", "1e12", "is not a number of minutes from 1/3600 to 596523"),
        ("--max-minutes", "inf", "is not a number of minutes"),
        ("--max-minutes", "nan", "is not a number of minutes"),
        ("--max-minutes", "1e-9", "is not a number of minutes"),
        ("--speed", "nan", "is not a speed from 0.01 to 100"),
    ],
)
def test_record_flags_are_range_checked(
    flag: str, value: str, words: str, tmp_path: Path, no_play: list[str]
) -> None:
    out = tmp_path / "d.h5"
    for mode in (HEADLESS, ("record", "--game", "breakout")):
        result = run(*mode, "--out", str(out), flag, value)
        assert result.exit_code == 2
        assert f"Invalid value for '{flag}': {value} {words}" in error_line(result)
    assert not out.exists() and not no_play


def test_the_validator_accepts_every_seed_the_recorder_accepts(tmp_path: Path) -> None:
    out = tmp_path / "d.h5"
    result = run(*HEADLESS, "--out", str(out), "--episodes", "2", "--seed", "4294967295",
                 "--max-minutes", "0.02")  # fmt: skip
    assert result.exit_code == 0, result.output
    with DemoFile(out) as demos:
        assert [e.seed for e in demos.episodes] == [2**32 - 1, 2**32]
    assert validate(out, frames=True).problems == []


@pytest.mark.parametrize("keyboard", [False, True])
def test_record_refuses_an_out_that_cannot_take_the_play(
    keyboard: bool, tmp_path: Path, no_play: list[str]
) -> None:
    mode = ("record", "--game", "breakout") if keyboard else HEADLESS
    read_only = tmp_path / "ro.h5"
    shutil.copy(V1, read_only)
    read_only.chmod(0o444)
    invalid = write_synthetic(tmp_path / "nan.h5", [synthetic_episode(10, seed=s) for s in (0, 1)])
    with h5py.File(invalid, "a") as f:
        f["episode_1/rewards"][3] = np.nan
    other = write_synthetic(tmp_path / "other.h5", [synthetic_episode(5)],
                            SETTINGS.__class__(game="pong"))  # fmt: skip
    (tmp_path / "existing.h5").write_bytes(V1.read_bytes())
    cases = {
        str(read_only): "the file is read-only, so nothing could be saved to it",
        str(invalid): "not a valid demo file (episode_1: rewards: 1 NaN or infinite values",
        str(other): "recorded with other settings (game: 'breakout' != 'pong'); record with",
        str(tmp_path / "existing.h5" / "x.h5"): f"{tmp_path / 'existing.h5'} is a file, not a",
        str(tmp_path): "is a folder, not a demo file",
    }
    before = {p: sha256(Path(p)) for p in cases}
    for out, words in cases.items():
        result = run(*mode, "--out", out, "--max-minutes", "30")  # the files' 108,000 frames
        assert result.exit_code == 1
        line = error_line(result)
        assert line.startswith(f"Error: --out {out}: ") and words in line, line
    assert not no_play
    assert {p: sha256(Path(p)) for p in cases} == before


# --- inspect and eval: outputs checked before the work ---------------------------------------
@pytest.mark.parametrize("fps", ["0", "-5", "inf", "nan"])
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_inspect_video_fps_is_checked(fps: str, suffix: str, tmp_path: Path) -> None:
    video = tmp_path / f"v{suffix}"
    result = run("inspect", str(V1), "--video", str(video), "--episode", "0", "--fps", fps)
    assert result.exit_code == 2
    assert f"Invalid value for '--fps': {fps} is not a frame rate from 0.1 to 240" in (
        error_line(result)
    )
    assert not video.exists()


def unwritable_folder(tmp_path: Path) -> Path:
    if os.geteuid() != 0:
        folder = tmp_path / "locked"
        folder.mkdir()
        folder.chmod(0o500)
        return folder
    if os.access("/sys", os.W_OK) and Path("/sys").is_dir():  # root: a place even root
        try:  # cannot create files in
            (Path("/sys") / "dqfd-test").touch()
        except OSError:
            return Path("/sys")
    pytest.skip("no folder that this user cannot write")


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import tiny_cartpole_run

    return tiny_cartpole_run(tmp_path_factory.mktemp("cp"), steps=10)


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_eval_video_into_an_unwritable_folder(
    suffix: str, cartpole_run: Path, tmp_path: Path
) -> None:
    video = unwritable_folder(tmp_path) / f"e{suffix}"
    proc = subprocess.run(
        [sys.executable, "-m", "cli", "eval", str(cartpole_run), "--episodes", "1",
         "--max-steps", "5", "--video", str(video)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1
    assert proc.stderr.splitlines() == [f"Error: {video}: cannot write the video here "
                                        "(Permission denied)"]  # fmt: skip
    assert proc.stdout == ""  # refused before any episode was played


def test_inspect_output_closed_early_exits_quietly() -> None:
    for args in ([], ["--json"]):
        proc = subprocess.Popen(
            [sys.executable, "-m", "cli", "inspect", str(V1), *args],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        proc.stdout.close()  # `| head` that has read what it wanted
        err = proc.stderr.read()
        assert proc.wait(timeout=120) == 0 and err == b"", err


# --- train ---------------------------------------------------------------------------------
# 100,000 samples x 3 stacks x 4x84x84 values x (1 uint8 + 4 float32 or 2 bfloat16) bytes
@pytest.mark.parametrize(("precision", "gb"), [("fp32", "42.3"), ("bf16", "25.4")])
def test_train_refuses_a_batch_that_cannot_fit(
    precision: str, gb: str, tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setattr("dqfd.memory.available_bytes", lambda: 8 * 10**9)
    out = tmp_path / "run"
    result = run("train", "--no-verdict", "--demos", str(V1), "--out", str(out), "--quiet",
                 "--batch-size", "100000", "--precision", precision)  # fmt: skip
    assert result.exit_code == 1
    assert error_line(result) == (
        f"Error: --batch-size 100000: one update needs at least {gb} GB of memory for its "
        "states alone, and 8.0 GB is available"
    )
    assert not out.exists()


@pytest.mark.parametrize("flag", ["--alpha", "--lr", "--gamma", "--margin"])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_train_refuses_non_finite_numbers(flag: str, value: str, tmp_path: Path) -> None:
    from dqfd.config import Config

    out = tmp_path / "run"
    result = run("train", "--no-verdict",
                 "--demos", str(V1), "--out", str(out), "--quiet", flag, value)
    assert result.exit_code == 2
    assert f"Invalid value for '{flag}': {value} is not a finite number" in error_line(result)
    assert not out.exists()
    name = flag[2:].replace("-", "_")
    with pytest.raises(ValueError, match=f"{name} must be a finite number, got {value}"):
        Config(**{name: float(value)})  # a config.json with NaN is refused too


def test_ctrl_c_while_recording_exits_130_after_saving(tmp_path: Path) -> None:
    out = tmp_path / "d.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli", *HEADLESS, "--out", str(out), "--episodes", "1000",
         "--max-minutes", "0.1"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    for line in proc.stdout:
        if line.startswith("[1/1000]"):
            break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err
    assert f"interrupted: every episode finished before Ctrl-C is saved in {out}" in err
    assert validate(out, frames=True).ok and len(DemoFile(out).episodes) >= 1


def test_ctrl_c_in_the_keyboard_recorder_exits_130(tmp_path: Path, monkeypatch) -> None:
    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr("recorder.play.KeyboardRecorder.run", interrupted)
    out = tmp_path / "d.h5"
    result = run("record", "--game", "breakout", "--out", str(out))
    assert result.exit_code == 130
    assert f"interrupted: every episode finished before Ctrl-C is saved in {out}" in (
        result.stderr
    )


def test_experiments_treat_exit_130_as_interrupted(tmp_path: Path, capsys, monkeypatch) -> None:
    from experiments import run as sweep

    tb = sweep.Testbed("t", "t", "MountainCar-v0", "x.h5", [], ["a"], [0])
    jobs = [sweep.Job(tb, "a", 0, tmp_path / "t" / "a-s0")]
    monkeypatch.setattr(sweep.Job, "command",
                        lambda self: [sys.executable, "-c", "raise SystemExit(130)"])  # fmt: skip
    assert sweep.execute(jobs, parallel=1) == 0  # not a failure
    out = capsys.readouterr().out
    assert "interrupted t a seed 0; it runs again next time" in out and "FAILED" not in out
    assert [j.preset for j in sweep.plan([tb], tmp_path)] == ["a"]


# --- concurrent readers and writers ----------------------------------------------------------
HOLDER = r"""
import sys, time
sys.path[:0] = ["tests", "."]
import datasets.writer as W
from synthetic import SETTINGS, synthetic_episode

slow = sys.argv[2] == "slow"
write_group = W._write_group

def slow_group(*args):
    write_group(*args)
    if slow:
        print("writing", flush=True)  # the group is half made, the file open
        time.sleep(2.0)

W._write_group = slow_group
writer = W.DemoWriter(sys.argv[1], SETTINGS)
writer.write(synthetic_episode(30, seed=9))
print("written", flush=True)
sys.stdin.read()  # hold the writer (and its lock) until the test closes stdin
"""


def holder(path: Path, slow: bool) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(path), "slow" if slow else "fast"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout.readline().strip() == ("writing" if slow else "written")
    return proc


def test_a_second_recorder_is_refused_up_front(tmp_path: Path, no_play: list[str]) -> None:
    from datasets.locks import FileBusyError
    from datasets.writer import DemoWriter

    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(10)])
    proc = holder(path, slow=False)
    try:
        digest = sha256(path)
        for mode in (HEADLESS, ("record", "--game", "breakout")):
            result = run(*mode, "--out", str(path))
            assert result.exit_code == 1
            assert error_line(result) == f"Error: --out {path}: pid {proc.pid} is recording into it"
        with pytest.raises(FileBusyError, match=f"pid {proc.pid} is writing to it"):
            DemoWriter(path, SETTINGS)
        assert sha256(path) == digest and not no_play
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)
    DemoWriter(path, SETTINGS).close()  # free again once the recorder is gone
    from datasets.locks import lock_path

    assert not lock_path(path).exists()  # released with the writer


def test_inspect_waits_for_the_episode_being_written(tmp_path: Path) -> None:
    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(10)])
    proc = holder(path, slow=True)
    try:
        t0 = time.monotonic()
        result = run("inspect", str(path), "--json")
        waited = time.monotonic() - t0
        assert proc.stdout.readline().strip() == "written"
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert [e["steps"] for e in doc["episodes"]] == [10, 30]  # the new episode, whole
    assert doc["validation"]["problems"] == []
    assert waited > 0.5
    assert (
        f"Warning: {path}: pid {proc.pid} is recording into this file; shown are the episodes "
        "it had finished writing" in result.stderr
    )


# --- export and import -----------------------------------------------------------------------
@pytest.fixture
def breakout(tmp_path: Path) -> Path:
    path = tmp_path / "b.h5"
    shutil.copy(V1, path)
    return path


def _mixed_games(f: h5py.File) -> None:
    s = json.loads(f["episode_1"].attrs["settings"])
    s["game"] = "pong"
    f["episode_1"].attrs["settings"] = json.dumps(s, sort_keys=True)


@pytest.mark.parametrize(
    "edit, words",
    [
        (_mixed_games, "episode_1: settings: differ from the file's (game: 'pong' != 'breakout')"),
        (lambda f: f["episode_0/actions"].__setitem__(2, -1), "episode_0: actions: 1 out of"),
        (lambda f: f["episode_1/rewards"].__setitem__(4, np.nan), "episode_1: rewards: 1 NaN"),
    ],
)
def test_export_refuses_a_file_inspect_rejects(edit, words, breakout: Path, tmp_path) -> None:
    pytest.importorskip("minari")
    with h5py.File(breakout, "a") as f:
        edit(f)
    digest = sha256(breakout)
    root = tmp_path / "mroot"
    result = run("export", "minari", str(breakout), "--dataset-id", "dqfd/b-v0",
                 "--root", str(root))  # fmt: skip
    assert result.exit_code == 1
    line = error_line(result)
    assert line.startswith(f"Error: {breakout}: {words}")
    assert "not exporting an invalid file" in line
    assert not (root / "dqfd").exists() and sha256(breakout) == digest


@pytest.mark.parametrize("how", ["--root", "MINARI_DATASETS_PATH"])
def test_export_and_import_with_a_relative_root(how: str, breakout: Path, tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.chdir(tmp_path)
    if how == "--root":
        args, monkeypatch_env = ["--root", "mroot"], None
    else:
        args, monkeypatch_env = [], "mroot"
        monkeypatch.setenv("MINARI_DATASETS_PATH", monkeypatch_env)
    result = run("export", "minari", str(breakout), "--dataset-id", "dqfd/b-v0", *args)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "mroot" / "dqfd" / "b-v0" / "data" / "main_data.hdf5").exists()
    result = run("import", "minari", "dqfd/b-v0", "--out", "back.h5", *args)
    assert result.exit_code == 0, result.output
    with DemoFile(tmp_path / "back.h5") as back, DemoFile(breakout) as original:
        for i in range(len(original)):
            assert np.array_equal(back.load(i).observations, original.load(i).observations)


@pytest.fixture
def exported(breakout: Path, tmp_path: Path) -> Path:
    pytest.importorskip("minari")
    root = tmp_path / "mroot"
    assert run("export", "minari", str(breakout), "--dataset-id", "dqfd/b-v0",
               "--root", str(root)).exit_code == 0  # fmt: skip
    return root


def test_import_game_must_match_the_dataset(exported: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.h5"
    result = run("import", "minari", "dqfd/b-v0", "--root", str(exported), "--game", "pong",
                 "--out", str(out))  # fmt: skip
    assert result.exit_code == 1
    assert error_line(result) == (
        "Error: dqfd/b-v0: --game pong names Pong, but the dataset is of Breakout (--game is for "
        "datasets that do not say their game)"
    )
    assert not out.exists()


def test_import_names_the_dataset_and_file_it_cannot_take(exported: Path, tmp_path) -> None:
    data = exported / "dqfd" / "b-v0" / "data" / "main_data.hdf5"
    out = tmp_path / "out.h5"
    with h5py.File(data, "a") as f:
        f["episode_1/rewards"][4] = np.nan
    result = run("import", "minari", "dqfd/b-v0", "--root", str(exported), "--out", str(out))
    assert result.exit_code == 1
    assert error_line(result).startswith(
        f"Error: dqfd/b-v0 ({data}) episode 1: rewards: 1 NaN, infinite or beyond float32 "
        "(first at step 4: nan)"
    )
    assert not out.exists()
    os.truncate(data, data.stat().st_size // 2)
    result = run("import", "minari", "dqfd/b-v0", "--root", str(exported), "--out", str(out))
    assert result.exit_code == 1
    line = error_line(result)
    assert line.startswith(f"Error: dqfd/b-v0: {data} cannot be read (truncated or damaged?)")
    assert not out.exists()


@pytest.fixture(scope="module")
def screens() -> np.ndarray:
    from importer_fixtures import play_frames

    return play_frames("breakout", [1, 0, 3])[0]  # 13 real screens


def test_import_rewards_beyond_float32_name_the_line(screens: np.ndarray, tmp_path: Path) -> None:
    from importer_fixtures import atari_head_trial, grand_challenge_trajectory

    def head(rewards: list[float]) -> Path:
        rows = [(f"RZ_1_{i + 1}", 0, 0, 50, rewards[i], 0, "80,100") for i in range(13)]
        return atari_head_trial(tmp_path / "head", "100_RZ_1_Aug-24-11-44-38", rows, list(screens))

    def challenge(rewards: list[float]) -> Path:
        rows = [(i, rewards[i], 0, 0, 0) for i in range(13)]
        return grand_challenge_trajectory(tmp_path / "gc", "breakout", 1, rows, list(screens))

    one = [0.0] * 13
    one[3] = 1e300
    two = [0.0] * 13
    two[4] = two[5] = 3e38  # each fits a float32, their step's sum does not
    out = tmp_path / "out.h5"
    cases = ((head, "atari-head", "unclipped_reward", 5), (challenge, "atari-grand-challenge",
             "reward", 6))  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning on the way
        for make, cmd, name, line_no in cases:
            for rewards, words, at in (
                (one, f"{name} '1e+300' is beyond a float32 (largest 3.4e+38)", line_no),
                (two, "the rewards of one step (from this row) add up to 6e+38, beyond a "
                 "float32", line_no + 1),
            ):  # fmt: skip
                path = make(rewards)
                arg = path if cmd == "atari-head" else tmp_path / "gc"
                result = run("import", cmd, str(arg), "--game", "breakout", "--out", str(out))
                assert result.exit_code == 1
                assert error_line(result) == f"Error: {path}:{at}: {words}"
    assert not out.exists()
