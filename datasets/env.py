"""The one environment factory: recorder, trainer, evaluation and replay checks all use it.

An `EnvSettings` record says everything that changes what an agent sees; `make_env` turns it
into a gymnasium environment. Two environments made from equal settings and reset with the
same seed produce the same bytes for the same actions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import json
import math
import re
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np

from datasets.frames import pool_and_resize

# The 18-action ALE enum, in its order (ale_py.Action).
ATARI_ACTIONS: tuple[str, ...] = (
    "NOOP", "FIRE", "UP", "RIGHT", "LEFT", "DOWN", "UPRIGHT", "UPLEFT", "DOWNRIGHT",
    "DOWNLEFT", "UPFIRE", "RIGHTFIRE", "LEFTFIRE", "DOWNFIRE", "UPRIGHTFIRE", "UPLEFTFIRE",
    "DOWNRIGHTFIRE", "DOWNLEFTFIRE",
)  # fmt: skip

FRAMES_PER_SECOND = 60  # the ALE emulator's frame rate


ENV_KINDS = ("atari", "gym")


class UnknownGameError(ValueError):
    """A game name that is neither an ALE ROM nor a registered gymnasium id."""


def _is_int(value: Any) -> bool:
    """An int (Python or numpy), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True)
class EnvSettings:
    """Everything that decides what an agent observes. Stored with every episode.

    `kind` is "atari" (an ALE ROM, preprocessed to 84x84 grey frames) or "gym" (any
    gymnasium environment with a discrete action space and vector observations).
    """

    kind: str = "atari"
    game: str = "hero"  # ALE ROM id (snake_case) or a gymnasium id such as "CartPole-v1"
    env_version: str = "v5"  # ALE environment version; version 1 files call it ale_version
    frame_skip: int = 4  # action repeat
    full_action_space: bool = True
    repeat_action_probability: float = 0.0  # sticky actions; the paper uses none
    noop_max: int = 30
    frame_size: int = 84
    grayscale: bool = True
    max_pool: bool = True  # max over the last two emulator frames of a step
    max_episode_frames: int = 108_000  # emulator frames (30 minutes at 60 frames/s)

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise ValueError("; ".join(problems))

    def problems(self) -> list[str]:
        """Each field of the wrong type or out of range, as `name: why` (bools are not ints,
        strings are not numbers); the game's existence is `check_game`'s."""
        out = []
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), SETTINGS_TYPES[f.name]
            if kind is float and _is_int(value):
                value = float(value)
            ok = _is_int(value) if kind is int else isinstance(value, kind)
            if not ok:
                out.append(f"{f.name}: {value!r} is not {_TYPE_WORDS[kind]}")
                continue
            lo, hi = SETTINGS_RANGES.get(f.name, (None, None))
            if kind is float and not math.isfinite(value):
                out.append(f"{f.name}: {value!r} is not a finite number")
            elif lo is not None and not lo <= value <= hi:
                out.append(f"{f.name}: {value!r} is not in {lo}..{hi}")
        if isinstance(self.kind, str) and self.kind not in ENV_KINDS:
            out.append(f"kind: {self.kind!r} is not one of {', '.join(ENV_KINDS)}")
        if isinstance(self.game, str) and not self.game:
            out.append("game: empty")
        return out

    def to_json(self) -> str:
        """Canonical JSON (sorted keys), so equal settings give equal strings."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> EnvSettings:
        """Parse settings written by `to_json` (the old name `ale_version` of `env_version`
        too); unknown keys are an error."""
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("settings are not a JSON object")
        if "ale_version" in data and "env_version" not in data:
            data["env_version"] = data.pop("ale_version")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown settings keys: {', '.join(unknown)}")
        settings = cls(**data)
        check_game(settings)
        return settings

    def differences(self, other: EnvSettings) -> list[str]:
        """Human-readable `name: mine != theirs` for every field that differs."""
        out = []
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if a != b:
                out.append(f"{f.name}: {a!r} != {b!r}")
        return out

    @property
    def action_names(self) -> tuple[str, ...]:
        """Names of the discrete actions, indexed by action id."""
        if self.kind == "atari":
            return ATARI_ACTIONS
        n = make_env(self).action_space.n
        return tuple(str(i) for i in range(int(n)))

    @property
    def display_name(self) -> str:
        """The name users see, e.g. "MontezumaRevenge" or "CartPole-v1"."""
        if self.kind == "atari":
            return "".join(part.capitalize() for part in self.game.split("_"))
        return self.game


# The type and inclusive range of every settings field (checked by EnvSettings on creation).
SETTINGS_TYPES: dict[str, type] = {
    f.name: {"int": int, "float": float, "bool": bool, "str": str}[str(f.type)]
    for f in dataclasses.fields(EnvSettings)
}
SETTINGS_RANGES: dict[str, tuple[float, float]] = {
    "frame_skip": (1, 1000),
    "repeat_action_probability": (0.0, 1.0),
    "noop_max": (0, 100_000),
    "frame_size": (1, 4096),
    "max_episode_frames": (0, 2**31 - 1),  # ALE counts frames in an int32; 0: no limit
}
_TYPE_WORDS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def check_game(settings: EnvSettings) -> None:
    """UnknownGameError unless the settings' game exists for their kind: an ALE ROM id for
    "atari", a registered gymnasium id that is not an ALE game for "gym"."""
    game = settings.game
    if settings.kind == "atari":
        if game not in _atari_roms().values():
            raise UnknownGameError(f"game: {game!r} is not an ALE game (ROM id)")
        return
    spec = gym.registry.get(game)
    if spec is None or "ale_py" in str(spec.entry_point):
        atari = _squash(re.sub(r"(NoFrameskip)?-v\d+$", "", re.sub(r"^ALE/", "", game)))
        hint = " (an Atari game: kind atari)" if atari in _atari_roms() else ""
        raise UnknownGameError(f"game: {game!r} is not a registered gymnasium id{hint}")


def log_reward(r: np.ndarray | float) -> np.ndarray:
    """The paper's reward transform sign(r) * log(1 + |r|)."""
    r = np.asarray(r, dtype=np.float64)
    return np.sign(r) * np.log1p(np.abs(r))


