"""The environment factory: same bytes as gymnasium's Atari preprocessing, names resolved."""

from __future__ import annotations

import ale_py
import gymnasium as gym
import numpy as np
import pytest

from datasets.env import UnknownGameError, make_env, resolve_game, settings_for

gym.register_envs(ale_py)


@pytest.mark.parametrize("name", ["hero", "Hero", "HERO", "ALE/Hero-v5", "HeroNoFrameskip-v4"])
def test_hero_spellings(name: str) -> None:
    assert resolve_game(name) == ("atari", "hero")


def test_montezuma_spellings() -> None:
    for name in ["montezuma_revenge", "MontezumaRevenge", "montezuma-revenge"]:
        assert resolve_game(name) == ("atari", "montezuma_revenge")


def test_gym_id() -> None:
    assert resolve_game("CartPole-v1") == ("gym", "CartPole-v1")


def test_unknown_game_suggests_close_matches() -> None:
    with pytest.raises(UnknownGameError, match="did you mean MontezumaRevenge"):
        resolve_game("montezuma")
    with pytest.raises(UnknownGameError, match="unknown game 'zzzz'$"):
        resolve_game("zzzz")


@pytest.mark.parametrize("game,seed", [("breakout", 3), ("pong", 11)])
def test_same_bytes_as_gymnasium_atari_preprocessing(game: str, seed: int) -> None:
    settings = settings_for(game)
    ours = make_env(settings)
    ref = gym.wrappers.AtariPreprocessing(
        gym.make(
            f"ALE/{settings.display_name}-v5",
            frameskip=1,
            repeat_action_probability=0.0,
            full_action_space=True,
        ),
        noop_max=30,
        frame_skip=4,
        screen_size=84,
    )
    o1, _ = ours.reset(seed=seed)
    o2, _ = ref.reset(seed=seed)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(seed)
    compared = 0
    for _ in range(400):
        a = int(rng.integers(18))
        o1, r1, t1, u1, _ = ours.step(a)
        o2, r2, t2, u2, _ = ref.step(a)
        assert (r1, t1, u1) == (r2, t2, u2)
        if t1 or u1:  # gymnasium's wrapper returns stale buffers at a terminal frame
            o1, _ = ours.reset(seed=seed + 1)
            o2, _ = ref.reset(seed=seed + 1)
        else:
            compared += 1
        np.testing.assert_array_equal(o1, o2)
    assert compared > 300


def test_same_seed_same_episode() -> None:
    settings = settings_for("breakout")
    a, b = make_env(settings), make_env(settings)
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    for step in range(50):
        oa, ra, *_ = a.step(step % 4)
        ob, rb, *_ = b.step(step % 4)
        np.testing.assert_array_equal(oa, ob)


def test_noop_starts_depend_on_seed() -> None:
    env = make_env(settings_for("breakout"))
    frames = {env.reset(seed=s)[1]["frame"] for s in range(10)}
    assert len(frames) > 3 and all(1 <= f <= 30 for f in frames)


def test_ctrl_c_during_a_seeded_reset_waits_for_the_rom_reload(monkeypatch) -> None:
    """SIGINT while ale_py reloads the ROM is held back and raised right after the reset."""
    import os
    import signal
    import threading

    # Another live thread can take a process-directed signal (torch, SDL and Ray start threads).
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()

    env = make_env(settings_for("breakout"))
    inner = env._env.reset
    seen = []

    def reset_with_sigint(**kw):
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C arrives mid-reload ...
        out = inner(**kw)  # ... and the reload still runs to its end
        seen.append("reloaded")
        return out

    monkeypatch.setattr(env._env, "reset", reset_with_sigint)
    with pytest.raises(KeyboardInterrupt):
        env.reset(seed=3)
    assert seen == ["reloaded"]
    assert signal.pthread_sigmask(signal.SIG_BLOCK, set()) == set()  # nothing left blocked
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    stop.set()
    monkeypatch.undo()
    obs, _ = env.reset(seed=3)
    assert obs.shape == (84, 84)
