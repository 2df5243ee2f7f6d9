"""Key mapping: every key combination maps to the action its keys mean, never silently NOOP."""

from __future__ import annotations

import itertools
import math
import re

import gymnasium as gym
import numpy as np
import pytest

from datasets.env import ATARI_ACTIONS, EnvSettings
from recorder.keys import (
    ATARI_KEYS,
    CONTROL_KEYS,
    DOWN_KEYS,
    FIRE_KEYS,
    GAME_KEYS,
    GYM_KEYS,
    LEFT_KEYS,
    RIGHT_KEYS,
    UP_KEYS,
    action_label,
    atari_action,
    default_speed,
    help_text,
    joystick,
    key_map_for,
)


def test_the_18_joystick_states_map_to_the_18_actions_one_to_one():
    states = list(itertools.product((-1, 0, 1), (-1, 0, 1), (0, 1)))
    actions = [atari_action(*s) for s in states]
    assert sorted(actions) == list(range(18))


@pytest.mark.parametrize(
    "stick, name",
    [
        ((0, 0, 0), "NOOP"),
        ((0, 0, 1), "FIRE"),
        ((0, 1, 0), "UP"),
        ((1, 0, 0), "RIGHT"),
        ((-1, 0, 0), "LEFT"),
        ((0, -1, 0), "DOWN"),
        ((1, 1, 0), "UPRIGHT"),
        ((-1, -1, 0), "DOWNLEFT"),
        ((1, 0, 1), "RIGHTFIRE"),
        ((-1, 1, 1), "UPLEFTFIRE"),
        ((1, -1, 1), "DOWNRIGHTFIRE"),
    ],
)
def test_joystick_states_by_hand(stick, name):
    assert ATARI_ACTIONS[atari_action(*stick)] == name


def test_every_combination_of_game_keys_means_what_its_keys_say():
    """Brute force over all 512 subsets of the nine game keys."""
    keys = sorted(GAME_KEYS)
    for r in range(len(keys) + 1):
        for combo in itertools.combinations(keys, r):
            pressed = set(combo)
            name = ATARI_ACTIONS[key_map_for(EnvSettings()).action(joystick(pressed))]
            left, right = bool(pressed & LEFT_KEYS), bool(pressed & RIGHT_KEYS)
            up, down = bool(pressed & UP_KEYS), bool(pressed & DOWN_KEYS)
            fire = bool(pressed & FIRE_KEYS)
            assert ("LEFT" in name) == (left and not right), (combo, name)
            assert ("RIGHT" in name) == (right and not left), (combo, name)
            assert ("UP" in name) == (up and not down), (combo, name)
            assert ("DOWN" in name) == (down and not up), (combo, name)
            assert ("FIRE" in name) == fire, (combo, name)
            # NOOP only when nothing is pressed or every direction cancels without fire.
            neutral = left == right and up == down and not fire
            assert (name == "NOOP") == neutral, (combo, name)


def test_opposite_directions_cancel_but_keep_the_rest():
    assert joystick({"left", "right", "up"}) == (0, 1, 0)
    assert joystick({"a", "right", "space"}) == (0, 0, 1)
    assert joystick({"w", "down", "d"}) == (1, 0, 0)
    assert joystick({"left", "a"}) == (-1, 0, 0)  # the same direction twice is one direction


def test_joystick_rejects_out_of_range():
    with pytest.raises(ValueError, match="out of range"):
        atari_action(2, 0, 0)


def test_gym_key_maps():
    cart = GYM_KEYS["CartPole-v1"]
    assert cart.action(joystick({"left"}), 1) == 0
    assert cart.action(joystick({"right"}), 0) == 1
    assert cart.action(joystick(set()), 1) == 1  # no key keeps the last push
    assert cart.action(joystick(set()), 0) == 0
    car = GYM_KEYS["MountainCar-v0"]
    assert [car.action(joystick(k)) for k in ({"left"}, set(), {"right"}, {"a", "d"})] == [
        0,
        1,
        2,
        1,
    ]
    lander = GYM_KEYS["LunarLander-v3"]
    got = [lander.action(joystick(k)) for k in (set(), {"left"}, {"up"}, {"right"}, {"up", "a"})]
    assert got == [0, 1, 2, 3, 2]


def test_key_map_for_gym_games():
    assert key_map_for(EnvSettings(kind="gym", game="CartPole-v1")) is GYM_KEYS["CartPole-v1"]
    with pytest.raises(ValueError, match="no key map for Taxi-v3"):
        key_map_for(EnvSettings(kind="gym", game="Taxi-v3"))


