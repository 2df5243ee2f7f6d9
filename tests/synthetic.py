"""Hand-made episodes with known contents, for tests of the format and the dataset layer, and
the check of what a killed writer left (tests/test_format.py, benchmarks/bench_kill_writes.py).

The tests import this module as `synthetic` (pytest puts tests/ on sys.path); the benchmarks
import it as `tests.synthetic` (`python -m benchmarks.NAME` from the repository root)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from datasets.env import EnvSettings
from datasets.format import Episode
from datasets.reader import DemoFile
from datasets.validate import validate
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


def assert_same_episode(a: Episode, b: Episode) -> None:
    for name in ("observations", "actions", "rewards", "terminations", "truncations", "lives"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    if a.rgb is None or b.rgb is None:
        assert a.rgb is None and b.rgb is None
    else:
        assert np.array_equal(a.rgb, b.rgb)
    for name in ("seed", "source", "end_reason", "start_time", "duration_s", "speed", "meta"):
        assert getattr(a, name) == getattr(b, name), name


def written_episode(i: int, mode: str) -> Episode:
    """Episode i as the killed writing children of test_format.py ("mid-episode", "big-write",
    "loop") and bench_kill_writes.py (the loop) write it."""
    if mode == "mid-episode":
        return synthetic_episode(30 + i, seed=i)
    if mode == "big-write":
        return synthetic_episode(30, seed=0)
    return synthetic_episode(5 + (i * 7) % 60, seed=i)


def check_survivors(path: Path, mode: str, durable: int) -> int:
    """Every episode the writer reported written reads back intact and validates."""
    with DemoFile(path) as demos:
        n = len(demos)
        assert n >= durable, f"{durable} episodes reported written, {n} in the file"
        assert [e.name for e in demos.episodes] == [f"episode_{i}" for i in range(n)]
        for i in range(n):
            assert_same_episode(demos.load(i), written_episode(i, mode))
    report = validate(path, frames=True)
    assert report.ok, [str(p) for p in report.problems]
    return n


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
        if int(f.attrs.get("format_version", 0)) >= 4:  # and the index rows (version 4)
            from datasets.index import rebuild_index

            rebuild_index(f)
    return path
