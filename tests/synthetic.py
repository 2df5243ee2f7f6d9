"""Hand-made episodes with known contents, for tests of the format and the dataset layer."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from datasets.env import EnvSettings
from datasets.format import Episode
from datasets.writer import DemoWriter

SETTINGS = EnvSettings(game="breakout")


def synthetic_episode(
    n: int = 20,
    seed: int = 0,
    rewards: list[float] | None = None,
    source: str = "policy:test",
    end_reason: str = "game_over",
    rgb: bool = False,
) -> Episode:
    """An Atari-shaped episode of `n` steps; frames and actions derive from `seed`."""
    rng = np.random.default_rng(seed)
    r = np.zeros(n, np.float32) if rewards is None else np.asarray(rewards, np.float32)
    term = np.zeros(n, bool)
    trunc = np.zeros(n, bool)
    (term if end_reason == "game_over" else trunc)[-1] = True
    return Episode(
        observations=rng.integers(0, 8, (n + 1, 84, 84), dtype=np.uint8),
        actions=rng.integers(0, 18, n).astype(np.int32),
        rewards=r,
        terminations=term,
        truncations=trunc,
        lives=np.full(n, 3, np.int32),
        seed=seed,
        source=source,
        end_reason=end_reason,
        start_time=f"2026-01-01T00:{seed % 60:02d}:00+00:00",
        duration_s=n / 15,
        rgb=rng.integers(0, 255, (n + 1, 210, 160, 3), dtype=np.uint8) if rgb else None,
        meta={"player": "test", "seed_used": seed},
    )


def write_synthetic(path: Path, episodes: list[Episode], settings: EnvSettings = SETTINGS) -> Path:
    """Write `episodes` to `path` with DemoWriter."""
    writer = DemoWriter(path, settings)
    for ep in episodes:
        writer.write(ep)
    return path


def reseal(path: Path) -> Path:
    """Write the digests of a version 3 file anew after a test edited it on purpose (a forgery
    consistent enough to pass every check but the replay)."""
    from datasets.digests import ATTRS_DIGEST, DATA_DIGEST, attrs_digest, data_digest

    with h5py.File(path, "r+") as f:
        for name, g in f.items():
            if not name.startswith("episode_"):
                continue
            for d in g.values():
                d.attrs[DATA_DIGEST] = data_digest(d[()])
            g.attrs[ATTRS_DIGEST] = attrs_digest(g.attrs)
        f.attrs[ATTRS_DIGEST] = attrs_digest(f.attrs)
    return path
