"""Open a demo file read-only and give lazy access to its episodes and transitions."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from datasets.digests import DATA_DIGEST, data_digest, mismatch, stored_digest
from datasets.env import EnvSettings
from datasets.format import (
    EPISODE_ATTRS,
    EPISODE_COLUMNS,
    EPISODE_PREFIX,
    FORMAT,
    READABLE_VERSIONS,
    Episode,
    EpisodeInfo,
    attr_text,
    episode_datasets,
    has_checksums,
    has_digests,
    has_index,
    record_fields,
    record_value,
)
from datasets.index import INDEX, IndexRow, attr_differences, read_index
from datasets.locks import FileBusyError, ReaderLock
from datasets.text import escape_controls


class DemoFileError(Exception):
    """A demo file that cannot be read; the message names the file and what is wrong (with
    the control characters of any text from the file escaped)."""

    def __str__(self) -> str:
        return escape_controls(super().__str__())


def _shown(value: Any) -> str:
    """An attribute's value as a message shows it: strings quoted, numbers as they are."""
    return repr(attr_text(value)) if isinstance(value, (str, bytes)) else str(value)


def read_attrs(obj: h5py.Group | h5py.Dataset) -> tuple[dict[str, Any], dict[str, str]]:
    """An object's attributes in one pass, and `{name: why}` for those that cannot be read (a
    damaged global heap holds the text of some): the readable ones are all returned."""
    try:  # each attribute read once (h5py reads one per lookup otherwise)
        return dict(obj.attrs.items()), {}
    except (OSError, RuntimeError, ValueError, TypeError):
        pass
    good: dict[str, Any] = {}
    bad: dict[str, str] = {}
    for key in obj.attrs.keys():
        try:
            good[key] = obj.attrs[key]
        except (OSError, RuntimeError, ValueError, TypeError) as e:
            bad[key] = str(e).splitlines()[0] if str(e) else type(e).__name__
    return good, bad


# The largest chunk read: HDF5 inflates a whole chunk to read any row of it. The writer's are at
# most 4 MB (a column's 2^20 int32 steps); a chunk declared larger (up to HDF5's 4 GB, from a
# few kB on disk) is refused before it is inflated.
MAX_CHUNK_BYTES = 16 * 2**20


