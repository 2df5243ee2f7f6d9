"""Check a demo file against the format (docs/format.md) and report every problem found.

`validate(path_or_demofile)` never stops at the first problem: each one becomes a `Problem`
naming the file, the episode group and the field. The small per-step columns are always read
(in a version 2 file HDF5 verifies each chunk's Fletcher-32 checksum as it reads it); frames
stay on disk unless `frames=True` asks for every chunk to be read back. In a version 3 file
every attribute set and every dataset read is compared with its CRC-32 digest; in a version 4
file each episode's index row is compared with its group too.

`quick=True` (`dqfd inspect --quick`) checks a version 4 file from its index instead: every
row against its digest, the attributes and dataset shapes, dtypes and lengths the rows hold
(the same checks, on the rows' values), and `actions` and `rewards` (the summary's columns),
read and compared with the rows' digests; the groups' own attributes, the other columns and
the frames are not read. Other versions ignore it.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from datasets.digests import (
    ATTRS_DIGEST,
    DATA_DIGEST,
    attrs_digest,
    data_digest,
    mismatch,
    stored_digest,
)
from datasets.env import ATARI_ACTIONS, EnvSettings, log_reward, make_env
from datasets.format import (
    ATARI_OBS_DTYPE,
    EPISODE_ATTRS,
    EPISODE_PREFIX,
    RGB_DTYPE,
    STEP_FIELDS,
    VECTOR_OBS_DTYPE,
    is_integer,
    parse_settings,
)
from datasets.index import (
    INDEX,
    DatasetFacts,
    IndexRow,
    attr_differences,
    dataset_differences,
    group_facts,
)
from datasets.preflight import memory_problem
from datasets.reader import (
    MAX_CHUNK_BYTES,
    DemoFile,
    DemoFileError,
    read_attrs,
    read_refusal,
    storage_problem,
)
from datasets.text import escape_controls

ROOT_ATTRS = ("created", "created_by", "ale_version", "gymnasium_version")
ROOT_ATTRS_V2 = (*ROOT_ATTRS, "opencv_version")  # and rom_md5 for Atari games
TEMP_PREFIX = "_writing_"  # a group the writer had not finished when it was interrupted

QUICK_COLUMNS = ("actions", "rewards")  # what quick=True reads of a version 4 file's episodes
LOG_REWARD_TOLERANCE = 1e-5  # float32 storage of sign(r) * log1p(|r|)
FRAME_BLOCK_CHUNKS = 16  # frame chunks read at a time when reading every chunk


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a file: where (file, episode group, field) and what."""

    file: str
    episode: str | None
    field: str
    message: str
    severity: str = "error"  # "error" makes the file invalid; "warning" does not

    def __str__(self) -> str:
        where = [self.file, *([self.episode] if self.episode else []), self.field]
        tag = "" if self.severity == "error" else f"{self.severity}: "
        return escape_controls(f"{': '.join(where)}: {tag}{self.message}")


@dataclass
class Report:
    """The outcome of validating one file."""

    file: str
    problems: list[Problem] = field(default_factory=list)

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.severity != "error"]

    @property
    def ok(self) -> bool:
        """True when there is no error (warnings allowed)."""
        return not self.errors

    @property
    def invalid_episodes(self) -> set[str]:
        """Names of the episode groups with at least one error."""
        return {p.episode for p in self.errors if p.episode is not None}

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.file, "ok": self.ok, "problems": [asdict(p) for p in self.problems]}