def test_acrobot_keys_and_action_names():
    acro = GYM_KEYS["Acrobot-v1"]
    assert [acro.action(joystick(k)) for k in ({"left"}, set(), {"d"}, {"up"})] == [0, 1, 2, 1]
    assert action_label(EnvSettings(), ATARI_ACTIONS.index("UPLEFTFIRE")) == "UPLEFTFIRE"
    cart = EnvSettings(kind="gym", game="CartPole-v1")
    assert [action_label(cart, a) for a in (0, 1, 2)] == ["push left", "push right", "2"]
    assert action_label(EnvSettings(kind="gym", game="Taxi-v3"), 4) == "4"
    for m in GYM_KEYS.values():  # one name per action of the environment
        if m.game != "LunarLander-v3":  # needs Box2D
            assert len(m.action_names) == gym.make(m.game).action_space.n


def _rate(game: str) -> float:
    """Steps per second at the game's default speed."""
    return default_speed(EnvSettings(kind="gym", game=game)) * gym.make(game).metadata["render_fps"]


def _crossings(x: np.ndarray) -> np.ndarray:
    return np.nonzero(np.diff(np.sign(x)) != 0)[0]


def test_default_speeds_give_about_a_second_to_react_as_the_help_says():
    """Each classic-control default slows the game until the event the player must react to
    takes at least a second; the figures quoted in the help are the environments' own."""
    assert default_speed(EnvSettings()) == 1.0
    # CartPole with no push: steps per e-fold of the pole's angle, once the unstable mode rules.
    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    env.force_mag, env.state = 0.0, np.array([0.0, 0.0, 1e-5, 0.0])
    angles = []
    while not angles or angles[-1] < 0.02:  # before the 0.21 rad that ends an episode
        env.step(0)
        angles.append(abs(env.state[2]))
    t1, t2 = np.searchsorted(angles, [1e-3, 1e-2])
    efold = (t2 - t1) / math.log(10)
    assert 12.0 < efold < 13.2  # "12.6 steps"
    assert efold / 50 < 0.3 and efold / _rate("CartPole-v1") >= 1.2
    # Acrobot hanging free: the torque flips every half swing.
    env = gym.make("Acrobot-v1").unwrapped
    env.reset(seed=0)
    env.state = np.array([0.6, 0.0, 0.0, 0.0])
    swing = []
    for _ in range(100):
        env.step(1)
        swing.append(env.state[0])
    half = np.diff(_crossings(np.array(swing))).mean()
    assert 5 < half < 7  # "every ~6 steps"
    assert half / 15 < 0.5 and half / _rate("Acrobot-v1") >= 1.0
    # MountainCar coasting across the valley: half a swing.
    env = gym.make("MountainCar-v0").unwrapped
    env.reset(seed=0)
    env.state = np.array([-0.9, 0.0])
    xs = []
    for _ in range(300):
        env.step(1)
        xs.append(env.state[0] + 0.5236)  # the valley's bottom
    half = np.diff(_crossings(np.array(xs))).mean()
    assert 37 < half < 41  # "39 steps"
    assert half / _rate("MountainCar-v0") >= 1.2
    # The rates the help quotes are the speeds times the games' own rates.
    own = {"LunarLander-v3": 50}  # its render_fps (making it needs Box2D)
    for m in [ATARI_KEYS, *GYM_KEYS.values()]:
        quoted = float(re.match(r"(\d+) steps/s", m.why).group(1))
        if m is ATARI_KEYS:
            own_rate = 60 / EnvSettings().frame_skip
        else:
            own_rate = own.get(m.game) or gym.make(m.game).metadata["render_fps"]
        assert quoted == pytest.approx(m.speed * own_rate), m.game


def test_lunar_lander_default_speed():
    pytest.importorskip("Box2D")
    env = gym.make("LunarLander-v3")
    assert env.metadata["render_fps"] == 50
    env.reset(seed=0)
    t = 0
    while abs(env.step(1)[0][4]) <= math.radians(30):  # a held side engine: 30 degrees in 26
        t += 1
    assert 22 <= t <= 30 and t / _rate("LunarLander-v3") >= 0.9


def test_help_text_lists_every_control_and_map():
    text = help_text()
    for word in ("P: pause", "Backspace", "Enter", "Esc", "slower", "WASD", "space: fire"):
        assert word in text
    for game in GYM_KEYS:
        assert game in text
    assert "CartPole-v1: speed 0.2, 10 steps/s" in text
    assert set(CONTROL_KEYS.values()) == {"pause", "discard", "save", "quit", "slower", "faster"}
    assert not set(CONTROL_KEYS) & GAME_KEYS
