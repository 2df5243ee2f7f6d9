"""Build `Episode` records step by step, and roll a policy out into one."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from datasets.env import EnvSettings, make_env
from datasets.format import GOAL_TERMINATIONS, PLAYER_END_REASONS, Episode, now_iso

# A policy maps (observation, info) to an action id.
Policy = Callable[[np.ndarray, dict[str, Any]], int]


class EpisodeBuilder:
    """Accumulates one episode's steps; `finish()` returns the `Episode`.

    Rows are kept in Python lists of arrays and stacked once at the end.
    """

    def __init__(
        self, first_obs: np.ndarray, seed: int, source: str, rgb: np.ndarray | None = None
    ):
        self.seed = int(seed)
        self.source = source
        self.start_time = now_iso()
        self._t0 = time.monotonic()
        self.obs = [np.array(first_obs)]
        self.rgb = None if rgb is None else [np.array(rgb)]
        self.actions: list[int] = []
        self.rewards: list[float] = []
        self.terminations: list[bool] = []
        self.truncations: list[bool] = []
        self.lives: list[int] = []

    def add(
        self,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        lives: int = 0,
        rgb: np.ndarray | None = None,
    ) -> None:
        """Append the step `action` -> (`reward`, `next_obs`)."""
        self.actions.append(int(action))
        self.rewards.append(float(reward))
        self.obs.append(np.array(next_obs))
        self.terminations.append(bool(terminated))
        self.truncations.append(bool(truncated))
        self.lives.append(int(lives))
        if self.rgb is not None:
            if rgb is None:
                raise ValueError("this episode records rgb screens: pass rgb= on every step")
            self.rgb.append(np.array(rgb))

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def score(self) -> float:
        return float(sum(self.rewards))

    def finish(self, end_reason: str, speed: float = 1.0, **meta: Any) -> Episode:
        """The finished episode. An episode the player ended is marked truncated."""
        if not self.actions:
            raise ValueError("an episode needs at least one step")
        truncations = list(self.truncations)
        if end_reason in PLAYER_END_REASONS and not self.terminations[-1]:
            truncations[-1] = True
        return Episode(
            observations=np.stack(self.obs),
            actions=np.asarray(self.actions, np.int32),
            rewards=np.asarray(self.rewards, np.float32),
            terminations=np.asarray(self.terminations, bool),
            truncations=np.asarray(truncations, bool),
            lives=np.asarray(self.lives, np.int32),
            seed=self.seed,
            source=self.source,
            end_reason=end_reason,
            start_time=self.start_time,
            duration_s=time.monotonic() - self._t0,
            speed=speed,
            rgb=None if self.rgb is None else np.stack(self.rgb),
            meta=dict(meta),
        )


def end_reason_of(terminated: bool, truncated: bool, game: str = "") -> str:
    """The end reason of an episode the environment ended (`game`: its settings' game)."""
    if terminated:
        return "goal_reached" if game in GOAL_TERMINATIONS else "game_over"
    return "time_limit"


def rollout(
    settings: EnvSettings,
    policy: Policy,
    seed: int,
    source: str,
    keep_rgb: bool = False,
    max_steps: int | None = None,
    env: Any = None,
) -> Episode:
    """Play one episode of `policy` from `reset(seed=seed)` and return it.

    With `max_steps`, an episode still running after that many steps ends as `player`.
    Pass `env` to reuse an environment made by `make_env(settings, keep_rgb)`.
    """
    env = env if env is not None else make_env(settings, keep_rgb=keep_rgb)
    obs, info = env.reset(seed=seed)
    ep = EpisodeBuilder(obs, seed, source, rgb=info.get("rgb") if keep_rgb else None)
    while True:
        action = int(policy(obs, info))
        obs, reward, terminated, truncated, info = env.step(action)
        ep.add(action, reward, obs, terminated, truncated, info.get("lives", 0), info.get("rgb"))
        if terminated or truncated:
            return ep.finish(end_reason_of(terminated, truncated, settings.game))
        if max_steps is not None and len(ep) >= max_steps:
            return ep.finish("player")