def validate(
    source: DemoFile | str | os.PathLike, frames: bool = False, quick: bool = False
) -> Report:
    """Validate a demo file given as a path or an open `DemoFile`.

    A file that cannot be opened at all gives a report with exactly one problem. With
    `frames=True` every chunk of `observations` and `rgb` is read back too, which verifies
    their checksums (version 2) or at least that they decompress (version 1). `quick=True`
    checks a version 4 file from its index (module docstring); it excludes `frames`.
    """
    if quick and frames:
        raise ValueError("quick and frames exclude each other")
    if isinstance(source, DemoFile):
        return _validate_open(source, frames, quick)
    path = Path(source)
    try:
        demos = DemoFile(path, strict=False)
    except DemoFileError as e:
        message = str(e)
        prefix = f"{path}: "
        message = message[len(prefix) :] if message.startswith(prefix) else message
        return Report(str(path), [Problem(str(path), None, "file", message)])
    with demos:
        return _validate_open(demos, frames, quick)


def _validate_open(demos: DemoFile, frames: bool, quick: bool = False) -> Report:
    report = Report(str(demos.path))
    checker = _Checker(demos, report, frames, quick and demos.indexed)
    checker.root()
    for episode, message, severity in demos.index_problems:  # the others with their episode
        if episode is None or episode not in demos.h5:
            checker.add(episode, "index", message, severity)
    names = [n for n in sorted(demos.h5.keys(), key=_group_order) if n.startswith(EPISODE_PREFIX)]
    clean = _Screen(checker).clean(names) if checker.rows else set()
    for name in names:
        if name not in clean:  # every check, one episode at a time, each problem named
            checker.episode(name)
    return report


def _group_order(name: str) -> tuple[int, str]:
    suffix = name[len(EPISODE_PREFIX) :]
    return (
        (int(suffix), name) if name.startswith(EPISODE_PREFIX) and suffix.isdigit() else (-1, name)
    )


@lru_cache(maxsize=16)
def _num_actions(settings_json: str) -> int:
    settings = EnvSettings.from_json(settings_json)
    if settings.kind == "atari" and settings.full_action_space:
        return len(ATARI_ACTIONS)
    env = make_env(settings)
    try:
        return int(env.action_space.n)
    finally:
        env.close()


def read_error(e: BaseException) -> str:
    """What an HDF5 read error means, in one line."""
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    if "filter returned failure" in text:
        return "damaged data: its checksum or decompression failed"
    return text


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _attr(value: Any) -> Any:
    return value.decode() if isinstance(value, bytes) else value


class RowDataset:
    """A dataset as its index row describes it, for the checks of `quick=True`: its shape,
    dtype and digest from the row, its rows (`d[()]`) read from the file with h5py's
    low-level API, into an array of the row's shape (a dataset of another shape fails)."""

    chunks = None

    def __init__(self, demos: DemoFile, path: bytes, facts: DatasetFacts):
        self._file, self._path, self.facts = demos.h5, path, facts
        self.shape, self.ndim, self.dtype = facts.shape, facts.ndim, facts.dtype
        self.fletcher32 = facts.fletcher32
        self.attrs = {} if facts.crc32 is None else {DATA_DIGEST: facts.crc32}

    def __getitem__(self, key: tuple) -> np.ndarray:
        try:
            d = h5py.h5d.open(self._file.id, self._path)
        except (KeyError, ValueError, TypeError) as e:  # missing
            raise OSError(f"does not match its index row ({read_error(e)})") from e
        if d.shape != tuple(self.shape):  # h5py reads into `out` whatever the dataset's shape
            raise OSError(f"does not match its index row (shape {d.shape}, the row says "
                          f"{tuple(self.shape)})")  # fmt: skip
        refusal = read_refusal({"": h5py.Dataset(d)}, "it")  # before the row's shape is taken
        if refusal is not None:
            raise OSError(refusal.removeprefix("it: : ").removeprefix("it: "))
        out = np.empty(self.shape, self.dtype)
        try:
            d.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
        except (KeyError, ValueError, TypeError) as e:  # another shape or type
            raise OSError(f"does not match its index row ({read_error(e)})") from e
        return out


class RowGroup:
    """An episode group as its index row describes it (`get` gives RowDataset)."""

    def __init__(self, demos: DemoFile, row: IndexRow):
        self._demos, self.row = demos, row

    def get(self, key: str) -> RowDataset | None:
        facts = self.row.datasets.get(key)
        path = f"{self.row.episode}/{key}".encode()
        return None if facts is None else RowDataset(self._demos, path, facts)


