"""Corruption is caught: Fletcher-32 checksums in format version 2, `dqfd inspect` reading every
chunk of every episode, version 1 files still read, and package versions compared on read."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import REPO, write_demos
from synthetic import SETTINGS, reseal, synthetic_episode, write_synthetic

from cli import main
from datasets.env import EnvSettings
from datasets.reader import DemoFile
from datasets.replay_check import replay_check
from datasets.validate import validate
from datasets.writer import DemoWriter

V1 = REPO / "tests" / "data" / "v1_demos.h5"  # written by the version 1 writer


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def inspect(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, ["inspect", *args])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    return result.exit_code, result.stdout, result.stderr


def damage(path: Path, dataset: str, chunk: int, edit: Callable[[bytearray, int, int], None]):
    """Edit the stored bytes of one chunk of `dataset` in place: edit(data, offset, size)."""
    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info(chunk)
    data = bytearray(path.read_bytes())
    edit(data, info.byte_offset, info.size)
    path.write_bytes(bytes(data))


def flip_bit(data: bytearray, offset: int, size: int) -> None:
    data[offset] ^= 1  # action 0 of the episode changes by one: still a valid action


def zero_64k(data: bytearray, offset: int, size: int) -> None:
    n = min(65536, size)
    data[offset : offset + n] = bytes(n)


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    eps = [synthetic_episode(100, seed=s, rewards=[1.0] * 100) for s in range(3)]
    return write_synthetic(tmp_path_factory.mktemp("honest") / "demos.h5", eps)


@pytest.fixture
def copy(honest: Path, tmp_path: Path) -> Path:
    path = tmp_path / "demos.h5"
    shutil.copy(honest, path)
    return path


def errors(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("Error:")]


def test_a_flipped_bit_in_a_small_column_is_caught(copy: Path) -> None:
    # Without checksums this edit is undetectable: the action stays in range.
    with h5py.File(copy, "r") as f:
        before = int(f["episode_1/actions"][0])
    damage(copy, "episode_1/actions", 0, flip_bit)
    digest = sha256(copy)
    for flags in ([], ["--quick"]):
        code, out, err = inspect(str(copy), *flags)
        assert code == 1
        assert errors(err) == [
            f"Error: {copy}: episode_1: actions: cannot be read (damaged data: its checksum or "
            "decompression failed)"
        ]
        assert "Validation: 1 problem" in out
    assert sha256(copy) == digest
    with h5py.File(copy, "r") as f:  # the edit really was a valid action (no checksum check)
        raw = f["episode_1/actions"].id.read_direct_chunk((0,))[1]
    assert np.frombuffer(raw[:4], np.int32)[0] == before ^ 1


def test_zeroed_frames_fail_plain_inspect_and_quick_skips_them(copy: Path) -> None:
    damage(copy, "episode_1/observations", 1, zero_64k)
    damage(copy, "episode_1/observations", 3, zero_64k)
    digest = sha256(copy)
    code, out, err = inspect(str(copy))
    assert code == 1
    assert errors(err) == [
        f"Error: {copy}: episode_1: observations: rows 32..63 and 1 more chunk cannot be read "
        "(damaged data: its checksum or decompression failed)"
    ]
    assert "every chunk was read and checked" in out
    code, out, err = inspect(str(copy), "--quick")
    assert code == 0 and err == ""
    assert "Checksums: Fletcher-32 on every chunk; the frames were not read (--quick)" in out
    assert sha256(copy) == digest
    with DemoFile(copy) as demos:  # and the trainer's loader names the place too
        with pytest.raises(Exception, match="episode_1: observations: cannot be read"):
            demos.load(1)


def test_each_damaged_episode_and_dataset_is_named(copy: Path) -> None:
    damage(copy, "episode_0/rewards", 0, flip_bit)
    damage(copy, "episode_2/observations", 0, zero_64k)
    damage(copy, "episode_2/lives", 0, flip_bit)
    code, _, err = inspect(str(copy), "--json")
    assert code == 1
    where = [line.split(": ")[2:4] for line in errors(err)]
    assert where == [["episode_0", "rewards"], ["episode_2", "observations"],
                     ["episode_2", "lives"]]  # fmt: skip


def test_version_1_files_still_read_validate_and_replay(tmp_path: Path) -> None:
    with DemoFile(V1) as demos:
        assert demos.version == 1 and not demos.checksums
        assert demos.settings == EnvSettings(game="breakout")  # "ale_version" read as env_version
        assert json.loads(demos.attrs["settings"])["ale_version"] == "v5"
        assert [e.length for e in demos.episodes] == [12, 12]
        assert all(r.ok for r in replay_check(demos))
    assert validate(V1, frames=True).problems == []
    code, out, err = inspect(str(V1))
    assert code == 0 and err == ""
    assert "Checksums: none (format version 1): damage that still decompresses cannot" in out
    code, out, _ = inspect(str(V1), "--json")
    doc = json.loads(out)
    assert doc["format_version"] == 1 and doc["checksums"] is False


def test_appending_to_a_version_1_file_keeps_it_version_1(tmp_path: Path) -> None:
    path = tmp_path / "old.h5"
    shutil.copy(V1, path)
    with DemoFile(V1) as demos:
        old = [demos.load(i) for i in range(len(demos))]
    writer = DemoWriter(path, SETTINGS)
    assert writer.version == 1
    writer.write(synthetic_episode(40, seed=7))
    with DemoFile(path) as demos:
        assert demos.version == 1 and len(demos) == 3
        for i, ep in enumerate(old):
            assert np.array_equal(demos.load(i).observations, ep.observations)
        g = demos.group(2)
        assert not any(g[k].fletcher32 for k in g)
        assert g["actions"].chunks is None  # contiguous, as version 1 writes columns
        assert "ale_version" in json.loads(g.attrs["settings"])
    assert validate(path, frames=True).problems == []


def test_seeds_the_writer_accepts_are_the_seeds_the_validator_accepts(tmp_path: Path) -> None:
    path = write_synthetic(tmp_path / "d.h5", [synthetic_episode(5, seed=2**63 - 1)])
    assert validate(path).problems == []  # the largest int64 seed used to be "not an integer"
    digest = sha256(path)
    writer = DemoWriter(path, SETTINGS)
    for seed in (2**63, -2):
        ep = synthetic_episode(5)
        ep.seed = seed
        with pytest.raises(ValueError, match=f"seed {seed} is not an integer in -1.."):
            writer.write(ep)
    assert sha256(path) == digest  # refused before the file was opened: no _writing_ group


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 40-step random Breakout episodes (5 lives all along)."""
    return write_demos(tmp_path_factory.mktemp("real") / "breakout.h5", max_steps=40)


