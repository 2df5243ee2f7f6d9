"""The HDF5 demo format: names, dtypes, the `Episode` record and the episode schema (the
attributes and per-step columns of every episode group). See docs/format.md."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from datasets.env import EnvSettings, log_reward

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
    # values of EPISODE_ATTRS fields this class does not declare (a field added to the table
    # alone), by name; `record_value` reads them, `record_fields` fills them
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(len(self.actions))

    @property
    def score(self) -> float:
        return float(np.sum(self.rewards, dtype=np.float64))


@dataclass(frozen=True)
class EpisodeInfo:
    """An episode's attributes (EPISODE_ATTRS) as a reader gets them, without its frames
    (`DemoFile.episodes`)."""

    index: int
    name: str
    length: int
    score: float
    seed: int
    source: str
    end_reason: str
    start_time: str
    duration_s: float
    speed: float
    settings: EnvSettings
    meta: dict[str, Any]
    has_rgb: bool
    # values of EPISODE_ATTRS fields this class does not declare, by name (`record_value`)
    extra: dict[str, Any] = field(default_factory=dict)


# --- the episode schema ------------------------------------------------------------------------
# One table of what every episode group holds: its attributes (EPISODE_ATTRS) and its per-step
# columns (STEP_COLUMNS). The writer, the reader, both validation passes, the summary and the
# Minari mapping loop over them, and tests/test_schema.py holds docs/format.md's tables to them.


def attr_text(value: Any) -> str:
    """A stored string attribute as text (h5py may give bytes)."""
    return value.decode() if isinstance(value, bytes) else str(value)


def shown_value(value: Any) -> str:
    """An attribute's value as messages show it (a numpy scalar as its plain value)."""
    value = value.item() if isinstance(value, np.generic) else value
    return repr(value.decode() if isinstance(value, bytes) else value)


def is_number(value: Any) -> bool:
    """A real number stored as one: not a bool, a string or an array."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def is_integer(value: Any) -> bool:
    """An integer stored as one, or as a finite float with no fraction."""
    if not is_number(value):
        return False
    return isinstance(value, (int, np.integer)) or (
        math.isfinite(float(value)) and float(value).is_integer()
    )


def is_time(value: Any) -> bool:
    """An ISO-8601 time, or empty (an import that does not know it)."""
    if not isinstance(value, str):
        return False
    try:
        return value == "" or bool(_dt.datetime.fromisoformat(value))
    except ValueError:
        return False


def is_source(src: str) -> bool:
    """human-keyboard, or a prefix ending in ":" and a name after it."""
    return src == "human-keyboard" or any(src.startswith(p) and len(src) > len(p)
                                          for p in SOURCE_PREFIXES if p.endswith(":"))  # fmt: skip


def parse_meta(stored: str) -> dict[str, Any]:
    """An episode's `meta` as a dict: the one rule for a valid `meta`, a JSON object (ValueError
    otherwise)."""
    meta = json.loads(stored)
    if not isinstance(meta, dict):
        raise ValueError("not a JSON object")
    return meta


def encode_meta(meta: dict[str, Any]) -> str:
    """An episode's `meta` as stored: JSON with sorted keys."""
    return json.dumps(meta, sort_keys=True)


@lru_cache(maxsize=64)
def parse_settings(stored: str) -> EnvSettings:
    """Parsed settings, once per distinct text (every episode of a file has the same)."""
    return EnvSettings.from_json(stored)


Check = Callable[[Any], "str | None"]  # what is wrong with a stored value; None: nothing


def rule(test: Callable[[Any], bool], what: str) -> Check:
    """The check "`value` is `what`" made of a test (a test that raises fails)."""

    def problem(value: Any) -> str | None:
        try:
            good = test(value)
        except (TypeError, ValueError, OverflowError):
            good = False
        return None if good else f"{shown_value(value)} is not {what}"

    return problem


def string_rule(problem: Check) -> Check:
    """The check of a string attribute: a string, then `problem` on it."""
    return lambda value: (
        problem(value) if isinstance(value, str) else f"{shown_value(value)} is not a string"
    )


def _settings_problem(value: str) -> str | None:
    try:
        parse_settings(value)
    except (ValueError, TypeError) as e:
        return f"not valid settings: {e}"
    return None


