"""Format version 3: CRC-32 digests of every dataset's rows and of the attributes catch damage
to the chunk index (which Fletcher-32 does not cover), name the episode and dataset, and leave
the file as it was; version 2 files still read and are noted as uncovered."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import h5py
import numpy as np
import pytest
from synthetic import SETTINGS, synthetic_episode, write_synthetic
from test_integrity import errors, inspect, sha256

from datasets.collection import merge
from datasets.digests import data_digest
from datasets.reader import DemoFile, DemoFileError
from datasets.validate import validate
from datasets.writer import DemoWriter
from dqfd.train import load_demos


def index_entry(path: Path, dataset: str, chunk: int) -> int:
    """Byte offset in the file of one chunk's entry in the dataset's chunk B-tree (HDF5's
    version 1 B-tree, h5py's default): key (size, filter mask, row offsets) then address."""
    with h5py.File(path, "r") as f:
        d = f[dataset]
        info = d.id.get_chunk_info(chunk)
        entry = struct.pack(f"<II{d.ndim + 1}QQ", info.size, info.filter_mask,
                            *info.chunk_offset, 0, info.byte_offset)  # fmt: skip
    data = path.read_bytes()
    at = data.find(entry)
    assert at >= 0 and data.find(entry, at + 1) < 0  # found, once
    return at


def edit(path: Path, changes: dict[int, bytes]) -> None:
    data = bytearray(path.read_bytes())
    for at, new in changes.items():
        data[at : at + len(new)] = new
    path.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    eps = [synthetic_episode(100, seed=s, rewards=[1.0] * 100) for s in range(3)]
    return write_synthetic(tmp_path_factory.mktemp("digests") / "demos.h5", eps)


@pytest.fixture
def copy(honest: Path, tmp_path: Path) -> Path:
    path = tmp_path / "demos.h5"
    shutil.copy(honest, path)
    return path


def test_an_honest_file_is_version_4_and_every_dataset_has_its_digest(honest: Path) -> None:
    with DemoFile(honest) as demos:
        assert demos.version == 4 and demos.digests
        g = demos.group(1)
        for key in g:
            assert int(g[key].attrs["crc32"]) == data_digest(g[key][()]), key
    assert validate(honest, frames=True).problems == []
    code, out, err = inspect(str(honest))
    assert code == 0 and err == ""
    assert "Digests: CRC-32 of the attributes and of every dataset's rows compared" in out


def test_one_byte_in_the_chunk_index_that_zeroes_all_actions_is_caught(copy: Path) -> None:
    # The actions are one chunk of 100 rows; its index key says it starts at row 0. One byte
    # more says row 200, past the end: HDF5 then reads rows 0..99 as the fill value 0 (NOOP).
    at = index_entry(copy, "episode_1/actions", 0)
    edit(copy, {at + 8: bytes([200])})
    with h5py.File(copy, "r") as f:
        assert not f["episode_1/actions"][()].any()  # read without complaint, all NOOP
    digest = sha256(copy)
    want = f"Error: {copy}: episode_1: actions: contents differ from their digest"
    for flags in ([], ["--quick"]):
        code, out, err = inspect(str(copy), *flags)
        assert code == 1
        assert [e.split(" (crc32")[0] for e in errors(err)] == [want]
        assert "the file's chunk index or data is damaged" in err
    assert sha256(copy) == digest
    with pytest.raises(ValueError, match="episode_1: actions: contents differ from their digest"):
        load_demos(copy)  # what `dqfd train` loads


def test_swapped_frame_chunks_are_caught_by_full_inspect_and_load(copy: Path) -> None:
    # Swap the addresses (and sizes) of the first two frame chunks: each still passes its own
    # Fletcher-32, but rows 0..31 now read as rows 32..63 did.
    name = "episode_2/observations"
    a, b = index_entry(copy, name, 0), index_entry(copy, name, 1)
    data = copy.read_bytes()
    key = lambda at: data[at : at + 8]  # noqa: E731 - size and filter mask
    addr = lambda at: data[at + 40 : at + 48]  # noqa: E731 - after 4 row/column offsets
    edit(copy, {a: key(b), b: key(a), a + 40: addr(b), b + 40: addr(a)})
    with h5py.File(copy, "r") as f:
        obs = f[name][()]
    with DemoFile(copy) as demos:
        assert validate(demos).ok  # the frames are not read: nothing to see
        with pytest.raises(DemoFileError, match="episode_2: observations: contents differ"):
            demos.load(2)
    digest = sha256(copy)
    code, _, err = inspect(str(copy))
    assert code == 1
    assert [e.split(": ")[2:4] for e in errors(err)] == [["episode_2", "observations"]]
    assert sha256(copy) == digest
    assert not np.array_equal(obs[:32], obs[32:64])  # the frames really moved, not zeroed


def test_edited_attributes_are_caught_where_they_are(copy: Path) -> None:
    with h5py.File(copy, "r+") as f:
        f["episode_0"].attrs["seed"] = 12  # a valid seed, but not the one written
        f.attrs["created_by"] = "someone else"
    code, _, err = inspect(str(copy))
    assert code == 1
    assert [e.split(": ", 2)[2].split(" (")[0] for e in errors(err)] == [
        "attrs_crc32: attributes differ from their digest",
        "episode_0: attrs_crc32: attributes differ from their digest",
        "episode_0: index: row 0 differs from the group",
    ]
    assert "(seed 0 in the index, 12 in the group)" in err
    # --quick reads the index, not the groups' attributes: it sees the root's edit only, and
    # says what it did not read
    code, out, err = inspect(str(copy), "--quick")
    assert code == 1
    assert [e.split(": ", 2)[2].split(" (")[0] for e in errors(err)] == [
        "attrs_crc32: attributes differ from their digest",
    ]
    assert "the groups' attributes, the other columns and the frames not read" in " ".join(
        out.split()
    )


def test_version_2_files_read_append_as_version_2_and_merge_into_version_4(
    tmp_path: Path,
) -> None:
    old = tmp_path / "v2.h5"
    with DemoWriter(old, SETTINGS, version=2) as w:
        w.write(synthetic_episode(40, seed=1))
    with DemoWriter(old, SETTINGS) as w:  # appending keeps the file's version
        assert w.version == 2
        w.write(synthetic_episode(30, seed=2))
    with DemoFile(old) as demos:
        assert demos.version == 2 and not demos.digests and len(demos) == 2
        assert not any("crc32" in demos.group(i)[k].attrs for i in (0, 1)
                       for k in demos.group(i))  # fmt: skip
        demos.load(1)
    assert validate(old, frames=True).problems == []
    code, out, _ = inspect(str(old))
    assert code == 0
    assert "Digests: none (format version 2): damage to the chunk index" in " ".join(out.split())
    new = merge([old], tmp_path / "v4.h5")
    with DemoFile(new.output) as demos:
        assert demos.version == 4 and len(demos) == 2
        assert int(demos.group(1)["actions"].attrs["crc32"]) == data_digest(
            demos.group(1)["actions"][()]
        )
    assert validate(new.output, frames=True).problems == []


def test_digests_chain_over_blocks_and_ignore_byte_order() -> None:
    a = np.arange(1000, dtype=np.int32)
    assert data_digest(a) == data_digest(a[600:], data_digest(a[:600]))
    assert data_digest(a) == data_digest(a.astype(">i4"))
    assert data_digest(a) != data_digest(a[::-1])
    flags = np.array([True, False, True])
    assert data_digest(flags) == data_digest(flags.astype(np.uint8))