def test_replay_compares_lives(real: Path, tmp_path: Path) -> None:
    path = tmp_path / "lives.h5"
    shutil.copy(real, path)
    with h5py.File(path, "a") as f:
        assert f["episode_1/lives"][12] == 5
        f["episode_1/lives"][12] = 4  # well formed, but not what the game said
    assert not validate(path).ok  # the digest of lives differs
    assert validate(reseal(path), frames=True).ok
    r = replay_check(path)[1]
    assert (r.ok, r.step, r.field, r.index) == (False, 12, "lives", 12)
    code, out, _ = inspect(str(path), "--replay")
    assert code == 1
    out = " ".join(out.split())  # rich wraps long lines
    assert "episode_1: replay differs at step 12: lives[12] is 4 in the file, 5 from the" in out


def test_replay_read_errors_name_the_file_and_episode(real: Path, tmp_path: Path) -> None:
    path = tmp_path / "damaged.h5"
    shutil.copy(real, path)
    damage(path, "episode_1/observations", 1, zero_64k)
    digest = sha256(path)
    code, out, err = inspect(str(path), "--quick", "--replay")
    assert code == 1 and "Traceback" not in err
    out = " ".join(out.split())  # rich wraps long lines
    assert (
        f"Replay check: episode_1: observations: cannot be read from {path} (rows 0..40): "
        "damaged data: its checksum or decompression failed" in out
    )
    assert sha256(path) == digest


def test_version_differences_warn_one_line_each(copy: Path, tmp_path: Path) -> None:
    from datasets.provenance import tool_versions

    now = tool_versions(SETTINGS)
    with h5py.File(copy, "a") as f:
        f.attrs["ale_version"] = "0.9.0"
        f.attrs["opencv_version"] = "4.0.0"
        f.attrs["rom_md5"] = "0" * 32
    reseal(copy)  # as a file written by those versions would be
    expected = [
        f"Warning: {copy}: written with ale-py 0.9.0, running ale-py {now['ale_version']}; "
        "replays may differ",
        f"Warning: {copy}: written with opencv 4.0.0, running opencv {now['opencv_version']}; "
        "replays may differ",
        f"Warning: {copy}: written with the breakout ROM of MD5 {'0' * 32}, the installed ROM's "
        f"MD5 is {now['rom_md5']}; replays may differ",
    ]
    for flags in ([], ["--replay", "--quick"]):
        code, out, err = inspect(str(copy), *flags)
        assert [line for line in err.splitlines() if line.startswith("Warning:")] == expected
        assert "Validation: OK" in out
    code, out, _ = inspect(str(copy), "--json")
    assert code == 0 and json.loads(out)["version_warnings"] == [w[9:] for w in expected]
    result = CliRunner().invoke(
        main,
        ["train", "--no-verdict", "--demos", str(copy), "--out", str(tmp_path / "run"), "--quiet",
         "--pretrain-updates", "1", "--steps", "0", "--batch-size", "2", "--replay-capacity", "20"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert [line for line in result.stderr.splitlines() if line.startswith("Warning:")] == expected
