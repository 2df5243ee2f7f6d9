"""Record a policy with no window, at full emulator speed, into a demo file.

`resolve_policy` turns the `--policy` spellings into a Policy and its source string:
`random`, `scripted:<name>`, or a checkpoint path (loaded by a loader the caller passes, so
this package does not depend on the trainer).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from datasets.env import EnvSettings, resolve_game
from datasets.episode import Policy, rollout
from datasets.writer import DemoWriter
from recorder.scripted import SCRIPTED, make_scripted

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
        game = resolve_game(SCRIPTED[name][0])[1]
        if game != settings.game:
            raise ValueError(
                f"scripted:{name} plays {SCRIPTED[name][0]}, not {settings.display_name} "
                f"(use --game {SCRIPTED[name][0]})"
            )
        return (lambda env: make_scripted(name, env)), f"policy:scripted:{name}"
    path = Path(spec)
    if not path.exists():
        raise ValueError(
            f"--policy {spec!r}: not 'random', 'scripted:<name>' (known: "
            f"{', '.join(sorted(SCRIPTED))}) or an existing checkpoint file"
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
    episodes: int,
    source: str,
    seed: int = 0,
    keep_rgb: bool = False,
    echo: Callable[[str], None] = print,
) -> list[tuple[int, float, str]]:
    """Play `episodes` episodes (seeds seed, seed+1, ...) and append each to `out` as it ends.

    `env` is made by `make_env(settings, keep_rgb)` and shared with the policy (scripted
    demonstrators read its RAM). Returns (length, score, end_reason) per episode.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    writer = DemoWriter(out, settings)
    if writer.appending:
        echo(f"appending to {out} ({writer.next_index} episodes)")
    echo(f"recording {episodes} episode(s) of {source} on {settings.display_name}")
    results = []
    with writer:  # holds the file's lock until the last episode is written
        for k in range(episodes):
            t0 = time.perf_counter()
            ep = rollout(settings, policy, seed=seed + k, source=source, keep_rgb=keep_rgb, env=env)
            index = writer.write(ep)
            dt = time.perf_counter() - t0
            results.append((ep.length, ep.score, ep.end_reason))
            echo(
                f"[{k + 1}/{episodes}] episode {index}: {ep.length} steps, score {ep.score:g}, "
                f"{ep.end_reason} ({ep.length / dt:.0f} steps/s) -> {out}"
            )
    return results