DATASETS = (h5py.Dataset, RowDataset)


class _Screen:
    """The checks of `quick=True` on many episodes at once: the episodes whose index rows and
    columns pass every check, found with cheap per-row tests and numpy over all the episodes'
    columns together. Any episode that might have a problem (an error or a warning) is left
    to `_Checker.episode`, which names it exactly as it does for every other file."""

    def __init__(self, checker: _Checker):
        self.c = checker
        self.demos = checker.demos
        self.settings_ok: dict[Any, bool] = {}  # by the settings' text
        s = self.demos.settings
        if s.kind == "atari":
            self.obs = (ATARI_OBS_DTYPE, (s.frame_size, s.frame_size))
        else:
            self.obs = (VECTOR_OBS_DTYPE, None)

    def clean(self, names: list[str]) -> set[str]:
        """The names among `names` with nothing to report; fills `checked_columns` for them."""
        infos = {e.name: e for e in self.demos.episodes}
        rows = []
        for name in names:
            row, info = self.demos.rows.get(name), infos.get(name)
            if name in self.c.index_problems or row is None or info is None:
                continue
            if self.row_ok(name, row):
                rows.append(row)
        lengths = np.array([r.attrs["length"] for r in rows], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(lengths)])
        need = int(starts[-1]) * sum(np.dtype(STEP_FIELDS[k]).itemsize for k in QUICK_COLUMNS)
        if memory_problem(need, "") is not None:
            return set()  # each episode's own check names what cannot be read
        columns = {key: np.empty(int(starts[-1]), STEP_FIELDS[key]) for key in QUICK_COLUMNS}
        good = np.ones(len(rows), bool)
        file_id = self.demos.h5.id
        for k, row in enumerate(rows):
            for key, out in columns.items():
                part = out[starts[k] : starts[k + 1]]
                try:
                    d = h5py.h5d.open(file_id, f"{row.episode}/{key}".encode())
                    if d.shape != part.shape:  # a read into `part` would run past its end
                        raise ValueError("not the shape its row says")
                    d.read(h5py.h5s.ALL, h5py.h5s.ALL, part)
                except (KeyError, OSError, RuntimeError, ValueError, TypeError):
                    good[k] = False  # the episode's own check names it
                    break
                if data_digest(part) != row.datasets[key].crc32:
                    good[k] = False
                    break
        if rows:
            first = starts[:-1]
            actions, rewards = columns["actions"], columns["rewards"]
            n_actions = _num_actions(self.demos.settings.to_json())
            bad = (actions < 0) | (actions >= n_actions) | ~np.isfinite(rewards)
            good &= np.add.reduceat(bad, first) == 0
            sums = np.add.reduceat(rewards.astype(np.float64), first)
            scores = np.array([float(r.attrs["score"]) for r in rows])
            tol = np.maximum(1e-9 * np.maximum(np.abs(sums), np.abs(scores)), 1e-6)
            good &= np.abs(sums - scores) <= tol
        out = set()
        for k in np.flatnonzero(good):
            row = rows[k]
            out.add(row.episode)
            for key, values in columns.items():
                self.demos.checked_columns[(row.episode, key)] = values[starts[k] : starts[k + 1]]
        return out

    def row_ok(self, name: str, row: IndexRow) -> bool:
        """Whether nothing in the row itself gives a problem (False: let the checker look)."""
        a = row.attrs
        suffix = name[len(EPISODE_PREFIX) :]
        if not suffix.isdigit() or str(int(suffix)) != suffix:
            return False
        for attr in EPISODE_ATTRS:
            if attr.name not in a or attr.problem(a[attr.name]) is not None:
                return False  # a missing optional one: a warning
        settings, n = a["settings"], a["length"]
        if settings not in self.settings_ok:
            self.settings_ok[settings] = not self.c.settings_differ(settings)
        if not self.settings_ok[settings] or type(n) is not int or n < 1:
            return False
        # attrs_crc32 is not recomputed here: the row's own digest covers it, as written
        if self.demos.digests and type(a.get(ATTRS_DIGEST)) is not int:
            return False
        return self.datasets_ok(row, n)

    def datasets_ok(self, row: IndexRow, n: int) -> bool:
        """The row's datasets: every one present with its dtype and shape, a checksum filter
        (version 2 on) and a digest (version 3 on); nothing else."""
        sets = row.datasets
        checksums, digests = self.demos.checksums, self.demos.digests

        def ok(key: str, dtype: np.dtype, shape: tuple | None, ndim: int) -> bool:
            f = sets.get(key)
            return (
                f is not None
                and f.dtype == dtype
                and len(f.shape) == ndim
                and f.shape[0] == (n if key in STEP_FIELDS else n + 1)
                and (shape is None or f.shape[1 : 1 + len(shape)] == shape)
                and (f.fletcher32 or not checksums)
                and (isinstance(f.crc32, int) or not digests)
            )

        if not all(ok(key, dtype, None, 1) for key, dtype in STEP_FIELDS.items()):
            return False
        dtype, frame = self.obs
        if not ok("observations", dtype, frame, 3 if frame else 2):
            return False
        if "rgb" in sets and not (ok("rgb", RGB_DTYPE, None, 4) and sets["rgb"].shape[3] == 3):
            return False
        return len(sets) == len(STEP_FIELDS) + 1 + ("rgb" in sets)


