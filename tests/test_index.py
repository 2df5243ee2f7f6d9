"""Format version 4: the episode index (datasets/index.py). Its rows say what the groups hold,
damage to a row or a row without its group is named, an episode without a row (a kill between
the group and its row) reads with a warning and the next write adds the row, version 3 files
keep their layout, and inspect shows the rate a recording achieved."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from synthetic import SETTINGS, assert_same_episode, synthetic_episode, write_synthetic
from test_integrity import damage, errors, flip_bit, inspect, sha256

from datasets.index import INDEX, group_facts, read_index
from datasets.reader import DemoFile, DemoFileError
from datasets.validate import validate
from datasets.writer import DemoWriter


def index_text(path: Path) -> bytes:
    with h5py.File(path, "r") as f:
        return f[INDEX][()].tobytes()


def set_index(path: Path, text: bytes) -> None:
    """Write the index bytes anew (as a tool that rewrites it would: Fletcher-32 is fine)."""
    with h5py.File(path, "a") as f:
        d = f[INDEX]
        d.resize((len(text),))
        d[:] = np.frombuffer(text, np.uint8)


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    eps = [synthetic_episode(20 + s, seed=s, rewards=[1.0] * (20 + s)) for s in range(3)]
    return write_synthetic(tmp_path_factory.mktemp("index") / "demos.h5", eps)


@pytest.fixture
def copy(honest: Path, tmp_path: Path) -> Path:
    path = tmp_path / "demos.h5"
    shutil.copy(honest, path)
    return path


def test_a_version_4_file_round_trips_and_its_rows_are_what_the_groups_hold(honest: Path) -> None:
    with DemoFile(honest) as demos:
        assert demos.version == 4 and demos.indexed and demos.index_problems == []
        for i in range(3):
            written = synthetic_episode(20 + i, seed=i, rewards=[1.0] * (20 + i))
            assert_same_episode(demos.load(i), written)
    with h5py.File(honest, "r") as f:
        rows, problems = read_index(f[INDEX])
        assert problems == [] and [r.episode for r in rows] == [f"episode_{i}" for i in range(3)]
        for row in rows:
            attrs, facts = group_facts(f[row.episode])
            assert row.attrs == {k: getattr(v, "item", lambda v=v: v)() for k, v in attrs.items()}
            assert row.datasets == facts
    for quick in (True, False):
        assert validate(honest, quick=quick).problems == []
    assert validate(honest, frames=True).problems == []
    code, out, err = inspect(str(honest), "--quick")
    assert code == 0 and err == ""
    assert "Digests (--quick, from the episode index)" in out


def test_a_changed_byte_in_a_row_is_named(copy: Path) -> None:
    text = index_text(copy)
    lines = text.split(b"\n")
    lines[1] = lines[1].replace(b'"seed":1', b'"seed":7')  # a valid seed, not the one written
    set_index(copy, b"\n".join(lines))
    before = sha256(copy)
    for flags in (["--quick"], []):
        code, _, err = inspect(str(copy), *flags)
        assert code == 1
        assert [e.split(" (")[0] for e in errors(err)] == [
            f"Error: {copy}: episode_1: index: row 1 differs from its digest"
        ]
    assert sha256(copy) == before
    with pytest.raises(DemoFileError, match="episode_1: index: row 1 differs from its digest"):
        DemoFile(copy)  # what train and the writer open


def test_a_row_whose_group_was_deleted_and_a_second_row_are_errors(copy: Path) -> None:
    text = index_text(copy)
    with h5py.File(copy, "a") as f:
        del f["episode_2"]
    set_index(copy, text + text.split(b"\n")[0] + b"\n")  # and episode_0's row twice
    code, _, err = inspect(str(copy), "--quick")
    assert code == 1
    assert errors(err) == [
        f"Error: {copy}: episode_2: index: row 2 names an episode the file does not have (a "
        "deleted group?)",
        f"Error: {copy}: episode_0: index: row 3 is a second row of this episode (the first is "
        "row 0)",
    ]


def test_an_episode_without_a_row_reads_with_a_warning_and_the_next_write_adds_it(
    copy: Path,
) -> None:
    text = index_text(copy)
    set_index(copy, text[: text.rindex(b"\n", 0, len(text) - 1) + 1])  # a kill before the row
    with DemoFile(copy) as demos:
        assert len(demos) == 3 and "episode_2" not in demos.rows
    for quick in (True, False):
        report = validate(copy, quick=quick)
        assert report.ok and [(p.episode, p.field) for p in report.warnings] == [
            ("episode_2", "index")
        ]
        assert "no row in the index" in report.warnings[0].message
    code, _, err = inspect(str(copy), "--quick")
    assert code == 0 and err.startswith(f"Warning: {copy}: episode_2: index: warning: no row")
    with DemoWriter(copy, SETTINGS) as w:
        w.write(synthetic_episode(5, seed=3))
    with DemoFile(copy) as demos:
        assert sorted(demos.rows) == [f"episode_{i}" for i in range(4)]
    assert validate(copy, frames=True).problems == []


def test_an_index_that_cannot_be_read_is_a_warning_and_the_next_write_rebuilds_it(
    copy: Path,
) -> None:
    damage(copy, INDEX, 0, flip_bit)  # Fletcher-32 fails: the index cannot be read at all
    report = validate(copy, quick=True)
    assert report.ok and [p.field for p in report.warnings] == ["index"]
    assert "cannot be read (damaged data: its checksum failed)" in report.warnings[0].message
    with DemoWriter(copy, SETTINGS) as w:
        w.write(synthetic_episode(5, seed=3))
    with DemoFile(copy) as demos:
        assert demos.index_problems == [] and len(demos.rows) == 4
    assert validate(copy, frames=True).problems == []


def test_quick_compares_the_actions_it_reads_with_the_rows_digest(copy: Path) -> None:
    with h5py.File(copy, "a") as f:
        a = f["episode_1/actions"]
        a[0] = (int(a[0]) + 1) % 18  # still a valid action, its digest not rewritten
    code, out, err = inspect(str(copy), "--quick")
    assert code == 1
    assert [e.split(" (")[0] for e in errors(err)] == [
        f"Error: {copy}: episode_1: actions: contents differ from their digest"
    ]
    assert "actions and rewards read and compared" in " ".join(out.split())
    damage(copy, "episode_2/rewards", 0, flip_bit)  # Fletcher-32 on the read too
    code, _, err = inspect(str(copy), "--quick")
    assert f"Error: {copy}: episode_2: rewards: cannot be read (damaged data" in err


def test_full_inspect_and_load_compare_each_row_with_its_group(copy: Path) -> None:
    from datasets.digests import ATTRS_DIGEST, attrs_digest

    with h5py.File(copy, "a") as f:  # a consistent group, but not what the index says
        g = f["episode_0"]
        before = dict(g.attrs)
        g.attrs["seed"] = 12
        g.attrs[ATTRS_DIGEST] = attrs_digest(g.attrs)
        after = dict(g.attrs)
    code, _, err = inspect(str(copy))
    assert code == 1
    assert errors(err) == [
        f"Error: {copy}: episode_0: index: row 0 differs from the group (attrs_crc32 "
        f"{attrs_digest(before)} in the index, {attrs_digest(after)} in the group; seed 0 in the "
        "index, 12 in the group)"
    ]
    with DemoFile(copy) as demos:
        with pytest.raises(DemoFileError, match="episode_0: index: the row differs from the "
                           "group"):  # fmt: skip
            demos.load(0)
        demos.load(1)


def test_version_3_files_read_inspect_with_a_note_and_append_as_version_3(tmp_path: Path) -> None:
    old = tmp_path / "v3.h5"
    with DemoWriter(old, SETTINGS, version=3) as w:
        w.write(synthetic_episode(10, seed=1))
    with DemoWriter(old, SETTINGS) as w:
        assert w.version == 3
        w.write(synthetic_episode(12, seed=2))
    with h5py.File(old, "r") as f:
        assert INDEX not in f and int(f.attrs["format_version"]) == 3
    with DemoFile(old) as demos:
        assert demos.version == 3 and not demos.indexed and len(demos) == 2
    for flags in (["--quick"], []):
        code, out, err = inspect(str(old), *flags)
        assert code == 0 and err == ""
        assert "dqfd-demos v3" in out and "Digests: CRC-32 of the attributes" in out


def recorded(path: Path, rates: list[dict]) -> Path:
    eps = []
    for k, meta in enumerate(rates):
        ep = synthetic_episode(10, seed=k, source="human-keyboard")
        ep.meta = meta
        eps.append(ep)
    return write_synthetic(path, eps)


def test_inspect_shows_the_rate_each_recording_achieved(tmp_path: Path) -> None:
    path = recorded(tmp_path / "rec.h5", [
        {"steps_per_second": 15, "achieved_steps_per_second": 14.9, "frames_not_drawn": 0},
        {"steps_per_second": 15, "achieved_steps_per_second": 12.0, "frames_not_drawn": 40},
        {"steps_per_second": 15},  # recorded before the achieved rate was kept
    ])  # fmt: skip
    code, out, _ = inspect(str(path), "--quick")
    assert code == 0
    table = {line.split()[0]: line for line in out.splitlines() if "human-keyboard" in line}
    assert table["0"].endswith("14.9/15 steps/s")
    assert table["1"].endswith("12/15 steps/s slow")
    assert table["2"].endswith("yes")
    code, out, _ = inspect(str(path), "--json")
    rows = json.loads(out)["episodes"]
    assert [(r.get("achieved_steps_per_second"), r.get("slow")) for r in rows] == [
        (14.9, False), (12.0, True), (None, None)
    ]  # fmt: skip
    assert rows[0]["steps_per_second"] == 15 and "steps_per_second" not in rows[2]
    plain = write_synthetic(tmp_path / "plain.h5", [synthetic_episode(5)])
    code, out, _ = inspect(str(plain))
    assert code == 0 and "steps/s" not in out and "rate" not in out.split("\n")[2]