def _meta_problem(value: str) -> str | None:
    try:
        parse_meta(value)
    except ValueError:
        return "not a JSON object"
    return None


def _source_problem(src: str) -> str | None:
    if is_source(src):
        return None
    return f"{src!r} is not human-keyboard, policy:<name> or import:<fmt>"


def _end_reason_problem(reason: str) -> str | None:
    return None if reason in END_REASONS else f"{reason!r} is not one of {', '.join(END_REASONS)}"


@dataclass(frozen=True)
class EpisodeAttr:
    """One attribute of every episode group: a row of docs/format.md's "Episode attributes"."""

    name: str
    type: str  # as the doc's table writes it: "int", "float", "str", "str (JSON)", ...
    required: bool  # a missing one is an error; a missing optional one a warning (read: default)
    problem: Check  # the check: what is wrong with a stored value (bytes as text), None if valid
    default: Any  # the stored value a reader takes when an optional one is missing (None: none)
    doc: str  # the meaning column of the doc's table
    # where the writer takes it: "episode", an `Episode` field (the importers' Minari mapping
    # carries these); "columns", an `Episode` property computed from the columns; "file", the
    # file's settings
    origin: str = "episode"
    encode: Callable[[Any], Any] = lambda value: value  # the record's value as stored
    decode: Callable[[Any], Any] = attr_text  # the stored value as the records (`Episode`,
    # `EpisodeInfo`) hold it; ValueError or TypeError when it does not decode
    summary_key: str | None = ""  # its key in the summary's episode row ("": its name; None: not
    # there)

    def value_in(self, stored: Mapping[str, Any], key: str | None = None) -> Any:
        """Its value in the attributes `stored` (under `key`, else its name), decoded; the
        default's when it is missing there (None when it has no default)."""
        key = self.name if key is None else key
        if key in stored:
            return self.decode(stored[key])
        return None if self.default is None else self.decode(self.default)

    @property
    def shown_as(self) -> str | None:
        """The key of the summary's episode row that shows it (None: not shown)."""
        return self.name if self.summary_key == "" else self.summary_key


# Required ones first: validation reports missing attributes in this order.
EPISODE_ATTRS: tuple[EpisodeAttr, ...] = (
    EpisodeAttr("settings", "str (JSON)", True, string_rule(_settings_problem), None,
                "the environment settings; must equal the root's", origin="file",
                decode=lambda value: parse_settings(attr_text(value)), summary_key=None),
    EpisodeAttr("seed", "int", True,
                rule(lambda v: is_integer(v) and SEED_RANGE[0] <= int(v) <= SEED_RANGE[1],
                     f"an integer in {SEED_RANGE[0]}..{SEED_RANGE[1]}"), None,
                "the `reset(seed=...)` seed, 0 .. 2^63-1; replaying the actions from it "
                "reproduces the episode. `-1` when unknown (imported episodes). `dqfd record "
                "--seed` takes 0 .. 2^32-1 (episode k gets seed + k)", encode=int, decode=int),
    EpisodeAttr("source", "str", True, string_rule(_source_problem), None,
                "`human-keyboard`, `policy:<name>` (e.g. `policy:random`, "
                "`policy:scripted:cartpole`), or `import:<format>` (e.g. `import:atari-head`, "
                "`import:atari-grand-challenge`, `import:minari`)"),
    EpisodeAttr("end_reason", "str", True, string_rule(_end_reason_problem), None,
                "one of the end reasons below"),
    EpisodeAttr("length", "int", True, rule(lambda v: is_integer(v) and int(v) >= 0,
                                            "an integer >= 0"), None,  # 0: the datasets' check
                "N, the number of steps", origin="columns", decode=int, summary_key="steps"),
    EpisodeAttr("score", "float", True, rule(lambda v: is_number(v) and math.isfinite(v),
                                             "a finite number"), None,
                "sum of the raw rewards (float64 sum of the float32 column)", origin="columns",
                decode=float),
    EpisodeAttr("start_time", "str", False, rule(is_time, "an ISO-8601 time"), "",
                "ISO-8601 UTC time the episode started"),
    EpisodeAttr("duration_s", "float", False,
                rule(lambda v: is_number(v) and 0 <= v < math.inf, "a number >= 0"), 0.0,
                "wall-clock seconds the episode took to play", encode=float, decode=float),
    EpisodeAttr("speed", "float", False,
                rule(lambda v: is_number(v) and 0 < v < math.inf, "a number > 0"), 1.0,
                "play speed when the episode started, relative to the game's own rate (1.0 = 60 "
                "emulator frames/s for Atari, the environment's `render_fps` steps/s for gym: "
                "CartPole-v1 50)", encode=float, decode=float),
    EpisodeAttr("meta", "str (JSON object)", False, string_rule(_meta_problem), "{}",
                "free-form extra information (player name, importer identifiers, ...); what the "
                "recorder writes is below", encode=encode_meta,
                decode=lambda value: parse_meta(attr_text(value)), summary_key=None),
)  # fmt: skip