def _squash(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


@lru_cache(maxsize=1)
def _atari_roms() -> dict[str, str]:
    from ale_py import roms

    return {_squash(rom): rom for rom in roms.get_all_rom_ids()}


def resolve_game(name: str) -> tuple[str, str]:
    """Map a game as a user types it to (kind, canonical name).

    `hero`, `Hero`, `montezuma_revenge`, `MontezumaRevenge`, `ALE/Hero-v5` all name ALE ROMs;
    a registered gymnasium id with a discrete action space (`CartPole-v1`) names a gym env.
    Raises UnknownGameError with close matches.
    """
    raw = name.strip()
    atari_part = re.sub(r"^ALE/", "", raw)
    atari_part = re.sub(r"(NoFrameskip)?-v\d+$", "", atari_part)
    roms = _atari_roms()
    if _squash(atari_part) in roms:
        return "atari", roms[_squash(atari_part)]
    if raw in gym.registry and not raw.startswith("ALE/"):
        return "gym", raw
    candidates = [
        *sorted({"".join(p.capitalize() for p in r.split("_")) for r in roms.values()}),
        *sorted(
            k
            for k, spec in gym.registry.items()
            if "/" not in k and "ale_py" not in str(spec.entry_point)
        ),
    ]
    by_squash = {_squash(c): c for c in candidates}
    close = difflib.get_close_matches(_squash(raw), list(by_squash), n=5, cutoff=0.6)
    hint = f"; did you mean {', '.join(by_squash[c] for c in close)}?" if close else ""
    raise UnknownGameError(f"unknown game {name!r}{hint}")


def settings_for(game: str, **overrides: Any) -> EnvSettings:
    """Settings for a game named as a user types it, paper defaults unless overridden."""
    kind, canonical = resolve_game(game)
    return EnvSettings(kind=kind, game=canonical, **overrides)


FrameCallback = Callable[[np.ndarray], None]


class AtariEnv(gym.Env):
    """An ALE game with the paper's preprocessing, written out so each emulator frame is visible.

    Per agent step the action is repeated `frame_skip` times; the observation is the max over
    the last two emulator frames of ALE's grey screen, resized to `frame_size` with OpenCV's
    INTER_AREA. When the game ends partway through a step's repeats, the final frame is pooled
    with the previous step's last frame (gymnasium's AtariPreprocessing returns a stale frame
    there; every other observation has its bytes). `reset(seed=s)` seeds the emulator and draws
    the number of no-op starts (1..noop_max) as AtariPreprocessing does; docs/format.md says
    every step of this in terms of plain gymnasium.

    `on_frame`, when set, is called with the RGB screen after every emulator frame (the
    recorder draws it). `info` carries `lives`, `frame` (emulator frames this episode) and,
    with `keep_rgb=True`, `rgb`: the full-resolution screen of the step's last frame.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, settings: EnvSettings, keep_rgb: bool = False):
        import ale_py
        from ale_py.env import AtariEnv as AleEnv

        ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # no banner on stderr

        if not settings.grayscale:
            raise ValueError("only greyscale Atari observations are supported")
        self.settings = settings
        self.keep_rgb = keep_rgb
        self.on_frame: FrameCallback | None = None
        self._env = AleEnv(
            settings.game,
            obs_type="grayscale",
            frameskip=1,
            repeat_action_probability=settings.repeat_action_probability,
            full_action_space=settings.full_action_space,
            max_num_frames_per_episode=settings.max_episode_frames,
        )
        self.ale = self._env.ale
        self._action_set = self._env._action_set
        n = settings.frame_size
        self.observation_space = gym.spaces.Box(0, 255, (n, n), np.uint8)
        self.action_space = gym.spaces.Discrete(len(self._action_set))
        h, w = self.ale.getScreenDims()
        self._buf = np.zeros((2, h, w), np.uint8)
        self._frame = 0

    def _obs(self) -> np.ndarray:
        s = self.settings
        return pool_and_resize(self._buf[1], self._buf[0], s.frame_size, s.max_pool)

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {"lives": self.ale.lives(), "frame": self._frame}
        if self.keep_rgb:
            info["rgb"] = self.ale.getScreenRGB()
        return info

    def _act(self, ale_action: int) -> float:
        reward = self.ale.act(ale_action)
        self._frame += 1
        if self.on_frame is not None:
            self.on_frame(self.ale.getScreenRGB())
        return reward

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        loaded = (options or {}).get("loaded_state")
        if loaded is not None and seed is not None:  # the reload done ahead (`loaded_state`)
            self._env.seed_game(seed)  # the no-op count's generator, as the reload seeds it
            self.restore_state(loaded)  # the emulator and its RNG just after the reload
            self._env.reset()  # the game's reset, without reloading the ROM
        else:
            with _ctrl_c_after():  # a seeded reset reloads the ROM
                self._env.reset(seed=seed)
        self._frame = 0
        noops = (
            int(self._env.np_random.integers(1, self.settings.noop_max + 1))
            if self.settings.noop_max > 0
            else 0
        )
        for _ in range(noops):
            self._act(self._action_set[0])
            if self.ale.game_over():
                with _ctrl_c_after():
                    self._env.reset(seed=seed)
                self._frame = 0
        self.ale.getScreenGrayscale(self._buf[0])
        self._buf[1].fill(0)
        return self._obs(), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        ale_action = self._action_set[int(action)]
        reward = 0.0
        skip = self.settings.frame_skip
        terminated = truncated = False
        for t in range(skip):
            reward += self._act(ale_action)
            terminated = self.ale.game_over(with_truncation=False)
            truncated = self.ale.game_truncated()
            if terminated or truncated:
                # The game ended partway through the repeats: pool the final screen with the
                # previous step's last frame (still in _buf[0]), not with a stale pair.
                self._buf[1] = self._buf[0]
                self.ale.getScreenGrayscale(self._buf[0])
                break
            if t == skip - 2:
                self.ale.getScreenGrayscale(self._buf[1])
            elif t == skip - 1:
                self.ale.getScreenGrayscale(self._buf[0])
        return self._obs(), reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray:
        return self.ale.getScreenRGB()

    def clone_state(self) -> Any:
        return self.ale.cloneState(include_rng=True)

    def loaded_state(self, seed: int) -> Any:
        """The ALE state (its RNG included) that `reset(seed=seed)` leaves after its ROM reload,
        before the game's reset and no-ops. `reset(seed=seed, options={"loaded_state": it})`
        on an env of the same settings is then that seeded reset without the reload (0.1-0.25 s
        of CPU), which recorder/resets.py does in a child process while an episode is played."""
        self._env.seed_game(seed)
        self._env.load_game()
        return self.clone_state()

    def restore_state(self, state: Any) -> None:
        self.ale.restoreState(state)


class GymEnv(gym.Wrapper):
    """A gymnasium environment with a discrete action space and vector observations.

    Adds `lives` (always 0) and `frame` to `info`, and `rgb` with `keep_rgb=True`, so callers
    handle every kind the same way.
    """

    def __init__(self, settings: EnvSettings, keep_rgb: bool = False):
        env = gym.make(settings.game, render_mode="rgb_array" if keep_rgb else None)
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise UnknownGameError(f"{settings.game} does not have a discrete action space")
        super().__init__(env)
        self.settings = settings
        self.keep_rgb = keep_rgb
        self.on_frame: FrameCallback | None = None
        self._frame = 0

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        info = {**info, "lives": 0, "frame": self._frame}
        if self.keep_rgb:
            info["rgb"] = self.env.render()
            if self.on_frame is not None:
                self.on_frame(info["rgb"])
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._frame = 0
        return np.asarray(obs, np.float32), self._info(info)

    def step(self, action: int):
        obs, reward, terminated, truncated, info = self.env.step(int(action))
        self._frame += 1
        return np.asarray(obs, np.float32), float(reward), terminated, truncated, self._info(info)


def make_env(settings: EnvSettings, keep_rgb: bool = False) -> AtariEnv | GymEnv:
    """Build the environment a settings record describes."""
    if settings.kind == "atari":
        return AtariEnv(settings, keep_rgb=keep_rgb)
    if settings.kind == "gym":
        return GymEnv(settings, keep_rgb=keep_rgb)
    raise ValueError(f"unknown environment kind {settings.kind!r}")


@contextlib.contextmanager
def _ctrl_c_after() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) back until the block ends, then deliver it.

    A SIGINT that arrives while ale_py reloads a ROM (every seeded reset, ~100 ms) has been seen
    to leave the process spinning inside `loadROM` under load, so Ctrl-C never took effect; held
    back, it raises KeyboardInterrupt right after the reload instead.
    """
    handler = signal.getsignal(signal.SIGINT)
    if (
        handler is None  # set outside Python: cannot be put back
        or handler is signal.SIG_IGN  # Ctrl-C is ignored anyway
        or not hasattr(signal, "pthread_sigmask")
        or threading.current_thread() is not threading.main_thread()
    ):
        yield
        return
    # Masking keeps the signal off this thread; another thread may still take it (torch, SDL
    # and Ray start threads), so the Python-level handler is deferred too.
    held: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a blocked SIGINT arrives here ...
        signal.signal(signal.SIGINT, handler)
        if held:  # ... or was already held: hand it to the real handler now
            signal.raise_signal(signal.SIGINT)