def storage_problem(d: h5py.Dataset) -> str | None:
    """What makes reading dataset `d` unsafe, in one line, from its metadata alone: chunks that
    would inflate beyond MAX_CHUNK_BYTES each, or rows it declares without the chunks that hold
    them (10^12 declared elements in a file of kB: reading them would take the memory and time
    of their declared size, for fill values). None for a dataset as the writer makes them."""
    itemsize = d.dtype.itemsize
    if d.chunks is not None:
        chunk = int(np.prod(d.chunks, dtype=np.int64)) * itemsize
        if chunk > MAX_CHUNK_BYTES:
            return (f"chunks of {chunk / 2**20:.4g} MiB, beyond the {MAX_CHUNK_BYTES // 2**20} "
                    "MiB this tool inflates at once (a decompression bomb?)")  # fmt: skip
        slots = 1
        for n, c in zip(d.shape, d.chunks, strict=True):
            slots *= -(-n // c)
        try:
            stored = d.id.get_num_chunks()
        except (AttributeError, RuntimeError, OSError, ValueError):
            return None
        if stored < slots:
            return (f"declares shape {d.shape} ({d.size:,} values) but holds {stored:,} of its "
                    f"{slots:,} chunks")  # fmt: skip
        return None
    try:
        stored = d.id.get_storage_size()
    except (RuntimeError, OSError, ValueError):
        return None
    if d.size and stored < d.size * itemsize:
        return f"declares shape {d.shape} ({d.size:,} values) but holds {stored:,} bytes of them"
    return None


def read_refusal(datasets: dict[str, h5py.Dataset], where: str) -> str | None:
    """Why the datasets `{name: dataset}` should not be read whole into memory: the first
    one's storage_problem, or their total size beyond the memory available (`where` names
    them, "episode_3"); None when they can be read."""
    from datasets.preflight import memory_problem

    for name, d in datasets.items():
        problem = storage_problem(d)
        if problem is not None:
            return f"{where}: {name}: {problem}"
    need = sum(d.size * d.dtype.itemsize for d in datasets.values())
    problem = memory_problem(need, "reading it")
    return None if problem is None else f"{where}: {problem}"


def open_h5(path: str | os.PathLike) -> h5py.File:
    """Open an HDF5 file read-only, turning every way it can fail into DemoFileError."""
    p = Path(path)
    if not p.exists():
        raise DemoFileError(f"{p}: no such file")
    if p.is_dir():
        raise DemoFileError(f"{p}: is a directory, not a demo file")
    if not p.is_file():  # a FIFO would block the read until someone writes to it
        from datasets.preflight import output_problem

        raise DemoFileError(f"{p}: {output_problem(p) or 'not a regular file'}")
    if p.stat().st_size == 0:
        raise DemoFileError(f"{p}: empty file")
    if not h5py.is_hdf5(p):
        raise DemoFileError(f"{p}: not an HDF5 file")
    try:
        return h5py.File(p, "r", locking=False)
    except OSError as e:
        raise DemoFileError(f"{p}: HDF5 file cannot be opened (truncated or damaged?): {e}") from e


class DemoFile:
    """A demo file opened read-only. Use as a context manager.

    Checks the format and version on open (raising DemoFileError); `validate()` in
    datasets.validate checks the rest. Frames stay on disk until asked for.
    """

    def __init__(self, path: str | os.PathLike, strict: bool = True):
        self.path = Path(path)
        try:  # waits for an episode that another process is writing
            self._lock = ReaderLock(self.path)
        except FileBusyError as e:
            raise DemoFileError(str(e)) from None
        # the pid of another process that is writing to the file now (-1: unknown), or None
        self.writer_pid = self._lock.writer
        try:
            self.h5 = open_h5(self.path)
        except BaseException:
            self._lock.close()
            raise
        # With strict=False an episode whose attributes cannot be read is left out of
        # `episodes` and listed here (group name -> why), so validation can report them all.
        self.damaged: dict[str, str] = {}
        self._strict = strict
        self._attrs: dict[str, dict[str, Any]] = {}  # each episode's attributes, read on open
        # The actions and rewards validation read, (group, name) -> rows, so that the summary
        # does not open and read them again (it concatenates them all anyway).
        self.checked_columns: dict[tuple[str, str], np.ndarray] = {}
        # Version 4: the index rows by episode name, and (episode or None, message, severity)
        # for what is wrong with the index (validation reports them; strict opens raise on
        # the errors). Episodes without a row are read from their groups.
        self.rows: dict[str, IndexRow] = {}
        self.index_problems: list[tuple[str | None, str, str]] = []
        self.index_readable = False
        try:
            self._check_root()
            self.episodes: list[EpisodeInfo] = []
            names = self._episode_names()
            if self.indexed:
                self._read_index(names)
            for name in names:
                row = self.rows.get(name)
                try:
                    self.episodes.append(
                        self._info(name)
                        if row is None
                        else self._info_from(name, row.attrs, "rgb" in row.datasets)
                    )
                except (DemoFileError, OSError, KeyError, ValueError, TypeError,
                        OverflowError) as e:  # fmt: skip
                    if strict:
                        raise
                    self.damaged[name] = str(e)
        except DemoFileError:
            self.close()
            raise
        except (OSError, KeyError, ValueError, RuntimeError, TypeError, OverflowError) as e:
            self.close()
            raise DemoFileError(f"{self.path}: damaged file: {e}") from e
        lengths = np.array([e.length for e in self.episodes], dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(lengths)])

    def _check_root(self) -> None:
        fmt = self.h5.attrs.get("format")
        if fmt is None:
            keys = ", ".join(sorted(self.h5.keys())[:5])
            names = set(self.h5.keys()) | set(self.h5.attrs.keys())
            looks = (
                "; it looks like a Minari dataset"
                if {"total_episodes", "total_steps"} <= names
                else "; it looks like a D4RL dataset"
                if {"observations", "actions", "rewards", "terminals"} <= names
                else ""
            )
            raise DemoFileError(
                f"{self.path}: not a dqfd demo file (no 'format' attribute; top-level keys: "
                f"{keys or 'none'}{looks})"
            )
        if attr_text(fmt) != FORMAT:
            raise DemoFileError(f"{self.path}: format is {attr_text(fmt)!r}, expected {FORMAT!r}")
        version = self.h5.attrs.get("format_version")
        # an integer, stored as one: "2" (a string) and True (a bool) are not versions
        integer = isinstance(version, (int, np.integer)) and not isinstance(version, bool)
        self.version = int(version) if integer else -1
        if self.version not in READABLE_VERSIONS:
            raise DemoFileError(
                f"{self.path}: format_version {_shown(version)} is not supported (this tool reads "
                f"versions {', '.join(map(str, READABLE_VERSIONS))})"
            )
        try:
            self.settings = EnvSettings.from_json(attr_text(self.h5.attrs["settings"]))
        except (KeyError, ValueError, TypeError) as e:
            raise DemoFileError(f"{self.path}: root attribute 'settings' is invalid: {e}") from e
        self.attrs = {k: attr_text(v) for k, v in self.h5.attrs.items()}

    def _read_index(self, names: list[str]) -> None:
        """Read the version 4 index in one go; see `rows` and `index_problems`."""
        strict = self._strict

        def problem(episode: str | None, message: str, severity: str = "error") -> None:
            if strict and severity == "error":
                where = f"{episode}: " if episode else ""
                raise DemoFileError(f"{self.path}: {where}index: {message}")
            self.index_problems.append((episode, message, severity))

        if INDEX not in self._root_keys:
            problem(None, "no index dataset: every episode read from its group", "warning")
            return
        try:
            d = self.h5[INDEX]
            if not isinstance(d, h5py.Dataset) or d.dtype != np.uint8 or d.ndim != 1:
                raise ValueError("not a 1-D uint8 dataset")
            rows, bad = read_index(d)
        except (OSError, RuntimeError, ValueError, TypeError, KeyError) as e:
            why = str(e).splitlines()[0] if str(e) else type(e).__name__
            if "filter returned failure" in why:
                why = "damaged data: its checksum failed"
            problem(None, f"cannot be read ({why}): every episode read from its group instead; "
                    "the next write to the file rebuilds it", "warning")  # fmt: skip
            return
        self.index_readable = True
        unchecked = set()
        for episode, message in bad:
            problem(episode, message)
            unchecked.add(episode)
        present = {k for k in self._root_keys if k.startswith(EPISODE_PREFIX)}
        for row in rows:
            first = self.rows.get(row.episode)
            if first is not None:
                problem(row.episode, f"row {row.line} is a second row of this episode (the "
                        f"first is row {first.line})")  # fmt: skip
                continue
            self.rows[row.episode] = row
            if row.episode not in present:
                problem(row.episode, f"row {row.line} names an episode the file does not have "
                        "(a deleted group?)")  # fmt: skip
        for name in names:
            if name not in self.rows and name not in unchecked:
                problem(name, "no row in the index (a write interrupted between the episode "
                        "and its row?): read from its group; the next write adds the row",
                        "warning")  # fmt: skip

    def _episode_names(self) -> list[str]:
        names = []
        self._root_keys = list(self.h5.keys())
        for name in self._root_keys:
            if name.startswith(EPISODE_PREFIX):
                suffix = name[len(EPISODE_PREFIX) :]
                if not suffix.isdigit():
                    raise DemoFileError(f"{self.path}: unexpected group name {name!r}")
                if str(int(suffix)) != suffix:  # one spelling per id (episode_2, not _02)
                    why = f"{name}: name should be {EPISODE_PREFIX}{int(suffix)}"
                    if self._strict:
                        raise DemoFileError(f"{self.path}: {why}")
                    self.damaged[name] = why
                    continue
                names.append((int(suffix), name))
        return [n for _, n in sorted(names)]

    def _info(self, name: str) -> EpisodeInfo:
        try:
            g = self.h5[name]
        except (KeyError, OSError) as e:
            raise DemoFileError(f"{self.path}: {name} cannot be opened: {e}") from e
        if not isinstance(g, h5py.Group):
            raise DemoFileError(f"{self.path}: {name} is not a group")
        a, unreadable = read_attrs(g)  # every attribute read once, in one pass
        if unreadable:  # validation names each
            key, why = next(iter(unreadable.items()))
            raise DemoFileError(f"{self.path}: {name}: attribute {key} cannot be read: {why}")
        return self._info_from(name, a, "rgb" in g)

    def _info_from(self, name: str, a: dict[str, Any], has_rgb: bool) -> EpisodeInfo:
        """The EpisodeInfo of an episode's attributes (from its group or its index row)."""
        self._attrs[name] = a
        missing = [attr.name for attr in EPISODE_ATTRS if attr.required and attr.name not in a]
        if missing:
            raise DemoFileError(f"{self.path}: {name}: missing attributes {', '.join(missing)}")
        try:
            values = {attr.name: attr.value_in(a) for attr in EPISODE_ATTRS}
        except (ValueError, TypeError, OverflowError) as e:
            raise DemoFileError(f"{self.path}: {name}: invalid attribute: {e}") from e
        return EpisodeInfo(
            index=int(name[len(EPISODE_PREFIX) :]),
            name=name,
            has_rgb=has_rgb,
            **record_fields(EpisodeInfo, values),
        )

    # --- access ----------------------------------------------------------------------------
    def __enter__(self) -> DemoFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.h5.close()
        self._lock.close()

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def checksums(self) -> bool:
        """Whether every chunk of the file's datasets carries a Fletcher-32 checksum."""
        return has_checksums(self.version)

    @property
    def digests(self) -> bool:
        """Whether every dataset and attribute set carries a CRC-32 digest (version 3)."""
        return has_digests(self.version)

    @property
    def indexed(self) -> bool:
        """Whether the file's format version has the episode index (version 4)."""
        return has_index(self.version)

    @property
    def num_transitions(self) -> int:
        return int(self.starts[-1])

    @property
    def next_index(self) -> int:
        """Index the next appended episode gets."""
        return self.episodes[-1].index + 1 if self.episodes else 0

    def episode_attrs(self, name: str) -> dict[str, Any] | None:
        """The attributes of episode `name` as read on open, from its index row in a version 4
        file, else from its group (None if not read)."""
        return self._attrs.get(name)

    def group(self, i: int) -> h5py.Group:
        """The HDF5 group of the i-th episode (position in `episodes`), for lazy reads."""
        return self.h5[self.episodes[i].name]

    def load_bytes(self, i: int, rgb: bool = False) -> int:
        """Bytes that `load(i, rgb)` takes, from the datasets' shapes (nothing is read)."""
        g = self.group(i)
        return sum(int(g[n].size) * g[n].dtype.itemsize for n in episode_datasets(rgb) if n in g)

    def load(self, i: int, rgb: bool = False) -> Episode:
        """Read the i-th episode (position in `episodes`) fully into memory; from version 3
        each dataset read must match its digest, and in version 4 its index row must agree
        with the group's attributes and with the digests of what was read (DemoFileError
        naming the episode and dataset otherwise)."""
        info = self.episodes[i]
        g = self.group(i)
        row = self.rows.get(info.name)
        if row is not None:
            a, unreadable = read_attrs(g)
            if unreadable:
                key, why = next(iter(unreadable.items()))
                raise DemoFileError(f"{self.path}: {info.name}: attribute {key} cannot be read: "
                                    f"{why}")  # fmt: skip
            differ = attr_differences(row.attrs, a)
            if differ:
                raise DemoFileError(f"{self.path}: {info.name}: index: the row differs from the "
                                    f"group ({'; '.join(differ)})")  # fmt: skip
        names = episode_datasets(rgb and "rgb" in g)
        sets = {}
        for name in names:
            try:
                sets[name] = g[name]
            except (KeyError, OSError, RuntimeError) as e:
                raise DemoFileError(f"{self.path}: {info.name}: {name}: cannot be read: {e}") from e
        refusal = read_refusal(sets, info.name)  # before anything is allocated
        if refusal is not None:
            raise DemoFileError(f"{self.path}: {refusal}")
        data = {}
        for name, d in sets.items():
            try:
                data[name] = d[()]
            except (OSError, RuntimeError) as e:
                raise DemoFileError(f"{self.path}: {info.name}: {name}: cannot be read: {e}") from e
            if self.digests:
                computed = data_digest(data[name])
                wrong = mismatch(stored_digest(d.attrs, DATA_DIGEST), computed, "contents")
                if wrong:
                    raise DemoFileError(f"{self.path}: {info.name}: {name}: {wrong}")
                facts = row.datasets.get(name) if row is not None else None
                if row is not None and (facts is None or facts.crc32 != computed):
                    said = ("the row has no such dataset" if facts is None else
                            f"contents differ from the row's digest (crc32 {facts.crc32} in "
                            f"the index, {computed} read)")  # fmt: skip
                    raise DemoFileError(f"{self.path}: {info.name}: {name}: index: {said}")
        values = {a.name: record_value(info, a) for a in EPISODE_ATTRS if a.origin == "episode"}
        return Episode(
            observations=data["observations"],
            rgb=data.get("rgb"),
            **{name: data[name] for name in EPISODE_COLUMNS},
            **record_fields(Episode, values),
        )

    def locate(self, t: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Global transition index -> (episode position, step within episode), vectorized."""
        t = np.asarray(t, dtype=np.int64)
        if np.any((t < 0) | (t >= self.num_transitions)):
            raise IndexError(f"transition index out of range 0..{self.num_transitions - 1}")
        ep = np.searchsorted(self.starts, t, side="right") - 1
        return ep, t - self.starts[ep]