def record_value(record: Any, attr: EpisodeAttr) -> Any:
    """`attr`'s value on an `Episode` or `EpisodeInfo`: the field or property it declares, else
    its `extra` entry, else the attribute's default."""
    if hasattr(record, attr.name):
        return getattr(record, attr.name)
    return record.extra[attr.name] if attr.name in record.extra else attr.value_in({})


def record_fields(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """Keyword arguments of the dataclass `cls` (`Episode`, `EpisodeInfo`) for attribute
    `values`: those it declares by name, the others in `extra`."""
    declared = {f.name for f in dataclasses.fields(cls)}
    fields = {k: v for k, v in values.items() if k in declared}
    extra = {k: v for k, v in values.items() if k not in declared}
    return {**fields, "extra": extra} if extra else fields


def stored_attrs(ep: Episode, settings_json: str) -> dict[str, Any]:
    """An episode group's attributes as the writer stores them (its digest aside);
    `settings_json` is the file's settings as stored."""
    return {
        a.name: settings_json if a.origin == "file" else a.encode(record_value(ep, a))
        for a in EPISODE_ATTRS
    }


@dataclass(frozen=True)
class StepColumn:
    """One per-step dataset of an episode group (N rows): a row of docs/format.md's "Datasets of
    an episode" after the frames."""

    name: str
    dtype: np.dtype
    doc: str  # the meaning column of the doc's table
    # the column as the writer takes it from an `Episode` (None: its field of the same name,
    # which the reader fills back)
    derive: Callable[[Episode], np.ndarray] | None = None

    def of(self, ep: Episode) -> np.ndarray:
        """The column of an episode, as the writer stores it."""
        values = getattr(ep, self.name) if self.derive is None else self.derive(ep)
        return np.asarray(values, dtype=self.dtype)


STEP_COLUMNS: tuple[StepColumn, ...] = (
    StepColumn("actions", np.dtype(np.int32),
               "the action id; for Atari the 18-action ALE enum (`NOOP`=0, `FIRE`=1, ... "
               "`DOWNLEFTFIRE`=17, `datasets.env.ATARI_ACTIONS`)"),
    StepColumn("rewards", np.dtype(np.float32), "raw, unclipped game points"),
    StepColumn("log_rewards", np.dtype(np.float32),
               "`sign(r) * log(1 + abs(r))` of `rewards`, computed by the writer",
               derive=lambda ep: log_reward(ep.rewards)),
    StepColumn("terminations", np.dtype(np.bool_), "the game ended (game over) at this step"),
    StepColumn("truncations", np.dtype(np.bool_),
               "the episode was cut at this step (time limit, or the player stopped)"),
    StepColumn("lives", np.dtype(np.int32), "lives after the step (0 for gym envs)"),
)  # fmt: skip
# Per-step datasets and their dtypes. `observations` (and `rgb`) have N+1 rows, the others N.
STEP_FIELDS: dict[str, np.dtype] = {c.name: c.dtype for c in STEP_COLUMNS}
# the columns an `Episode` holds (the others the writer derives from them)
EPISODE_COLUMNS = tuple(c.name for c in STEP_COLUMNS if c.derive is None)


def episode_datasets(rgb: bool) -> list[str]:
    """The names of an episode group's datasets (with `rgb`: the optional screens too)."""
    return [*STEP_FIELDS, "observations", *(["rgb"] if rgb else [])]
