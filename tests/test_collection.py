"""Iterate, filter and merge episodes across demo files."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from synthetic import synthetic_episode, write_synthetic
from test_format import assert_same_episode

from datasets.collection import EpisodeFilter, iter_episodes, merge, select
from datasets.env import EnvSettings
from datasets.reader import DemoFile
from datasets.validate import validate
from datasets.writer import SettingsMismatchError


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def eps_a() -> list:
    # scores 0, 6, 20; lengths 10, 12, 20; sources policy:a, human-keyboard, policy:b
    return [
        synthetic_episode(10, seed=0, source="policy:a"),
        synthetic_episode(12, seed=1, rewards=[0.5] * 12, source="human-keyboard", rgb=True),
        synthetic_episode(20, seed=2, rewards=[1] * 20, source="policy:b", end_reason="player"),
    ]


def eps_b() -> list:
    return [
        synthetic_episode(15, seed=10, rewards=[-1] * 15, source="import:atari-head"),
        synthetic_episode(8, seed=11, rewards=[2] * 8, source="human-keyboard"),
    ]


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    return write_synthetic(tmp_path / "a.h5", eps_a()), write_synthetic(tmp_path / "b.h5", eps_b())


@pytest.mark.parametrize(
    ("flt", "positions"),
    [
        (EpisodeFilter(), [0, 1, 2]),
        (EpisodeFilter(min_score=6), [1, 2]),
        (EpisodeFilter(max_score=6), [0, 1]),
        (EpisodeFilter(min_score=1, max_score=10), [1]),
        (EpisodeFilter(source="policy:*"), [0, 2]),
        (EpisodeFilter(source="human-keyboard"), [1]),
        (EpisodeFilter(min_length=12), [1, 2]),
        (EpisodeFilter(max_length=11), [0]),
        (EpisodeFilter(end_reason="player"), [2]),
        (EpisodeFilter(source="policy:*", min_length=15), [2]),
    ],
)
def test_filters(files: tuple[Path, Path], flt: EpisodeFilter, positions: list[int]) -> None:
    with DemoFile(files[0]) as demos:
        assert select(demos, flt) == positions
        # brute force over the loaded data agrees with the attribute-only filter
        brute = [
            i
            for i in range(len(demos))
            if (flt.min_score is None or demos.load(i).score >= flt.min_score)
            and (flt.max_score is None or demos.load(i).score <= flt.max_score)
            and (flt.min_length is None or demos.load(i).length >= flt.min_length)
            and (flt.max_length is None or demos.load(i).length <= flt.max_length)
            and (flt.source is None or demos.load(i).source.startswith(flt.source.rstrip("*")))
            and (flt.end_reason is None or demos.load(i).end_reason == flt.end_reason)
        ]
        assert brute == positions


def test_iter_episodes_over_files(files: tuple[Path, Path]) -> None:
    got = list(iter_episodes(list(files), EpisodeFilter(source="human-keyboard")))
    assert [(p.name, info.name) for p, info, _ in got] == [
        ("a.h5", "episode_1"),
        ("b.h5", "episode_1"),
    ]
    assert_same_episode(got[0][2], dataclasses.replace(eps_a()[1], rgb=None))
    assert_same_episode(got[1][2], eps_b()[1])
    assert len(list(iter_episodes(files[0]))) == 3


def test_merge_copies_episodes_in_order(files: tuple[Path, Path], tmp_path: Path) -> None:
    before = [digest(p) for p in files]
    out = tmp_path / "out" / "merged.h5"
    seen: list[tuple[int, int]] = []
    result = merge(files, out, progress=lambda d, t: seen.append((d, t)))
    assert result.episodes == 5 and seen[-1] == (5, 5)
    assert [digest(p) for p in files] == before  # inputs untouched
    with DemoFile(out) as demos:
        assert len(demos) == 5
        for i, ep in enumerate(eps_a() + eps_b()):
            assert_same_episode(demos.load(i, rgb=True), ep)
    assert validate(out, frames=True).ok


def test_merge_with_filter_and_without_rgb_appends(
    files: tuple[Path, Path], tmp_path: Path
) -> None:
    out = tmp_path / "merged.h5"
    merge([files[0]], out, EpisodeFilter(min_score=5))
    result = merge([files[1]], out, EpisodeFilter(min_score=5), rgb=False)  # appends
    assert result.written == {str(files[1]): 1} and result.skipped == {str(files[1]): 1}
    with DemoFile(out) as demos:
        assert [e.score for e in demos.episodes] == [6.0, 20.0, 16.0]
        assert [e.has_rgb for e in demos.episodes] == [True, False, False]
        assert [e.seed for e in demos.episodes] == [1, 2, 11]


def test_merge_refuses_other_settings_and_writes_nothing(
    files: tuple[Path, Path], tmp_path: Path
) -> None:
    other = write_synthetic(
        tmp_path / "c.h5", [synthetic_episode(5)], EnvSettings(game="breakout", noop_max=0)
    )
    out = tmp_path / "merged.h5"
    with pytest.raises(SettingsMismatchError, match="noop_max: 30 != 0"):
        merge([files[0], other], out)
    assert not out.exists()
    # an existing output with other settings is refused too, and stays as it was
    before = digest(other)
    with pytest.raises(SettingsMismatchError):
        merge([files[0]], other)
    assert digest(other) == before


def test_merge_refuses_invalid_input_and_output_as_input(
    files: tuple[Path, Path], tmp_path: Path
) -> None:
    with h5py.File(files[1], "a") as f:
        f["episode_0/rewards"][0] = np.nan
    out = tmp_path / "merged.h5"
    with pytest.raises(ValueError, match="rewards: 1 NaN"):
        merge(files, out)
    assert not out.exists()
    before = digest(files[0])
    with pytest.raises(ValueError, match="cannot also be an input"):
        merge([files[0]], files[0])
    assert digest(files[0]) == before
    with pytest.raises(ValueError, match="at least one"):
        merge([], out)


# --- dqfd merge ------------------------------------------------------------------------------
def merge_cli(*args: str):
    from click.testing import CliRunner

    from cli import main

    result = CliRunner().invoke(main, ["merge", *args])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def error_line(result) -> str:
    lines = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(lines) == 1, result.output
    return lines[0]


def test_merge_command_round_trip(files: tuple[Path, Path], tmp_path: Path) -> None:
    from click.testing import CliRunner

    from cli import main

    before = [digest(p) for p in files]
    out = tmp_path / "new" / "merged.h5"
    result = merge_cli(str(files[0]), str(files[1]), "--out", str(out))
    assert result.exit_code == 0, result.output
    assert f"{out}: merged 5 episodes of 2 files" in result.output
    assert [digest(p) for p in files] == before  # inputs untouched
    inspected = CliRunner().invoke(main, ["inspect", str(out)])
    assert inspected.exit_code == 0, inspected.output
    with DemoFile(out) as demos:
        assert len(demos) == 5
        for i, ep in enumerate(eps_a() + eps_b()):  # both inputs' episodes, in order
            got = demos.load(i, rgb=True)
            assert_same_episode(got, ep)
            assert np.array_equal(got.actions, ep.actions)
            assert np.array_equal(got.rewards, ep.rewards)
            assert np.array_equal(got.observations, ep.observations)
    assert validate(out, frames=True).ok
    assert sorted(p.name for p in out.parent.iterdir()) == ["merged.h5"]  # no temporary, no lock


def test_merge_command_refuses_bad_input_in_one_line(
    files: tuple[Path, Path], tmp_path: Path
) -> None:
    before = [digest(p) for p in files]
    out = tmp_path / "merged.h5"
    missing = tmp_path / "missing.h5"
    result = merge_cli(str(files[0]), str(missing), "--out", str(out))
    assert result.exit_code != 0 and f"{missing}: no such demo file" in error_line(result)
    pong = EnvSettings(game="pong")
    other = write_synthetic(tmp_path / "pong.h5", [synthetic_episode(5)], pong)
    result = merge_cli(str(files[0]), str(other), "--out", str(out))
    assert result.exit_code != 0 and "settings differ" in error_line(result)
    assert "(game: 'breakout' != 'pong')" in error_line(result)
    assert not out.exists() and [digest(p) for p in files] == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "b.h5", "pong.h5"]
    # an existing --out is refused and left as it is, even a demo file of the same settings
    existing = digest(files[1])
    result = merge_cli(str(files[0]), "--out", str(files[1]))
    assert result.exit_code != 0 and "already exists" in error_line(result)
    assert digest(files[1]) == existing
    result = merge_cli(str(files[0]), "--out", str(tmp_path))  # a folder
    assert result.exit_code != 0 and "is a folder" in error_line(result)


def test_merge_new_refuses_an_existing_output(files: tuple[Path, Path], tmp_path: Path) -> None:
    from datasets.collection import merge_new

    before = digest(files[1])
    with pytest.raises(FileExistsError, match="already exists"):
        merge_new([files[0]], files[1])
    assert digest(files[1]) == before
    result = merge_new([files[1], files[0]], tmp_path / "ba.h5", EpisodeFilter(min_score=6))
    assert result.output == tmp_path / "ba.h5" and result.written == {
        str(files[1]): 1, str(files[0]): 2
    }
    with DemoFile(result.output) as demos:
        assert [e.score for e in demos.episodes] == [16.0, 6.0, 20.0]
