"""Append episodes to a demo file; each episode is durable once `DemoWriter.write` returns.

The file is open only while an episode is being written (open, write the group, flush,
close), so a crash or a kill while playing loses at most the episode being played and leaves
every earlier one readable. A writer holds the file's lock (datasets/locks.py) until
`close()`: a second process cannot write to the same file meanwhile.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from datasets.digests import ATTRS_DIGEST, DATA_DIGEST, attrs_digest, data_digest
from datasets.diskfull import GuardedFile
from datasets.env import EnvSettings
from datasets.format import (
    COLUMN_CHUNK_ROWS,
    COMPRESSION,
    COMPRESSION_LEVEL,
    END_REASONS,
    EPISODE_COLUMNS,
    FORMAT,
    FORMAT_VERSION,
    OBS_CHUNK_ROWS,
    READABLE_VERSIONS,
    RGB_CHUNK_ROWS,
    SEED_RANGE,
    STEP_COLUMNS,
    Episode,
    episode_name,
    has_checksums,
    has_digests,
    has_index,
    now_iso,
    stored_attrs,
)
from datasets.index import (
    DatasetFacts,
    append_rows,
    create_index,
    encode_row,
    group_facts,
    rebuild_index,
)
from datasets.locks import WriterLock
from datasets.provenance import tool_versions


class SettingsMismatchError(ValueError):
    """Appending to a file whose environment settings differ."""


class DemoWriter:
    """Writes episodes of one environment setting to `path`, creating it or appending.

    Appending to a file with other settings raises SettingsMismatchError naming the fields;
    a file of another format raises the reader's DemoFileError. Nothing is written then.
    Episodes appended to a file are written in that file's format version, so a file has one
    layout (a version 1 file stays version 1, without checksums; a version 2 file stays
    version 2, without digests; a version 3 file stays version 3, without the episode index);
    `version` is the version of a new file. In a version 4 file each episode's index row is
    appended after its group has its final name; the first write also adds the rows of
    episodes that lack one (a write killed between the two) and rebuilds an index that cannot
    be read.
    """

    def __init__(
        self, path: str | os.PathLike, settings: EnvSettings, *, version: int = FORMAT_VERSION
    ):
        if version not in READABLE_VERSIONS:
            raise ValueError(f"format version {version} cannot be written")
        self.path = Path(path)
        self.settings = settings
        if not self.path.parent.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lock = WriterLock(self.path)  # FileBusyError while another process writes to it
        try:
            self._open(settings, version)
        except BaseException:
            self.lock.close()
            raise

    def _open(self, settings: EnvSettings, version: int) -> None:
        from datasets.reader import DemoFile  # checks an existing file before we touch it

        self.appending = self.path.exists()
        self._unindexed: list[str] = []  # episode groups without an index row, to add
        self._rebuild_index = False
        if self.appending:
            with DemoFile(self.path) as existing:
                diff = settings.differences(existing.settings)
                if diff:
                    raise SettingsMismatchError(
                        f"{self.path}: settings differ from the file's ({'; '.join(diff)})"
                    )
                self.next_index = existing.next_index
                self.version = existing.version
                if existing.indexed:
                    self._rebuild_index = not existing.index_readable
                    self._unindexed = [e.name for e in existing.episodes
                                       if e.name not in existing.rows]  # fmt: skip
        else:
            try:
                self._create(settings, version)
            except BaseException:  # a full disk: no half-made file that later opens fail on
                self.path.unlink(missing_ok=True)
                raise
            self.next_index = 0
            self.version = version

    def _create(self, settings: EnvSettings, version: int) -> None:
        """A new file holding only the root attributes."""
        with guarded_h5(self.path, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = version
            f.attrs["settings"] = settings_json(settings, version)
            f.attrs["created"] = now_iso()
            for key, value in tool_versions(settings).items():
                f.attrs[key] = value
            if has_digests(version):
                f.attrs[ATTRS_DIGEST] = attrs_digest(f.attrs)
            if has_index(version):
                create_index(f)

    def write(self, episode: Episode) -> int:
        """Write one finished episode as a new group; returns its index."""
        check_episode(episode, self.settings)
        index = self.next_index
        with self.lock.writing(), guarded_h5(self.path, "r+") as f:
            tmp = f"_writing_{index}"
            n = 0
            while tmp in f.keys():  # left by an interrupted write; readers ignore it
                try:
                    del f[tmp]
                except (KeyError, OSError, RuntimeError):  # dangling after a kill: keep it
                    n += 1
                    tmp = f"_writing_{index}.{n}"
            g = f.create_group(tmp)
            written: dict[str, dict] = {}  # what the index row holds, filled by _write_group
            _write_group(g, episode, self.settings, self.version, written)
            # Two flushes: the group's space is recorded while it still has a name readers
            # ignore, so a kill in the first flush cannot leave `episode_<i>` pointing past
            # the end of the file (seen in 4 of 600 random kills with a single flush).
            f.flush()
            name = episode_name(index)
            f.move(tmp, name)  # the episode appears whole or not at all
            f.flush()
            if has_index(self.version):  # after the episode is durable: a kill now costs its
                self._index(f, encode_row(name, written["attrs"], written["datasets"]))  # row
                f.flush()
        self.next_index = index + 1
        return index

    def _index(self, f: h5py.File, row: bytes) -> None:
        """Append an episode's index row, with the rows of earlier episodes that lack one (or
        the whole index anew when it could not be read)."""
        if self._rebuild_index:
            rebuild_index(f)  # the new episode's row included
        else:
            lines = [encode_row(name, *group_facts(f[name])) for name in self._unindexed]
            append_rows(f, [*lines, row])
        self._rebuild_index, self._unindexed = False, []

    def close(self) -> None:
        """Let other processes write to the file (the lock is also dropped when the process
        ends)."""
        self.lock.close()

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def guarded_h5(path: Path, mode: str) -> Iterator[h5py.File]:
    """`h5py.File(path, mode)` ("w" creates, "r+" appends) written through a GuardedFile: a
    full disk raises DiskFullError (`No space left on device: PATH`) once HDF5 has closed
    the file, which holds what it held when the first write failed (datasets/diskfull.py)."""
    raw = GuardedFile(path, "w+b" if mode == "w" else "r+b")
    try:
        with h5py.File(raw, mode) as f:
            try:
                yield f
            except BaseException:
                if raw.error is None:
                    raise
        raw.raise_error()  # after the close, so that HDF5 is never left half-closed
    finally:
        raw.close()


def check_episode(ep: Episode, settings: EnvSettings) -> None:
    """Raise ValueError if an episode is not writable as it stands."""
    n = ep.length
    if n < 1:
        raise ValueError("an episode needs at least one step")
    lo, hi = SEED_RANGE
    if not isinstance(ep.seed, (int, np.integer)) or not lo <= int(ep.seed) <= hi:
        raise ValueError(f"seed {ep.seed!r} is not an integer in {lo}..{hi}")
    if len(ep.observations) != n + 1:
        raise ValueError(f"observations have {len(ep.observations)} rows, expected {n + 1}")
    for name in EPISODE_COLUMNS:
        if len(getattr(ep, name)) != n:
            raise ValueError(f"{name} has {len(getattr(ep, name))} rows, expected {n}")
    if not np.all(np.isfinite(ep.rewards)):
        raise ValueError("rewards contain NaN or infinity")
    obs = np.asarray(ep.observations)
    if obs.dtype.kind == "f" and not np.all(np.isfinite(obs)):
        t = int(np.flatnonzero(~np.isfinite(obs).all(axis=tuple(range(1, obs.ndim))))[0])
        raise ValueError(f"observations contain NaN or infinity (first in row {t})")
    if ep.end_reason not in END_REASONS:
        raise ValueError(f"end_reason {ep.end_reason!r} is not one of {END_REASONS}")
    if settings.kind == "atari":
        shape = (settings.frame_size, settings.frame_size)
        if ep.observations.shape[1:] != shape:
            raise ValueError(f"observations are {ep.observations.shape[1:]}, expected {shape}")
    if ep.rgb is not None and len(ep.rgb) != n + 1:
        raise ValueError(f"rgb has {len(ep.rgb)} rows, expected {n + 1}")


def settings_json(settings: EnvSettings, version: int) -> str:
    """The settings as a file of `version` stores them (version 1 names env_version
    `ale_version`)."""
    if version >= 2:
        return settings.to_json()
    data = json.loads(settings.to_json())
    data["ale_version"] = data.pop("env_version")
    return json.dumps(data, sort_keys=True)


def _write_group(
    g: h5py.Group, ep: Episode, settings: EnvSettings, version: int, written: dict | None = None
) -> None:
    """The datasets and attributes of one episode; `written` gets the attributes and the
    datasets' facts as written (what its index row holds). From format version 2 every dataset is
    chunked with the Fletcher-32 checksum filter (in version 1 the small columns are
    contiguous and nothing has a checksum); from version 3 each dataset and the group's
    attributes carry a CRC-32 digest."""
    checksums = has_checksums(version)
    digests = has_digests(version)
    facts: dict[str, DatasetFacts] = {}

    def put(name: str, data: np.ndarray, rows: int, compress: bool) -> None:
        chunked = compress or checksums
        d = g.create_dataset(
            name,
            data=data,
            chunks=(min(rows, len(data)), *data.shape[1:]) if chunked else None,
            compression=COMPRESSION if compress else None,
            compression_opts=COMPRESSION_LEVEL if compress else None,
            fletcher32=checksums,
        )
        crc = data_digest(data) if digests else None
        if digests:
            d.attrs[DATA_DIGEST] = crc
        facts[name] = DatasetFacts(data.shape, d.dtype, checksums, crc)

    obs_dtype = np.uint8 if settings.kind == "atari" else np.float32
    obs = np.ascontiguousarray(ep.observations, dtype=obs_dtype)
    put("observations", obs, OBS_CHUNK_ROWS, True)
    if ep.rgb is not None:
        put("rgb", np.ascontiguousarray(ep.rgb, dtype=np.uint8), RGB_CHUNK_ROWS, True)
    for column in STEP_COLUMNS:
        put(column.name, column.of(ep), COLUMN_CHUNK_ROWS, False)
    attrs: dict[str, object] = stored_attrs(ep, settings_json(settings, version))
    if digests:  # of the values as written, which is what h5py reads back made plain
        attrs[ATTRS_DIGEST] = attrs_digest(attrs)
    for key, value in attrs.items():
        g.attrs[key] = value
    if written is not None:
        written.update(attrs=attrs, datasets=facts)
