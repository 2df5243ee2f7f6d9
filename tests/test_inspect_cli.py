"""`dqfd inspect`: numbers in --json checked against the data, plot and video files."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import imageio.v2 as imageio
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import SAMPLE
from synthetic import reseal, synthetic_episode, write_synthetic

from cli import main
from datasets.env import ATARI_ACTIONS, make_env, settings_for
from datasets.episode import rollout


def inspect(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, ["inspect", *args])
    assert "Traceback" not in result.output
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    eps = [
        synthetic_episode(30, seed=0, rewards=[0, 1, 0, -1, 4] * 6, source="policy:a"),
        synthetic_episode(
            12, seed=1, rewards=[2] * 12, source="human-keyboard", end_reason="player"
        ),
        synthetic_episode(25, seed=2, source="policy:a", end_reason="time_limit"),
    ]
    return write_synthetic(tmp_path_factory.mktemp("insp") / "demos.h5", eps)


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two short Breakout episodes, the second with full-resolution screens."""
    settings = settings_for("breakout")
    path = tmp_path_factory.mktemp("real") / "breakout.h5"
    rng = np.random.default_rng(0)
    eps = []
    for k, keep_rgb in enumerate((False, True)):
        env = make_env(settings, keep_rgb=keep_rgb)
        policy = lambda o, i: int(rng.integers(18))  # noqa: E731
        eps.append(rollout(settings, policy, k, "policy:random", keep_rgb, max_steps=24, env=env))
    return write_synthetic(path, eps, settings)


def test_json_numbers_match_the_data(synthetic: Path) -> None:
    code, out, err = inspect(str(synthetic), "--json")
    assert code == 0 and err == ""
    doc = json.loads(out)
    with h5py.File(synthetic, "r") as f:
        groups = [f[f"episode_{i}"] for i in range(3)]
        actions = np.concatenate([g["actions"][()] for g in groups])
        rewards = np.concatenate([g["rewards"][()] for g in groups]).astype(np.float64)
        scores = [float(g["rewards"][()].sum(dtype=np.float64)) for g in groups]
    assert [r["steps"] for r in doc["episodes"]] == [30, 12, 25]
    assert [r["score"] for r in doc["episodes"]] == scores == [24.0, 24.0, 0.0]
    assert [r["source"] for r in doc["episodes"]] == ["policy:a", "human-keyboard", "policy:a"]
    assert [r["end_reason"] for r in doc["episodes"]] == ["game_over", "player", "time_limit"]
    assert [r["valid"] for r in doc["episodes"]] == [True, True, True]
    assert doc["game"] == "Breakout" and doc["format_version"] == 4 and doc["checksums"] is True
    assert doc["digests"] is True
    t = doc["totals"]
    assert (t["episodes"], t["valid_episodes"], t["steps"], t["score"]) == (3, 3, 67, 48.0)
    assert t["sources"] == {"policy:a": 2, "human-keyboard": 1}
    assert [a["name"] for a in doc["actions"]] == list(ATARI_ACTIONS)
    assert [a["count"] for a in doc["actions"]] == np.bincount(actions, minlength=18).tolist()
    assert sum(a["fraction"] for a in doc["actions"]) == pytest.approx(1.0)
    rw = doc["rewards"]
    assert (rw["steps"], rw["positive"], rw["negative"], rw["zero"]) == (67, 24, 6, 37)
    assert rw["per_step"]["mean"] == pytest.approx(rewards.mean())
    assert rw["per_step"]["std"] == pytest.approx(rewards.std())
    assert (rw["per_step"]["min"], rw["per_step"]["max"]) == (-1.0, 4.0)
    assert rw["per_episode_score"]["mean"] == pytest.approx(16.0)
    assert rw["per_episode_score"]["median"] == 24.0
    assert {v["value"]: v["count"] for v in rw["values"]} == {0: 37, 1: 6, -1: 6, 4: 6, 2: 12}
    assert doc["validation"] == {"file": str(synthetic), "ok": True, "problems": []}
    assert doc["replay"] is None


def test_table_output(synthetic: Path) -> None:
    code, out, err = inspect(str(synthetic))
    assert code == 0 and err == ""
    for words in ("Breakout", "human-keyboard", "time_limit", "DOWNLEFTFIRE", "Validation: OK"):
        assert words in out
    assert "Totals: 3 episodes (3 valid), 67 steps, score 48" in out


def test_invalid_episode_is_marked_and_left_out(synthetic: Path, tmp_path: Path) -> None:
    path = tmp_path / "bad.h5"
    path.write_bytes(synthetic.read_bytes())
    with h5py.File(path, "a") as f:
        f["episode_1/actions"][0] = 31
    code, out, err = inspect(str(path), "--json")
    assert code == 1
    doc = json.loads(out)
    assert [r["valid"] for r in doc["episodes"]] == [True, False, True]
    assert doc["totals"]["steps"] == 55 and doc["totals"]["valid_episodes"] == 2
    assert err.splitlines() == [
        f"Error: {path}: episode_1: actions: 1 out of range 0..17 (first at step 0: 31)"
    ]


