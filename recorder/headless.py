"""Record a policy with no window, at full emulator speed, into a demo file.

`resolve_policy` turns the `--policy` spellings into a Policy and its source string:
`random`, `scripted:<name>`, `human:<game>[:<skill>]` (simulated people, recorder/human.py),
or a checkpoint path (loaded by a loader the caller passes, so this package does not depend
on the trainer).
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from datasets.env import FRAMES_PER_SECOND, EnvSettings, resolve_game
from datasets.episode import Policy, rollout
from datasets.writer import DemoWriter
from recorder.human import GAMES as HUMAN_GAMES
from recorder.human import SKILLS as HUMAN_SKILLS
from recorder.human import make_human
from recorder.scripted import GAMES as SCRIPTED
from recorder.scripted import make_scripted

CheckpointLoader = Callable[[str, EnvSettings], Policy]
# Makes the policy for the environment it will play (scripted demonstrators read its RAM).
PolicyFactory = Callable[[Any], Policy]


def random_policy(n_actions: int, seed: int) -> Policy:
    """Uniformly random actions from a seeded generator."""
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray, info: dict[str, Any]) -> int:
        return int(rng.integers(n_actions))

    return act


def resolve_policy(
    spec: str,
    settings: EnvSettings,
    seed: int = 0,
    load_checkpoint: CheckpointLoader | None = None,
) -> tuple[PolicyFactory, str]:
    """(policy factory, source) for a `--policy` value; ValueError for one that does not fit.

    The spelling is checked (and a checkpoint loaded) now, before any file is touched.
    """
    if spec == "random":
        return (lambda env: random_policy(int(env.action_space.n), seed)), "policy:random"
    if spec.startswith("scripted:"):
        name = spec.split(":", 1)[1]
        if name not in SCRIPTED:
            raise ValueError(
                f"unknown scripted policy {name!r}; known: {', '.join(sorted(SCRIPTED))}"
            )
        game = resolve_game(SCRIPTED[name].game)[1]
        if game != settings.game:
            raise ValueError(
                f"scripted:{name} plays {SCRIPTED[name].game}, not {settings.display_name} "
                f"(use --game {SCRIPTED[name].game})"
            )
        return (lambda env: make_scripted(name, env)), f"policy:scripted:{name}"
    if spec.startswith("human:"):
        game_name, _, skill = spec.split(":", 1)[1].partition(":")
        skill = skill or "average"
        if game_name not in HUMAN_GAMES:
            raise ValueError(
                f"unknown human game {game_name!r}; known: {', '.join(sorted(HUMAN_GAMES))}"
            )
        if skill not in HUMAN_SKILLS:
            raise ValueError(f"unknown skill {skill!r}; known: {', '.join(HUMAN_SKILLS)}")
        ale_game = HUMAN_GAMES[game_name].game
        if resolve_game(ale_game)[1] != settings.game:
            raise ValueError(
                f"human:{game_name} plays {ale_game}, not {settings.display_name} "
                f"(use --game {ale_game})"
            )
        return (
            lambda env: make_human(game_name, skill, env, seed)
        ), f"policy:human:{game_name}:{skill}"
    path = Path(spec)
    if not path.exists():
        raise ValueError(
            f"--policy {spec!r}: not 'random', 'scripted:<name>' (known: "
            f"{', '.join(sorted(SCRIPTED))}), 'human:<game>[:<skill>]' (games: "
            f"{', '.join(sorted(HUMAN_GAMES))}; skills: {', '.join(HUMAN_SKILLS)}) "
            "or an existing checkpoint file"
        )
    if load_checkpoint is None:
        raise ValueError("checkpoint policies need a checkpoint loader")
    policy = load_checkpoint(str(path), settings)
    return (lambda env: policy), f"policy:{path.name}"


def record_policy(
    settings: EnvSettings,
    policy: Policy,
    out: str | os.PathLike,
    env: Any,
    episodes: int | None,
    source: str,
    seed: int = 0,
    keep_rgb: bool = False,
    echo: Callable[[str], None] = print,
    play_minutes: float | None = None,
) -> list[tuple[int, float, str]]:
    """Play episodes (seeds seed, seed+1, ...) and append each to `out` as it ends.

    It stops after `episodes` episodes, or, with `play_minutes`, once the episodes played sum
    to that many emulator minutes (each still ends at game over or its time limit), with
    `episodes` as a cap. `env` is made by `make_env(settings, keep_rgb)` and shared with the
    policy (scripted demonstrators read its RAM). Returns (length, score, end_reason) per
    episode.
    """
    if episodes is None and play_minutes is None:
        raise ValueError("give episodes or play_minutes")
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if play_minutes is not None and not play_minutes > 0:
        raise ValueError(f"play_minutes must be positive, got {play_minutes}")
    # emulator frames to play in all, counted as steps x frame skip (60 frames a second)
    budget = None if play_minutes is None else play_minutes * 60 * FRAMES_PER_SECOND
    writer = DemoWriter(out, settings)
    if writer.appending:
        echo(f"appending to {out} ({writer.next_index} episodes)")
    what = f"{episodes} episode(s)"
    if play_minutes is not None:
        cap = f" (at most {episodes} episodes)" if episodes else ""
        what = f"{play_minutes:g} minutes of play{cap}"
    echo(f"recording {what} of {source} on {settings.display_name}")
    results: list[tuple[int, float, str]] = []
    played = 0  # emulator frames
    with writer:  # holds the file's lock until the last episode is written
        for k in itertools.count():
            if episodes is not None and k >= episodes or budget is not None and played >= budget:
                break
            t0 = time.perf_counter()
            ep = rollout(settings, policy, seed=seed + k, source=source, keep_rgb=keep_rgb, env=env)
            index = writer.write(ep)
            dt = time.perf_counter() - t0
            results.append((ep.length, ep.score, ep.end_reason))
            played += ep.length * settings.frame_skip
            progress = (
                f"{k + 1}/{episodes}" if budget is None
                else f"{k + 1}, {played / 60 / FRAMES_PER_SECOND:.1f}/{play_minutes:g} min"
            )  # fmt: skip
            echo(
                f"[{progress}] episode {index}: {ep.length} steps, score {ep.score:g}, "
                f"{ep.end_reason} ({ep.length / dt:.0f} steps/s) -> {out}"
            )
    return results
