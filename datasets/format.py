"""The HDF5 demo format: names, dtypes and the `Episode` record. See docs/format.md."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FORMAT = "dqfd-demos"
FORMAT_VERSION = 4  # what the writer writes to a new file
READABLE_VERSIONS = (1, 2, 3, 4)  # 1: no checksums, small columns contiguous; 2: every dataset
# chunked with HDF5's Fletcher-32 checksum filter, which every HDF5 reader verifies on read;
# 3: and a CRC-32 of every dataset's decoded rows and of the attributes (datasets/digests.py),
# which also covers the chunk index that Fletcher-32 does not; 4: and a root dataset `index`
# with one row per episode (its attributes, dataset shapes and digests: datasets/index.py)
# what each version adds to the one before it, in a few words (benchmarks name the versions so)
VERSION_ADDS = {1: "no checksums", 2: "Fletcher-32 checksums", 3: "CRC-32 content digests",
                4: "the episode index"}  # fmt: skip
assert tuple(VERSION_ADDS) == READABLE_VERSIONS
EPISODE_PREFIX = "episode_"

# Per-step datasets of an episode group and their dtypes. `observations` (and `rgb`) have
# N+1 rows, the others N.
STEP_FIELDS: dict[str, np.dtype] = {
    "actions": np.dtype(np.int32),
    "rewards": np.dtype(np.float32),  # raw, unclipped game points
    "log_rewards": np.dtype(np.float32),  # sign(r) * log(1 + |r|)
    "terminations": np.dtype(np.bool_),
    "truncations": np.dtype(np.bool_),
    "lives": np.dtype(np.int32),  # after the step
}
ATARI_OBS_DTYPE = np.dtype(np.uint8)
VECTOR_OBS_DTYPE = np.dtype(np.float32)
RGB_DTYPE = np.dtype(np.uint8)

# "goal_reached": the game ended in success (GOAL_TERMINATIONS); "game_over": it ended any
# other way; "player": the player or a step cap stopped it (importers, and recordings before
# the two below); "player_save": Enter in the recorder; "player_quit": Esc or closing its window.
END_REASONS = ("game_over", "goal_reached", "time_limit", "player", "player_save", "player_quit")
PLAYER_END_REASONS = END_REASONS[3:]
# environments whose only termination is success (MountainCar: the car at the flag; Acrobot:
# the tip above the line); their terminated episodes end as goal_reached
GOAL_TERMINATIONS = frozenset({"MountainCar-v0", "MountainCarContinuous-v0", "Acrobot-v1"})
SEED_RANGE = (-1, 2**63 - 1)  # an episode's reset seed, stored as int64; -1: unknown (imports)
SOURCE_PREFIXES = ("human-keyboard", "policy:", "import:")

# Chunking and compression: gzip level 1 on chunks of 32 grey frames / 8 RGB screens; from
# version 2 each per-step column is one chunk (read in one go) and every chunk has a checksum.
OBS_CHUNK_ROWS = 32
RGB_CHUNK_ROWS = 8
COLUMN_CHUNK_ROWS = 1 << 20  # per-step columns: one chunk up to 2^20 steps (4 MB of int32)
COMPRESSION = "gzip"
COMPRESSION_LEVEL = 1


def has_checksums(version: int) -> bool:
    """Whether files of a format version carry a Fletcher-32 checksum on every chunk."""
    return version >= 2


def has_digests(version: int) -> bool:
    """Whether files of a format version carry content digests (datasets/digests.py)."""
    return version >= 3


def has_index(version: int) -> bool:
    """Whether files of a format version carry the episode index (datasets/index.py)."""
    return version >= 4


def episode_name(index: int) -> str:
    """HDF5 group name of episode `index`."""
    return f"{EPISODE_PREFIX}{index}"


def now_iso() -> str:
    """The current UTC time as an ISO-8601 string."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


@dataclass
class Episode:
    """One finished episode in memory, as the writer takes it and the reader gives it back.

    `observations` has one more row than `actions`: row 0 is the reset observation and row
    t+1 the observation after action t.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    lives: np.ndarray
    seed: int
    source: str
    end_reason: str
    start_time: str = field(default_factory=now_iso)
    duration_s: float = 0.0
    speed: float = 1.0
    rgb: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(len(self.actions))

    @property
    def score(self) -> float:
        return float(np.sum(self.rewards, dtype=np.float64))
