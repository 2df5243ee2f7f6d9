"""A seeded reset from a ROM reload done ahead (AtariEnv.loaded_state, recorder.resets) is the
seeded reset itself."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from datasets.env import make_env, settings_for
from recorder.resets import ResetsAhead


def state(env) -> bytes:
    """The whole emulator state, RNG included, as bytes."""
    return pickle.dumps(env.clone_state())


def reset_from(env, seed: int, loaded):
    return env.reset(seed=seed, options={"loaded_state": loaded})


def same_steps(a, b, steps: int, seed: int) -> None:
    """Both envs give the same steps for the same random actions."""
    rng = np.random.default_rng(seed)
    for t in range(steps):
        action = int(rng.integers(a.action_space.n))
        got_a, got_b = a.step(action), b.step(action)
        assert np.array_equal(got_a[0], got_b[0]) and got_a[1:4] == got_b[1:4], t
        info_a, info_b = got_a[4], got_b[4]
        assert (info_a["lives"], info_a["frame"]) == (info_b["lives"], info_b["frame"]), t
        assert np.array_equal(info_a["rgb"], info_b["rgb"]), t
        if got_a[2] or got_a[3]:
            break


@pytest.mark.parametrize("game, sticky", [("breakout", 0.25), ("hero", 0.0)])
def test_a_reset_from_a_reload_done_ahead_is_the_seeded_reset(game, sticky):
    """Same observation, info, emulator and RNG state (sticky actions draw from that RNG every
    frame), generators and steps after, from an env that had played other seeds; a reload
    for another seed gives another state."""
    settings = settings_for(game, repeat_action_probability=sticky)
    seeded, ahead, child = (make_env(settings, keep_rgb=True) for _ in range(3))
    ahead.reset(seed=123)
    for action in range(20):  # played: the state to replace is not a fresh one
        ahead.step(action % ahead.action_space.n)
    child.reset(seed=77)  # as the child process, which reloads one seed after another
    for seed in (5, 6):
        loaded = child.loaded_state(seed)
        obs_a, info_a = seeded.reset(seed=seed)
        obs_b, info_b = reset_from(ahead, seed, pickle.loads(pickle.dumps(loaded)))
        assert np.array_equal(obs_a, obs_b)
        assert info_a.keys() == info_b.keys() and info_a["frame"] == info_b["frame"]
        assert np.array_equal(info_a["rgb"], info_b["rgb"]) and info_a["lives"] == info_b["lives"]
        assert state(seeded) == state(ahead)
        assert seeded.np_random_seed == ahead.np_random_seed == seed
        assert seeded._env.np_random.bit_generator.state == ahead._env.np_random.bit_generator.state
        same_steps(seeded, ahead, 150, seed)
    reset_from(ahead, 6, child.loaded_state(7))
    seeded.reset(seed=6)
    assert state(seeded) != state(ahead)  # the comparison sees the reload's seed


def test_the_child_process_reloads_ahead_and_a_missing_answer_falls_back():
    settings = settings_for("breakout", repeat_action_probability=0.25)
    ahead = ResetsAhead(settings)
    try:
        ahead.ask(9)
        assert ahead._conn.poll(60), "the child did not answer"  # it starts first
        seeded, env = make_env(settings), make_env(settings)
        seeded.reset(seed=9)
        ahead.reset(env, 9)
        assert state(seeded) == state(env)
        seeded.reset(seed=10)
        ahead.reset(env, 10)  # nothing asked for 10: the reload here
        assert state(seeded) == state(env)
    finally:
        ahead.close()
    assert ahead._proc is None
    ahead.ask(11)  # closed: nothing asked, an ordinary seeded reset
    seeded.reset(seed=11)
    ahead.reset(env, 11)
    assert state(seeded) == state(env)