def test_replay_option(real: Path, tmp_path: Path) -> None:
    code, out, _ = inspect(str(real), "--json", "--replay")
    assert code == 0
    assert [(r["episode"], r["ok"], r["checked"]) for r in json.loads(out)["replay"]] == [
        ("episode_0", True, 24),
        ("episode_1", True, 24),
    ]
    bad = tmp_path / "bad.h5"
    bad.write_bytes(real.read_bytes())
    with h5py.File(bad, "a") as f:
        f["episode_1/rewards"][6] = 7.0
        f["episode_1/log_rewards"][6] = np.log1p(7.0)  # a consistent forgery: valid, yet false
        f["episode_1"].attrs["score"] = float(f["episode_1/rewards"][()].sum(dtype=np.float64))
    reseal(bad)  # and its digests written anew
    before = hashlib.sha256(bad.read_bytes()).hexdigest()
    code, out, _ = inspect(str(bad), "--replay")
    assert code == 1
    assert "episode_1: replay differs at step 6: rewards[6]" in out
    assert hashlib.sha256(bad.read_bytes()).hexdigest() == before


def test_plot(synthetic: Path, tmp_path: Path) -> None:
    png = tmp_path / "summary.png"
    code, out, _ = inspect(str(synthetic), "--plot", str(png))
    assert code == 0 and f"Wrote plot: {png}" in out
    image = imageio.imread(png)
    assert image.shape[:2] == (700, 1000) and image.std() > 0


def test_video_from_frames(real: Path, tmp_path: Path) -> None:
    with h5py.File(real, "r") as f:
        obs = f["episode_0/observations"][()]
    gif = tmp_path / "e0.gif"
    code, out, _ = inspect(str(real), "--video", str(gif), "--episode", "0", "--json")
    assert code == 0
    assert json.loads(out)["outputs"]["video"] == {"path": str(gif), "episode": 0, "frames": 25}
    frames = imageio.mimread(gif)
    assert 1 <= len(frames) <= 25  # GIF merges identical consecutive frames
    first = np.asarray(frames[0])[..., :3]
    assert first.shape == (336, 336, 3)
    np.testing.assert_array_equal(first[..., 0], obs[0].repeat(4, 0).repeat(4, 1))
    mp4 = tmp_path / "e0.mp4"
    code, _, _ = inspect(str(real), "--video", str(mp4), "--episode", "0")
    assert code == 0
    reader = imageio.get_reader(mp4)
    try:
        assert reader.count_frames() == 25
        assert reader.get_data(0).shape == (336, 336, 3)
        assert reader.get_meta_data()["fps"] == 15.0  # real time: 60 frames/s, action repeat 4
    finally:
        reader.close()


def test_video_from_rgb_screens(real: Path, tmp_path: Path) -> None:
    with h5py.File(real, "r") as f:
        screens = f["episode_1/rgb"][()]
    gif = tmp_path / "e1.gif"
    code, _, _ = inspect(str(real), "--video", str(gif), "--episode", "1", "--fps", "30")
    assert code == 0
    first = np.asarray(imageio.mimread(gif)[0])[..., :3]
    assert first.shape == (210, 160, 3)
    assert np.abs(first.astype(int) - screens[0]).mean() < 2  # GIF palette, few Atari colours


def test_video_option_errors(real: Path, tmp_path: Path) -> None:
    before = hashlib.sha256(real.read_bytes()).hexdigest()
    code, _, err = inspect(str(real), "--video", str(tmp_path / "v.gif"))
    assert code == 2 and "--video needs --episode N" in err
    code, _, err = inspect(str(real), "--video", str(tmp_path / "v.avi"), "--episode", "0")
    assert code == 2 and "must end in .gif or .mp4" in err
    code, _, err = inspect(str(real), "--video", str(tmp_path / "v.gif"), "--episode", "9")
    assert code == 2 and "no episode 9" in err
    code, _, err = inspect(str(real), "--plot", str(real))
    assert code == 2 and "is the demo file itself" in err
    assert hashlib.sha256(real.read_bytes()).hexdigest() == before
    assert not (tmp_path / "v.gif").exists()


@pytest.mark.skipif(not SAMPLE.exists(), reason="the bundled sample file is not there yet")
def test_bundled_sample() -> None:
    code, out, err = inspect(str(SAMPLE), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["validation"]["ok"] and doc["totals"]["episodes"] >= 1
