"""The episode index of a version 4 file: one row per episode in one root dataset, so that a
reader learns every episode's attributes, dataset shapes and digests in one read instead of
opening every group (docs/format.md, "The episode index").

The dataset `index` is 1-D uint8, resizable, chunked with Fletcher-32: UTF-8 text, one line
per episode: a JSON object `{"attrs": {...}, "datasets": {KEY: [shape, dtype, fletcher32,
crc32]}, "episode": NAME}` (sorted keys, no spaces), a space, and the CRC-32 of that JSON
text's bytes as 8 hex digits. `attrs` are the group's attributes as `canonical_attrs` makes
them plain (its `attrs_crc32` included). The writer appends the row after the group has its
final name, so rows name a subset of the episodes.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from datasets.digests import DATA_DIGEST, plain_value

INDEX = "index"  # the root dataset
INDEX_CHUNK_BYTES = 1 << 12  # 4 KiB: an append rewrites the last chunk, ~4 rows


@dataclass(frozen=True)
class DatasetFacts:
    """What the index says of one dataset of an episode."""

    shape: tuple[int, ...]
    dtype: np.dtype
    fletcher32: bool
    crc32: int | None

    @property
    def ndim(self) -> int:
        return len(self.shape)


@dataclass(frozen=True)
class IndexRow:
    """One parsed row: the episode's group name, attributes and datasets."""

    line: int  # 0-based position in the index
    episode: str
    attrs: dict[str, Any]
    datasets: dict[str, DatasetFacts]


def _row_text(members: Mapping[str, Any]) -> str:
    return json.dumps(members, sort_keys=True, separators=(",", ":"), default=repr)


def encode_row(
    episode: str, attrs: Mapping[str, Any], datasets: Mapping[str, DatasetFacts]
) -> bytes:
    """One index line (with its newline) for an episode group's attributes and datasets."""
    members = {
        "episode": episode,
        "attrs": {str(k): plain_value(v) for k, v in attrs.items()},
        "datasets": {
            k: [list(f.shape), f.dtype.str, bool(f.fletcher32), f.crc32]
            for k, f in sorted(datasets.items())
        },
    }
    text = _row_text(members).encode()
    return text + b" %08x\n" % (zlib.crc32(text) & 0xFFFFFFFF)


def group_facts(g: h5py.Group) -> tuple[dict[str, Any], dict[str, DatasetFacts]]:
    """A group's attributes and the facts of its datasets, as the index would hold them."""
    facts = {}
    for key, d in g.items():
        if isinstance(d, h5py.Dataset):
            crc = d.attrs.get(DATA_DIGEST)
            facts[key] = DatasetFacts(tuple(int(n) for n in d.shape), d.dtype, bool(d.fletcher32),
                                      None if crc is None else int(crc))  # fmt: skip
    return dict(g.attrs.items()), facts


def create_index(f: h5py.File) -> h5py.Dataset:
    """An empty index in a new (or rebuilt) version 4 file."""
    return f.create_dataset(INDEX, shape=(0,), maxshape=(None,), dtype=np.uint8,
                            chunks=(INDEX_CHUNK_BYTES,), fletcher32=True)  # fmt: skip


def append_rows(f: h5py.File, lines: list[bytes]) -> None:
    """Append index lines (encode_row) at the end of the file's index, creating it if absent."""
    d = f[INDEX] if INDEX in f else create_index(f)
    data = np.frombuffer(b"".join(lines), np.uint8)
    start = d.shape[0]
    d.resize((start + len(data),))
    d[start:] = data


def rebuild_index(f: h5py.File) -> int:
    """Write the index anew from every `episode_<i>` group (a damaged or missing index, or a
    file edited on purpose); returns the number of rows."""
    from datasets.format import EPISODE_PREFIX

    if INDEX in f:
        del f[INDEX]
    create_index(f)
    names = sorted((k for k in f if k.startswith(EPISODE_PREFIX) and k[8:].isdigit()),
                   key=lambda k: int(k[len(EPISODE_PREFIX):]))  # fmt: skip
    lines = [encode_row(name, *group_facts(f[name])) for name in names]
    if lines:
        append_rows(f, lines)
    return len(lines)


