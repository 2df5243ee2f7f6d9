"""Validation reports every problem of a demo file with file, episode and field."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from synthetic import synthetic_episode, write_synthetic

from datasets.env import EnvSettings, settings_for
from datasets.episode import rollout
from datasets.reader import DemoFile
from datasets.validate import validate


@pytest.fixture
def good(tmp_path: Path) -> Path:
    eps = [
        synthetic_episode(20, seed=0, rewards=[0] * 19 + [5]),
        synthetic_episode(30, seed=1, rewards=[1, -2] + [0] * 28, end_reason="time_limit"),
        synthetic_episode(10, seed=2, end_reason="player"),
    ]
    return write_synthetic(tmp_path / "good.h5", eps)


def tampered(src: Path, edit) -> Path:
    dst = src.with_name("bad.h5")
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        edit(f)
    return dst


def fields(report) -> list[tuple[str | None, str]]:
    return [(p.episode, p.field) for p in report.errors]


def test_honest_file_is_valid(good: Path) -> None:
    report = validate(good, frames=True)
    assert report.ok and report.problems == []
    with DemoFile(good) as demos:  # an open DemoFile works too
        assert validate(demos).ok


def test_gym_episode_is_valid(tmp_path: Path) -> None:
    from datasets.env import make_env
    from recorder.scripted import make_scripted

    settings = settings_for("CartPole-v1")
    env = make_env(settings)
    ep = rollout(settings, make_scripted("cartpole", env), seed=3, source="policy:cartpole",
                 max_steps=40, env=env)  # fmt: skip
    path = write_synthetic(tmp_path / "cp.h5", [ep], settings)
    assert validate(path, frames=True).ok


def replace(f: h5py.File, name: str, data: np.ndarray) -> None:
    attrs = dict(f[name].attrs)
    del f[name]
    f[name] = data
    f[name].attrs.update(attrs)


CASES = {
    # name: (edit, expected (episode, field), words in the message)
    "nan reward": (
        lambda f: f["episode_0/rewards"].__setitem__(4, np.nan),
        ("episode_0", "rewards"),
        "1 NaN or infinite values (first at step 4",
    ),
    "inf reward": (
        lambda f: f["episode_1/rewards"].__setitem__(7, np.inf),
        ("episode_1", "rewards"),
        "first at step 7",
    ),
    "log reward mismatch": (
        lambda f: f["episode_1/log_rewards"].__setitem__(1, -2.0),  # log1p(2) = 1.0986
        ("episode_1", "log_rewards"),
        "first at step 1: -2, expected -1.09861",
    ),
    "action out of range": (
        lambda f: f["episode_2/actions"].__setitem__(3, 18),
        ("episode_2", "actions"),
        "out of range 0..17 (first at step 3: 18)",
    ),
    "negative action": (
        lambda f: f["episode_2/actions"].__setitem__(0, -1),
        ("episode_2", "actions"),
        "first at step 0: -1",
    ),
    "early terminal": (
        lambda f: f["episode_0/terminations"].__setitem__(5, True),
        ("episode_0", "terminations"),
        "flag set at step 5, before the last step (19)",
    ),
    "last step open": (
        lambda f: f["episode_2/truncations"].__setitem__(9, False),
        ("episode_2", "terminations"),
        "neither terminated nor truncated",
    ),
    "game over not terminated": (
        lambda f: (
            f["episode_0/terminations"].__setitem__(19, False),
            f["episode_0/truncations"].__setitem__(19, True),
        ),
        ("episode_0", "end_reason"),
        "game_over",
    ),
    "goal reached not terminated": (
        lambda f: f["episode_1"].attrs.__setitem__("end_reason", "goal_reached"),
        ("episode_1", "end_reason"),
        "goal_reached, but the last step is not terminated",
    ),
    "score attribute": (
        lambda f: f["episode_0"].attrs.__setitem__("score", 6.0),
        ("episode_0", "score"),
        "attribute says 6, the rewards sum to 5",
    ),
    "length attribute": (
        lambda f: f["episode_1"].attrs.__setitem__("length", 31),
        ("episode_1", "length"),
        "attribute says 31, the datasets have 30",
    ),
    "short column": (
        lambda f: replace(f, "episode_1/lives", np.zeros(29, np.int32)),
        ("episode_1", "lives"),
        "29 rows, but the episode has 30 steps",
    ),
    "observation rows": (
        lambda f: replace(f, "episode_2/observations", np.zeros((10, 84, 84), np.uint8)),
        ("episode_2", "observations"),
        "10 rows, expected 11",
    ),
    "wrong dtype": (
        lambda f: replace(f, "episode_0/actions", f["episode_0/actions"][()].astype(np.int64)),
        ("episode_0", "actions"),
        "dtype int64, expected int32",
    ),
    "wrong frame dtype": (
        lambda f: replace(f, "episode_0/observations", f["episode_0/observations"][()] * 1.0),
        ("episode_0", "observations"),
        "dtype float64, expected uint8",
    ),
    "wrong frame shape": (
        lambda f: replace(f, "episode_0/observations", np.zeros((21, 80, 80), np.uint8)),
        ("episode_0", "observations"),
        "shape (21, 80, 80)",
    ),
    "missing dataset": (
        lambda f: f["episode_1"].__delitem__("truncations"),
        ("episode_1", "truncations"),
        "dataset missing",
    ),
    "missing attribute": (
        lambda f: f["episode_2"].attrs.__delitem__("seed"),
        ("episode_2", "seed"),
        "attribute missing",
    ),
    "bad end reason": (
        lambda f: f["episode_2"].attrs.__setitem__("end_reason", "bored"),
        ("episode_2", "end_reason"),
        "'bored' is not one of",
    ),
    "bad source": (
        lambda f: f["episode_2"].attrs.__setitem__("source", "policy:"),
        ("episode_2", "source"),
        "'policy:' is not",
    ),
    "episode settings differ": (
        lambda f: f["episode_1"].attrs.__setitem__(
            "settings", EnvSettings(game="breakout", frame_skip=3).to_json()
        ),
        ("episode_1", "settings"),
        "frame_skip: 3 != 4",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_problem_is_reported_once_with_its_place(good: Path, case: str) -> None:
    edit, where, words = CASES[case]
    report = validate(tampered(good, edit))
    assert not report.ok
    assert fields(report) == [where], [str(p) for p in report.problems]
    p = report.errors[0]
    assert p.file == str(good.with_name("bad.h5"))
    assert words in p.message
    assert str(p).startswith(f"{p.file}: {where[0]}: {where[1]}: ")
    assert where[0] in report.invalid_episodes


def test_every_problem_is_reported_not_only_the_first(good: Path) -> None:
    def edit(f: h5py.File) -> None:
        f["episode_0/rewards"][4] = np.nan
        f["episode_0/actions"][2] = 99
        f["episode_1/log_rewards"][0] = 3.0
        f["episode_2"].attrs["end_reason"] = "bored"
        del f["episode_2"].attrs["length"]  # DemoFile(strict) could not even list this one
        f["episode_2/terminations"][1] = True

    report = validate(tampered(good, edit))
    assert sorted(fields(report)) == sorted(
        [
            ("episode_0", "rewards"),
            ("episode_0", "actions"),
            ("episode_1", "log_rewards"),
            ("episode_2", "end_reason"),
            ("episode_2", "length"),
            ("episode_2", "terminations"),
        ]
    )
    assert report.invalid_episodes == {"episode_0", "episode_1", "episode_2"}
    doc = json.loads(json.dumps(report.to_dict()))
    assert doc["ok"] is False and len(doc["problems"]) == 6


def test_leftover_temp_group_is_only_a_warning(good: Path) -> None:
    path = tampered(good, lambda f: f.create_group("_writing_3"))
    report = validate(path)
    assert report.ok
    assert [(p.field, p.severity) for p in report.problems] == [("_writing_3", "warning")]


def test_unopenable_file_gives_one_problem(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("hello\n")
    report = validate(path)
    assert [str(p) for p in report.problems] == [f"{path}: file: not an HDF5 file"]


def test_frames_option_reads_vector_observations(tmp_path: Path) -> None:
    settings = settings_for("CartPole-v1")
    ep = rollout(settings, lambda o, i: 0, seed=1, source="policy:left", max_steps=30)
    path = write_synthetic(tmp_path / "cp.h5", [ep], settings)
    with h5py.File(path, "a") as f:
        f["episode_0/observations"][3, 1] = np.nan
    assert validate(path).ok  # frames are not read by default
    report = validate(path, frames=True)
    assert fields(report) == [("episode_0", "observations")]
    assert "non-finite" in report.errors[0].message
