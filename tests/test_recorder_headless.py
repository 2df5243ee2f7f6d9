"""Recording policies without a window: scripted demonstrators, `dqfd record --headless`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import SAMPLE

from cli import main
from datasets.env import make_env, settings_for
from datasets.episode import rollout
from datasets.reader import DemoFile
from datasets.replay_check import replay_check
from datasets.validate import validate
from recorder.headless import random_policy, resolve_policy
from recorder.scripted import make_scripted

REPO = Path(__file__).resolve().parents[1]


def record(*args: str):
    return CliRunner().invoke(main, ["record", *args])


def test_scripted_breakout_scores_far_above_random():
    settings = settings_for("breakout")
    env = make_env(settings)
    scripted, rand = [], []
    for seed in (0, 1):
        # The first 1000 steps only (whole episodes score 302 and 326).
        policy = make_scripted("breakout", env)
        scripted.append(rollout(settings, policy, seed, "s", env=env, max_steps=1000).score)
        rand.append(rollout(settings, random_policy(18, seed), seed, "r", env=env).score)
    assert np.mean(scripted) > 40, scripted  # measured: 53 and 72
    assert np.mean(rand) < 5, rand  # measured: 1 and 1 (whole episodes)
    assert np.mean(scripted) > 20 * max(np.mean(rand), 1)


def test_headless_scripted_breakout_through_the_cli(tmp_path):
    out = tmp_path / "bk.h5"
    r = record("--game", "breakout", "--policy", "scripted:breakout", "--headless",
               "--seed", "0", "--max-minutes", "0.5", "--out", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "mean score" in r.output
    with DemoFile(out) as demos:
        assert demos.settings.max_episode_frames == 1800  # 0.5 min x 60 s x 60 frames/s
        (info,) = demos.episodes
        assert info.source == "policy:scripted:breakout" and info.seed == 0
        # The scripted player survives past the limit, so the episode is truncated by time.
        assert info.end_reason == "time_limit" and info.score > 5  # measured 12; random ~1
        assert demos.load(0).truncations[-1]
    assert validate(out, frames=True).ok
    assert all(r.ok for r in replay_check(out))


def test_headless_random_gym_episodes_store_vectors_and_append(tmp_path):
    out = tmp_path / "car.h5"
    r = record("--game", "MountainCar-v0", "--policy", "random", "--headless",
               "--episodes", "2", "--seed", "5", "--out", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    r = record("--game", "MountainCar-v0", "--policy", "scripted:mountaincar", "--headless",
               "--seed", "7", "--out", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    assert f"appending to {out} (2 episodes)" in r.output
    with DemoFile(out) as demos:
        assert [e.seed for e in demos.episodes] == [5, 6, 7]
        assert [e.source for e in demos.episodes] == ["policy:random"] * 2 + [
            "policy:scripted:mountaincar"
        ]
        ep = demos.load(0)
        assert ep.observations.dtype == np.float32 and ep.observations.shape == (201, 2)
        assert demos.episodes[0].end_reason == "time_limit"  # random never reaches the flag
        assert demos.episodes[2].length < 200 and demos.episodes[2].end_reason == "goal_reached"
    assert all(r.ok for r in replay_check(out))


def test_cli_policy_in_the_window(tmp_path):
    """Without --headless a policy plays in the (dummy) window, paced at 60 x speed."""
    out = tmp_path / "watch.h5"
    r = record("--game", "breakout", "--policy", "random", "--episodes", "1", "--seed", "3",
               "--max-minutes", "0.05", "--speed", "4", "--zoom", "1",
               "--out", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "1 episode(s) saved" in r.output
    with DemoFile(out) as demos:
        (info,) = demos.episodes
        assert info.source == "policy:random" and info.speed == 4.0
        assert info.end_reason in ("time_limit", "game_over") and info.seed == 3
        assert info.duration_s >= 0.9 * info.length * 4 / 240  # 4 frames a step at 240 fps


def test_no_display_is_one_line_and_leaves_no_file(tmp_path):
    out = tmp_path / "nodisplay.h5"
    r = subprocess.run(
        [sys.executable, "-m", "cli", "record", "--game", "breakout", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**os.environ, "SDL_VIDEODRIVER": "no-such-driver", "PYTHONPATH": str(REPO)},
        timeout=120,
    )
    assert r.returncode == 1
    assert "Error: cannot open the game window" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def _unused_display() -> str:
    return next(
        f":{n}" for n in range(900, 1000) if not Path(f"/tmp/.X11-unix/X{n}").exists()
    )


@pytest.mark.parametrize("display", [None, "unused"])
def test_no_display_is_said_within_2_seconds(tmp_path, display):
    """SDL would fall back to its offscreen driver and wait forever on an invisible window."""
    out = tmp_path / "nodisplay.h5"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("SDL_VIDEODRIVER", None)  # the Makefile's dummy driver: let SDL choose
    if display is not None:
        env["DISPLAY"] = _unused_display()
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "cli", "record", "--game", "hero", "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, env={**env, "PYTHONPATH": str(REPO)},
        timeout=60,
    )  # fmt: skip
    elapsed = time.monotonic() - t0
    assert r.returncode == 1, r.stderr
    (line,) = r.stderr.splitlines()  # one line: no SDL or libwayland noise, no traceback
    assert line.startswith("Error: no display for the game window (")
    assert ("DISPLAY is not set" if display is None else f"DISPLAY={env['DISPLAY']}") in line
    assert line.endswith("--policy ... --headless")
    assert elapsed < 2.0, f"{elapsed:.1f} s"
    assert not out.exists()


def test_headless_rgb_keeps_the_screen(tmp_path):
    out = tmp_path / "rgb.h5"
    r = record("--game", "pong", "--policy", "random", "--headless", "--rgb",
               "--seed", "1", "--max-minutes", "0.1", "--out", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    with DemoFile(out) as demos:
        ep = demos.load(0, rgb=True)
        assert ep.rgb.shape == (ep.length + 1, 210, 160, 3)
    assert all(r.ok for r in replay_check(out))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--game", "breakout", "--policy", "scripted:cartpole"], "plays CartPole-v1"),
        (["--game", "breakout", "--policy", "scripted:nope"], "unknown scripted policy 'nope'"),
        (["--game", "breakout", "--policy", "missing.pt"], "existing checkpoint file"),
        (["--game", "brekaout", "--policy", "random"], "unknown game 'brekaout'"),
        (["--game", "breakout", "--policy", "GARBAGE"], "not a readable model"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    Path("GARBAGE").write_bytes(b"not a checkpoint")
    r = record(*args, "--headless", "--out", "out.h5")
    assert r.exit_code == 1
    assert r.output.startswith("Error: ") and message in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert not Path("out.h5").exists()


def test_lunar_lander_records_or_says_box2d_is_missing(tmp_path):
    out = tmp_path / "ll.h5"
    r = record("--game", "LunarLander-v3", "--policy", "random", "--headless", "--seed", "0",
               "--out", str(out))  # fmt: skip
    try:
        import Box2D  # noqa: F401
    except ImportError:
        assert r.exit_code == 1 and "Box2D is not installed" in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1 and not out.exists()
    else:
        assert r.exit_code == 0, r.output
        with DemoFile(out) as demos:
            assert demos.load(0).observations.shape[1:] == (8,)


@pytest.mark.parametrize(
    "args", [["--headless"], ["--episodes", "0", "--policy", "random"], ["--speed", "0"]]
)
def test_bad_options_are_usage_errors(tmp_path, args):
    r = record(*args, "--out", str(tmp_path / "x.h5"))
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert not (tmp_path / "x.h5").exists()


def test_appending_with_other_settings_leaves_the_file_alone(tmp_path):
    out = tmp_path / "a.h5"
    assert record("--game", "breakout", "--policy", "random", "--headless", "--max-minutes",
                  "0.05", "--out", str(out)).exit_code == 0  # fmt: skip
    before = out.read_bytes()
    r = record("--game", "breakout", "--policy", "random", "--headless", "--out", str(out))
    assert r.exit_code == 1 and "max_episode_frames: 72000 != 180" in r.output, r.output
    assert out.read_bytes() == before


def test_checkpoint_policy_is_loaded_through_the_trainer(tmp_path):
    torch = pytest.importorskip("torch")
    from dqfd.config import Config
    from dqfd.network import build_network

    torch.set_num_threads(1)
    settings = settings_for("CartPole-v1")
    cfg = Config()
    net = build_network((4,), 2, cfg.dueling, cfg.mlp_hidden, cfg.mlp_layers)
    model = tmp_path / "model.pt"
    torch.save(
        {"format": "dqfd-model", "config": cfg.to_dict(), "settings": settings.to_json(),
         "online": net.state_dict()},
        model,
    )  # fmt: skip
    out = tmp_path / "agent.h5"
    r = record("--game", "CartPole-v1", "--policy", str(model), "--headless", "--seed", "2",
               "--out", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    with DemoFile(out) as demos:
        assert demos.episodes[0].source == "policy:model.pt"
        ep = demos.load(0)
    with torch.no_grad():
        greedy = net(torch.from_numpy(ep.observations[:-1])).argmax(1).numpy()
    assert np.mean(greedy == ep.actions) > 0.95  # greedy, epsilon 0.001


def test_resolve_policy_random_is_seeded():
    settings = settings_for("CartPole-v1")
    env = make_env(settings)
    f1, f2, f3 = (resolve_policy("random", settings, seed=s)[0](env) for s in (4, 4, 5))
    a1, a2, a3 = ([f(None, {}) for _ in range(40)] for f in (f1, f2, f3))
    assert a1 == a2 and a1 != a3 and set(a1) == {0, 1}


def test_bundled_sample_is_what_its_readme_says():
    assert SAMPLE.exists() and SAMPLE.stat().st_size < 5_000_000
    readme = (REPO / "data" / "README.md").read_text()
    assert "--policy scripted:breakout --headless --episodes 3 --seed 0" in readme
    report = validate(SAMPLE)
    assert report.ok, [str(p) for p in report.problems]
    with DemoFile(SAMPLE) as demos:
        assert demos.settings.game == "breakout"
        rows = [(e.seed, e.length, e.score, e.end_reason) for e in demos.episodes]
        assert {e.source for e in demos.episodes} == {"policy:scripted:breakout"}
        assert not any(e.has_rgb for e in demos.episodes)
        assert json.loads(demos.settings.to_json())["max_episode_frames"] == 18000
    for seed, length, score, end in rows:
        assert f"| {seed} | {length} | {score:.0f} | {end}" in readme
    assert replay_check(SAMPLE, episodes=[0])[0].ok


def test_end_reasons_say_whether_the_game_was_won_or_over():
    from datasets.episode import end_reason_of

    assert end_reason_of(True, False, "MountainCar-v0") == "goal_reached"  # at the flag
    assert end_reason_of(True, False, "Acrobot-v1") == "goal_reached"
    assert end_reason_of(True, False, "CartPole-v1") == "game_over"  # the pole fell
    assert end_reason_of(True, False, "Breakout") == "game_over"
    assert end_reason_of(False, True, "MountainCar-v0") == "time_limit"
    assert end_reason_of(True, True, "MountainCar-v0") == "goal_reached"  # both: it got there