def read_index(d: h5py.Dataset) -> tuple[list[IndexRow], list[tuple[str | None, str]]]:
    """Every row of the index in one read, and (episode or None, what is wrong) for each line
    that does not parse or does not match its digest (those rows are left out)."""
    raw = np.empty(d.shape, np.uint8)
    if raw.size:
        d.id.read(h5py.h5s.ALL, h5py.h5s.ALL, raw)  # raises OSError on a failed checksum
    rows: list[IndexRow] = []
    problems: list[tuple[str | None, str]] = []
    text = raw.tobytes()
    tail = len(text) - 1 - text.rfind(b"\n")
    if tail:
        problems.append((None, f"{tail} bytes after the last row"))
    dtypes: dict[str, np.dtype] = {}
    for k, line in enumerate(text.split(b"\n")[:-1] if text else []):
        body, stored = line[:-9], line[-8:]
        try:
            row = json.loads(body)
            name = row["episode"]
        except (ValueError, KeyError, TypeError):
            row, name = None, None
        where = name if isinstance(name, str) else None
        digest = b"%08x" % (zlib.crc32(body) & 0xFFFFFFFF)
        if line[-9:-8] != b" " or stored != digest:
            found = f"crc32 {stored.decode('ascii', 'replace')} written, {digest.decode()} read"
            problems.append((where, f"row {k} differs from its digest ({found}): the index is "
                                    "damaged"))  # fmt: skip
            continue
        if not isinstance(row, dict):
            problems.append((None, f"row {k} cannot be parsed"))
            continue
        try:
            facts = {}
            for key, (shape, dtype, fletcher32, crc) in row["datasets"].items():
                if dtype not in dtypes:
                    dtypes[dtype] = np.dtype(dtype)
                dt = dtypes[dtype]
                facts[key] = DatasetFacts(tuple(shape), dt, fletcher32, crc)
            attrs = row["attrs"]
            if not isinstance(attrs, dict) or not isinstance(name, str):
                raise TypeError
        except (ValueError, KeyError, TypeError):
            problems.append((where, f"row {k} is not an index row"))
            continue
        rows.append(IndexRow(k, name, attrs, facts))
    return rows, problems


def _one_side(key: str, row: Mapping[str, Any], group: Mapping[str, Any], noun: str) -> str | None:
    """Where `key` is only on one side, which; None when both have it."""
    if key not in group:
        return f"{noun}{key} in the index, not in the group"
    if key not in row:
        return f"{noun}{key} in the group, not in the index"
    return None


def attr_differences(row_attrs: Mapping[str, Any], attrs: Mapping[str, Any]) -> list[str]:
    """How a row's attributes differ from a group's (each attribute by name); empty when they
    agree."""
    plain = {str(k): plain_value(v) for k, v in attrs.items()}
    if plain == row_attrs:
        return []
    out = []
    for key in sorted(set(plain) | set(row_attrs)):
        if (one_side := _one_side(key, row_attrs, plain, "")) is not None:
            out.append(one_side)
        elif json.dumps(plain[key], default=repr) != json.dumps(row_attrs[key], default=repr):
            out.append(f"{key} {_short(row_attrs[key])} in the index, {_short(plain[key])} in "
                       "the group")  # fmt: skip
    return out


def dataset_differences(
    row_facts: Mapping[str, DatasetFacts], facts: Mapping[str, DatasetFacts]
) -> list[str]:
    """How a row's datasets differ from a group's; empty when they agree."""
    out = []
    for key in sorted(set(facts) | set(row_facts)):
        if (one_side := _one_side(key, row_facts, facts, "dataset ")) is not None:
            out.append(one_side)
        elif facts[key] != row_facts[key]:
            a, b = row_facts[key], facts[key]
            what = [n for n in ("shape", "dtype", "fletcher32", "crc32")
                    if getattr(a, n) != getattr(b, n)]  # fmt: skip
            out.append(f"dataset {key}: {' and '.join(what)} differ{'s' * (len(what) == 1)}")
    return out


def _short(value: Any) -> str:
    text = json.dumps(value, default=repr)
    return text if len(text) <= 40 else text[:37] + "..."