class _Checker:
    """Collects problems into a report; one method per level of the file."""

    def __init__(self, demos: DemoFile, report: Report, frames: bool, rows: bool = False):
        self.demos = demos
        self.rows = rows  # check episodes with an index row from the row (quick=True)
        self.index_problems: dict[str, list[tuple[str, str]]] = {}  # by episode
        for episode, message, severity in demos.index_problems:
            if episode is not None:
                self.index_problems.setdefault(episode, []).append((message, severity))
        self.report = report
        self.frames = frames
        self.file = str(demos.path)
        self.settings = demos.settings
        # Digest mismatches of the episode being checked: reported only if it has no other
        # error (they are there for damage that no other check sees; an episode that fails one
        # is invalid already, and its lines say what is wrong with it).
        self.digest_problems: list[Problem] = []

    def add(self, episode: str | None, field: str, message: str, severity: str = "error") -> None:
        self.report.problems.append(Problem(self.file, episode, field, message, severity))

    # --- root ------------------------------------------------------------------------------
    def root(self) -> None:
        attrs = self.demos.h5.attrs
        wanted = ROOT_ATTRS_V2 if self.demos.checksums else ROOT_ATTRS
        if self.demos.checksums and self.settings.kind == "atari":
            wanted = (*wanted, "rom_md5")
        for key in wanted:
            if key not in attrs:
                self.add(None, key, "root attribute missing", "warning")
        for name in self.demos.h5.keys():  # keys only: a dangling temp group cannot be opened
            if name.startswith(EPISODE_PREFIX) or (name == INDEX and self.demos.indexed):
                continue
            if name.startswith(TEMP_PREFIX):
                self.add(
                    None, name, "unfinished episode of an interrupted write (ignored)", "warning"
                )
            else:
                self.add(None, name, "unexpected top-level object (ignored)", "warning")
        if self.demos.digests:
            self.attrs_digest(None, attrs)

    def attrs_digest(self, name: str | None, attrs: Any) -> None:
        """Compare an attribute set (the root's or an episode's) with its digest."""
        try:
            computed = attrs_digest(attrs)
        except (OSError, RuntimeError, ValueError, TypeError) as e:
            self.add(name, ATTRS_DIGEST, f"the attributes cannot be read: {e}")
            return
        wrong = mismatch(stored_digest(attrs, ATTRS_DIGEST), computed, "attributes")
        if wrong:
            self.digest_mismatch(name, ATTRS_DIGEST, wrong)

    def digest_mismatch(self, name: str | None, key: str, message: str) -> None:
        """A root digest problem now; an episode's once the episode is checked."""
        problem = Problem(self.file, name, key, message)
        if name is None:
            self.report.problems.append(problem)
        else:
            self.digest_problems.append(problem)

    def data_digest(self, name: str, key: str, d: h5py.Dataset, computed: int | None) -> None:
        """Compare a dataset's rows (their CRC-32 `computed`, None when not read) with its
        digest; a dataset not read is only checked for having one."""
        if not self.demos.digests:
            return
        stored = stored_digest(d.attrs, DATA_DIGEST)
        if computed is None and isinstance(stored, int):
            return
        wrong = mismatch(stored, computed or 0, "contents")
        if wrong:
            self.digest_mismatch(name, key, wrong)

    def settings_differ(self, text: str | bytes) -> list[str]:
        """How an episode's valid `settings` (as stored) differ from the file's."""
        return parse_settings(_attr(text)).differences(self.settings)

    # --- one episode -----------------------------------------------------------------------
    def episode(self, name: str) -> None:
        """Every check of one episode, then what is wrong with its index row."""
        self.episode_checks(name)
        for message, severity in self.index_problems.get(name, ()):
            self.add(name, "index", message, severity)

    def episode_checks(self, name: str) -> None:
        row = self.demos.rows.get(name)
        from_row = self.rows and row is not None and self.demos.episode_attrs(name) is not None
        try:
            g: Any = RowGroup(self.demos, row) if from_row else self.demos.h5[name]
        except (KeyError, OSError, RuntimeError) as e:
            self.add(name, "group", f"cannot be read: {e}")
            return
        if not isinstance(g, (h5py.Group, RowGroup)):
            self.add(name, "group", "is a dataset, expected a group")
            return
        suffix = name[len(EPISODE_PREFIX) :]
        if not suffix.isdigit():
            self.add(name, "group", f"name should be {EPISODE_PREFIX}<number>")
        elif str(int(suffix)) != suffix:  # one spelling per id: episode_2, never episode_02
            canonical = f"{EPISODE_PREFIX}{int(suffix)}"
            also = f" ({canonical} is in the file too)" if canonical in self.demos.h5 else ""
            self.add(name, "group", f"name should be {canonical}, without leading zeros{also}")
        start = len(self.report.problems)
        self.digest_problems = []
        settings = self.attributes(name, g)
        n, good = self.datasets(name, g, settings)
        if good:
            self.values(name, g, n, good)
        if row is not None and isinstance(g, h5py.Group):  # the row against its group
            self.compare_row(name, g, row)
        if not any(p.severity == "error" for p in self.report.problems[start:]):
            self.report.problems.extend(self.digest_problems)

    def compare_row(self, name: str, g: h5py.Group, row: IndexRow) -> None:
        """An index row must say what its group holds (reported like a digest mismatch)."""
        try:
            attrs, facts = group_facts(g)
        except (OSError, RuntimeError, ValueError, TypeError):
            return  # what cannot be read is reported already
        differ = attr_differences(row.attrs, attrs) + dataset_differences(row.datasets, facts)
        if differ:
            self.digest_mismatch(name, "index", f"row {row.line} differs from the group "
                                 f"({'; '.join(differ)})")  # fmt: skip

    def attributes(self, name: str, g: h5py.Group | RowGroup) -> EnvSettings:
        """Check the episode's attributes; returns the settings its frames should follow."""
        # read on open, in one pass (from the index row in a version 4 file: only quick=True
        # checks those; otherwise the group's own are read and the row compared with them)
        from_row = self.demos.indexed and name in self.demos.rows
        a: Any = None if from_row and not self.rows else self.demos.episode_attrs(name)
        unreadable: dict[str, str] = {}
        if a is None:
            a, unreadable = read_attrs(g)  # the readable ones; each other one named
            for key, why in unreadable.items():
                self.add(name, key, f"cannot be read (damaged file: {why})")
        self.ep_attrs = a  # for the checks of the datasets against the attributes
        for attr in EPISODE_ATTRS:
            if attr.name not in a and attr.name not in unreadable:
                self.add(name, attr.name, "attribute missing",
                         "error" if attr.required else "warning")  # fmt: skip
        valid = set()
        for attr in EPISODE_ATTRS:
            if attr.name in a:
                problem = attr.problem(_attr(a[attr.name]))
                if problem is None:
                    valid.add(attr.name)
                else:
                    self.add(name, attr.name, problem)
        settings = self.settings
        if "settings" in valid:  # and as the file's
            settings = parse_settings(_attr(a["settings"]))
            diff = self.settings_differ(a["settings"])
            if diff:
                self.add(name, "settings", f"differ from the file's ({'; '.join(diff)})")
        if self.demos.digests:
            self.attrs_digest(name, a)
        return settings

    def datasets(self, name: str, g: h5py.Group, settings: EnvSettings) -> tuple[int, set[str]]:
        """Check presence, dtypes, shapes and lengths; returns the episode length and the
        per-step columns whose dtype and length are right (their values get checked)."""
        good: set[str] = set()
        self.columns: dict[str, h5py.Dataset] = {}
        lengths: dict[str, int] = {}
        for key, dtype in STEP_FIELDS.items():
            d = g.get(key)
            if not isinstance(d, DATASETS):
                self.add(name, key, "dataset missing" if d is None else "is a group, not a dataset")
                continue
            if self.unsafe(name, key, d):
                continue
            if d.ndim != 1:
                self.add(name, key, f"shape {d.shape}, expected one value per step")
                continue
            lengths[key] = d.shape[0]
            self.checksum(name, key, d)
            if d.dtype != dtype:
                self.add(name, key, f"dtype {d.dtype}, expected {dtype}")
            else:
                good.add(key)
                self.columns[key] = d
        frame_rows: dict[str, int] = {}
        obs = g.get("observations")
        if not isinstance(obs, DATASETS):
            self.add(name, "observations", "dataset missing" if obs is None else "is a group")
        elif not self.unsafe(name, "observations", obs):
            if settings.kind == "atari":
                want_dtype = ATARI_OBS_DTYPE
                ok_shape = obs.ndim == 3 and obs.shape[1:] == (settings.frame_size,) * 2
                want_shape = f"(N+1, {settings.frame_size}, {settings.frame_size})"
            else:
                want_dtype = VECTOR_OBS_DTYPE
                ok_shape = obs.ndim == 2
                want_shape = "(N+1, features)"
            self.checksum(name, "observations", obs)
            if obs.dtype != want_dtype:
                self.add(name, "observations", f"dtype {obs.dtype}, expected {want_dtype}")
            if not ok_shape:
                self.add(name, "observations", f"shape {obs.shape}, expected {want_shape}")
            if obs.ndim >= 1:
                frame_rows["observations"] = obs.shape[0]
        rgb = g.get("rgb")
        if rgb is not None:
            if not isinstance(rgb, DATASETS):
                self.add(name, "rgb", "is a group, not a dataset")
            elif not self.unsafe(name, "rgb", rgb):
                self.checksum(name, "rgb", rgb)
                if rgb.dtype != RGB_DTYPE:
                    self.add(name, "rgb", f"dtype {rgb.dtype}, expected {RGB_DTYPE}")
                if rgb.ndim != 4 or rgb.shape[-1] != 3:
                    self.add(name, "rgb", f"shape {rgb.shape}, expected (N+1, height, width, 3)")
                if rgb.ndim >= 1:
                    frame_rows["rgb"] = rgb.shape[0]

        # The episode length is what most of its parts agree on; each part that disagrees is
        # reported against it (so one short dataset gives one problem, not six).
        votes = list(lengths.values()) + [r - 1 for r in frame_rows.values()]
        length_attr = self.ep_attrs.get("length")
        try:
            attr_n = int(_attr(length_attr)) if is_integer(length_attr) else None
        except (TypeError, ValueError, OverflowError):
            attr_n = None
        if attr_n is not None:
            votes.append(attr_n)
        if not votes:
            return 0, set()
        n = Counter(votes).most_common(1)[0][0]
        for key, rows in lengths.items():
            if rows != n:
                self.add(name, key, f"{rows} rows, but the episode has {n} steps")
                good.discard(key)
        for key, rows in frame_rows.items():
            if rows != n + 1:
                self.add(name, key, f"{rows} rows, expected {n + 1} (steps + 1)")
        if attr_n is not None and attr_n != n:
            self.add(name, "length", f"attribute says {attr_n}, the datasets have {n} steps")
        if n < 1:
            self.add(name, "length", "the episode has no steps; an episode needs at least one")
            return n, set()  # nothing to read
        frame_sets = {"observations": obs, "rgb": rgb}
        for key in frame_rows:
            if self.frames:
                self.read_frames(name, frame_sets[key], key)
            else:
                self.data_digest(name, key, frame_sets[key], None)
        return n, good

    def unsafe(self, name: str, key: str, d: Any) -> bool:
        """Whether dataset `key` must not be read (reported: reader.storage_problem)."""
        problem = storage_problem(d) if isinstance(d, h5py.Dataset) else None
        if problem is not None:
            self.add(name, key, problem)
        return problem is not None

    def checksum(self, name: str, key: str, d: h5py.Dataset) -> None:
        """A version 2 dataset should carry the Fletcher-32 filter (one written by other tools
        may not: it reads, but damage to it cannot be detected)."""
        if self.demos.checksums and not d.fletcher32:
            self.add(name, key, "no Fletcher-32 checksum: damage cannot be detected", "warning")

    def read_frames(self, name: str, d: h5py.Dataset, key: str) -> None:
        """Read every chunk of the frame dataset `key`: report the chunks that cannot be read
        (a checksum or decompression failure) and non-finite vector observations."""
        rows = max(1, d.chunks[0] if d.chunks else d.shape[0])
        chunk_bytes = rows * max(1, int(np.prod(d.shape[1:], dtype=np.int64))) * d.dtype.itemsize
        step = rows * max(1, min(FRAME_BLOCK_CHUNKS, MAX_CHUNK_BYTES // max(1, chunk_bytes)))
        bad: list[tuple[int, str]] = []
        non_finite = None
        crc = 0  # of the rows read so far, in order
        for start in range(0, d.shape[0], step):
            try:
                blocks = [d[start : start + step]]
            except (OSError, RuntimeError, ValueError):  # find the chunks that fail
                blocks = []
                for a in range(start, min(start + step, d.shape[0]), rows):
                    try:
                        blocks.append(d[a : a + rows])
                    except (OSError, RuntimeError, ValueError) as e:
                        bad.append((a, read_error(e)))
            if not bad:
                for block in blocks:
                    crc = data_digest(block, crc)
            if non_finite is None and d.dtype.kind == "f":
                for block in blocks:
                    if not np.all(np.isfinite(block)):
                        non_finite = start
                        break
        if bad:
            (a, why), more = bad[0], len(bad) - 1
            rest = f" and {more} more chunk{'s' * (more != 1)}" if more else ""
            self.add(name, key, f"rows {a}..{a + rows - 1}{rest} cannot be read ({why})")
        if non_finite is not None:
            self.add(name, key, f"non-finite values in rows {non_finite}..")
        if not bad:  # a chunk that cannot be read is reported already
            self.data_digest(name, key, d, crc)

    def values(self, name: str, g: h5py.Group, n: int, good: set[str]) -> None:
        """Check the per-step values of the columns whose dtype and length are right."""
        cols = {}
        keys = sorted(good.intersection(QUICK_COLUMNS) if self.rows else good)
        if not self.rows:  # (quick=True: each RowDataset read checks itself)
            refusal = read_refusal({k: self.columns[k] for k in keys}, name)
            if refusal is not None:
                self.add(name, keys[0], refusal.removeprefix(f"{name}: "))
                return
        for key in keys:
            try:
                cols[key] = self.columns[key][()]
            except (OSError, RuntimeError) as e:
                self.add(name, key, f"cannot be read ({read_error(e)})")
            else:
                self.data_digest(name, key, self.columns[key], data_digest(cols[key]))
        for key in good.difference(cols):  # not read (quick=True): it must have a digest
            self.data_digest(name, key, self.columns[key], None)
        for key in ("actions", "rewards"):  # the summary's (of valid episodes only)
            if key in cols:
                self.demos.checked_columns[(name, key)] = cols[key]
        if "actions" in cols:
            settings_json = str(_attr(self.ep_attrs.get("settings", self.settings.to_json())))
            try:
                n_actions = _num_actions(settings_json)
            except (ValueError, TypeError):
                n_actions = _num_actions(self.settings.to_json())
            actions = cols["actions"]
            bad = (actions < 0) | (actions >= n_actions)
            if bad.any():
                t = _first(bad)
                self.add(
                    name,
                    "actions",
                    f"{int(bad.sum())} out of range 0..{n_actions - 1} "
                    f"(first at step {t}: {int(actions[t])})",
                )
        finite = None
        if "rewards" in cols:
            rewards = cols["rewards"]
            finite = np.isfinite(rewards)
            if not finite.all():
                t = _first(~finite)
                self.add(
                    name,
                    "rewards",
                    f"{int((~finite).sum())} NaN or infinite values "
                    f"(first at step {t}: {rewards[t]})",
                )
            if "log_rewards" in cols:
                logs = cols["log_rewards"]
                expected = log_reward(rewards).astype(np.float32)
                wrong = finite & ~np.isclose(logs, expected, rtol=LOG_REWARD_TOLERANCE, atol=1e-6)
                if wrong.any():
                    t = _first(wrong)
                    self.add(
                        name,
                        "log_rewards",
                        f"{int(wrong.sum())} values differ from sign(r)*log(1+|r|) (first at "
                        f"step {t}: {float(logs[t]):.6g}, expected {float(expected[t]):.6g})",
                    )
            if "score" in self.ep_attrs and finite.all():
                try:
                    score = float(_attr(self.ep_attrs["score"]))
                except (TypeError, ValueError):
                    score = None
                total = float(np.sum(rewards, dtype=np.float64))
                if score is not None and not math.isclose(score, total, rel_tol=1e-9, abs_tol=1e-6):
                    self.add(
                        name, "score", f"attribute says {score:g}, the rewards sum to {total:g}"
                    )
        for key in ("terminations", "truncations"):
            if key in cols:
                early = np.flatnonzero(cols[key][:-1])
                if early.size:
                    more = f" and {early.size - 1} more" if early.size > 1 else ""
                    self.add(
                        name,
                        key,
                        f"flag set at step {int(early[0])}, before the last step ({n - 1}){more}",
                    )
        if "terminations" in cols and "truncations" in cols:
            term, trunc = cols["terminations"], cols["truncations"]
            if not (term[-1] or trunc[-1]):
                self.add(name, "terminations", "the last step is neither terminated nor truncated")
            reason = str(_attr(self.ep_attrs.get("end_reason", "")))
            if reason in ("game_over", "goal_reached") and not term[-1]:
                self.add(name, "end_reason", f"{reason}, but the last step is not terminated")
            if reason == "time_limit" and not trunc[-1]:
                self.add(name, "end_reason", "time_limit, but the last step is not truncated")
        if "lives" in cols and (cols["lives"] < 0).any():
            self.add(name, "lives", f"negative values (first at step {_first(cols['lives'] < 0)})")
