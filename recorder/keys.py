"""Keyboard -> action: pressed keys become a joystick (horizontal, vertical, fire), then an action.

Key names are pygame's (`pygame.key.name`), so this module needs no display. Every one of the
3 x 3 x 2 joystick states maps to its own ALE action, so no combination silently becomes NOOP;
opposite directions cancel. Gym environments get a per-game map of the same joystick.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from datasets.env import ATARI_ACTIONS, EnvSettings

LEFT_KEYS = frozenset({"left", "a"})
RIGHT_KEYS = frozenset({"right", "d"})
UP_KEYS = frozenset({"up", "w"})
DOWN_KEYS = frozenset({"down", "s"})
FIRE_KEYS = frozenset({"space"})
GAME_KEYS = LEFT_KEYS | RIGHT_KEYS | UP_KEYS | DOWN_KEYS | FIRE_KEYS

# Episode controls: key name -> command.
CONTROL_KEYS: dict[str, str] = {
    "p": "pause",
    "backspace": "discard",
    "return": "save",
    "enter": "save",  # keypad enter
    "escape": "quit",
    "-": "slower",
    "[-]": "slower",  # keypad minus
    "=": "faster",
    "+": "faster",
    "[+]": "faster",  # keypad plus
}

# Speed multipliers the speed keys step through.
SPEEDS: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0)

Joystick = tuple[int, int, int]  # (horizontal -1/0/1, vertical -1/0/1 with 1 = up, fire 0/1)


def joystick(pressed: Iterable[str]) -> Joystick:
    """The joystick state for a set of pressed key names; opposite directions cancel."""
    keys = set(pressed)
    h = int(bool(keys & RIGHT_KEYS)) - int(bool(keys & LEFT_KEYS))
    v = int(bool(keys & UP_KEYS)) - int(bool(keys & DOWN_KEYS))
    return h, v, int(bool(keys & FIRE_KEYS))


def atari_action(h: int, v: int, fire: int) -> int:
    """The ALE action id (index into ATARI_ACTIONS) for a joystick state."""
    if h not in (-1, 0, 1) or v not in (-1, 0, 1) or fire not in (0, 1):
        raise ValueError(f"joystick state out of range: ({h}, {v}, {fire})")
    name = {1: "UP", 0: "", -1: "DOWN"}[v] + {1: "RIGHT", 0: "", -1: "LEFT"}[h]
    if fire:
        name += "FIRE"
    return ATARI_ACTIONS.index(name or "NOOP")


@dataclass(frozen=True)
class KeyMap:
    """How a person plays a game: joystick -> action, at what speed, and how episodes start.

    `action(joystick, previous_action)` gives the action id; `legend` lines describe it and
    `action_names` name each action id on the HUD. `speed` is the default play speed (a
    multiple of the game's own rate, see `steps_per_second`) and `why` the reason for it.
    With `start_keys`, every episode waits on its first frame until one of those keys is
    pressed, and that key gives the first action: nothing is recorded before it.
    """

    game: str
    legend: tuple[str, ...]
    rule: Callable[[Joystick, int], int]
    action_names: tuple[str, ...] = ATARI_ACTIONS
    speed: float = 1.0
    why: str = ""
    start_keys: frozenset[str] | None = None

    def action(self, stick: Joystick, previous: int = 0) -> int:
        return int(self.rule(stick, previous))


ATARI_KEYS = KeyMap(
    "atari",
    (
        "arrows or WASD: move (opposite directions cancel)",
        "space: fire (combines with any direction: UPRIGHTFIRE, ...)",
        "no key: NOOP",
    ),
    lambda s, prev: atari_action(*s),
    why="15 steps/s: real time, 60 emulator frames/s with action repeat 4",
)


def _cartpole(s: Joystick, prev: int) -> int:
    return prev if s[0] == 0 else int(s[0] > 0)


def _lunar(s: Joystick, prev: int) -> int:
    if s[1] > 0 or s[2]:
        return 2
    return {-1: 1, 0: 0, 1: 3}[s[0]]


def _three_way(s: Joystick, prev: int) -> int:
    return s[0] + 1  # left 0, no key 1, right 2


# Classic-control games run at their own `render_fps` at speed 1, too fast for a person:
# each default speed below slows a game until the fastest thing the player must react to
# takes about a second (4-5 human reaction times of ~0.25 s). The numbers are measured on the
# environments (tests/test_keys.py checks the first three).
GYM_KEYS: dict[str, KeyMap] = {
    "CartPole-v1": KeyMap(
        "CartPole-v1",
        (
            "left / A: push left (0)",
            "right / D: push right (1)",
            "no key (or only up, down, space): keep the last push",
            "each episode starts when you press left or right",
        ),
        _cartpole,
        action_names=("push left", "push right"),
        speed=0.2,
        why="10 steps/s: the pole's lean grows e-fold every 12.6 steps, 0.25 s at its own "
        "50 steps/s, 1.3 s at 10",
        start_keys=LEFT_KEYS | RIGHT_KEYS,
    ),
    "Acrobot-v1": KeyMap(
        "Acrobot-v1",
        (
            "left / A: torque -1 (0)",
            "right / D: torque +1 (2)",
            "no key (or only up, down, space): no torque (1)",
            "each episode starts when you press a game key",
        ),
        _three_way,
        action_names=("torque -1", "no torque", "torque +1"),
        speed=1 / 3,
        why="5 steps/s: a free swing takes 11-13 steps, so the torque flips every ~6 steps, "
        "0.4 s at its own 15 steps/s, 1.2 s at 5 (its physical time step is 0.2 s)",
        start_keys=GAME_KEYS,
    ),
    "MountainCar-v0": KeyMap(
        "MountainCar-v0",
        (
            "left / A: accelerate left (0)",
            "right / D: accelerate right (2)",
            "no key (or only up, down, space): coast (1)",
            "each episode starts when you press a game key",
        ),
        _three_way,
        action_names=("accelerate left", "coast", "accelerate right"),
        speed=1.0,
        why="30 steps/s: half a swing across the valley takes 39 steps, 1.3 s at its own "
        "30 steps/s, so it is not slowed",
        start_keys=GAME_KEYS,
    ),
    "LunarLander-v3": KeyMap(
        "LunarLander-v3",
        (
            "up / W / space: main engine (2)",
            "left / A: left orientation engine (1)",
            "right / D: right orientation engine (3)",
            "no key (or only down / S): do nothing (0)",
            "each episode starts when you press a game key",
        ),
        _lunar,
        action_names=("no engine", "left engine", "main engine", "right engine"),
        speed=0.5,
        why="25 steps/s: a held side engine tips the lander 30 degrees in 26 steps, 0.5 s at "
        "its own 50 steps/s, 1 s at 25 (with no engine it crashes after 52-113 steps)",
        start_keys=GAME_KEYS,
    ),
}

CONTROLS_LEGEND: tuple[str, ...] = (
    "P: pause / resume (the game also pauses when the window loses focus)",
    "Backspace: discard this episode and restart",
    "Enter: save this episode (end_reason player_save), start the next",
    "Esc or closing the window: save this episode (player_quit) and stop",
    "- / =: slower / faster",
)


def key_map_for(settings: EnvSettings) -> KeyMap:
    """The key map of a game; ValueError for a gym game without one."""
    if settings.kind == "atari":
        return ATARI_KEYS
    if settings.game in GYM_KEYS:
        return GYM_KEYS[settings.game]
    raise ValueError(
        f"no key map for {settings.game}; keyboard play supports Atari games and "
        f"{', '.join(GYM_KEYS)} (use --policy for others)"
    )


def action_label(settings: EnvSettings, action: int) -> str:
    """The name of an action id for the HUD: "RIGHTFIRE", "push left", or the id."""
    names = ATARI_ACTIONS if settings.kind == "atari" else GYM_KEYS.get(settings.game)
    names = names.action_names if isinstance(names, KeyMap) else names
    return names[action] if names is not None and 0 <= action < len(names) else str(action)


def default_speed(settings: EnvSettings) -> float:
    """The speed a person plays a game at unless --speed says otherwise (1 = the game's rate)."""
    if settings.kind == "gym" and settings.game in GYM_KEYS:
        return GYM_KEYS[settings.game].speed
    return 1.0


def help_text() -> str:
    """The key maps, controls and default speeds, as shown by `dqfd record --help`."""
    lines = ["Atari keys:", *(f"  {x}" for x in ATARI_KEYS.legend)]
    for m in GYM_KEYS.values():
        lines += [f"{m.game} keys:", *(f"  {x}" for x in m.legend)]
    lines += ["Controls:", *(f"  {x}" for x in CONTROLS_LEGEND)]
    lines += [
        "Default speeds (speed 1 is a game's own rate; classic control is slowed until what",
        "the player must react to takes about a second, 4-5 reaction times):",
        f"  Atari: speed 1, {ATARI_KEYS.why}",
        *(f"  {m.game}: speed {m.speed:.2g}, {m.why}" for m in GYM_KEYS.values()),
    ]
    return "\n".join(textwrap.fill(x, 88, subsequent_indent="      ") for x in lines)
