"""The episode schema (datasets/format.py's EPISODE_ATTRS and STEP_COLUMNS) is the one list of
what an episode holds: docs/format.md's tables say what it says, the records declare nothing
else, one rule says what a valid `meta` is, and a field added to the table alone goes through
write, read, validate, `inspect --json` and Minari export and import."""

from __future__ import annotations

import dataclasses
import json
import re
import sys

import h5py
import pytest
from click.testing import CliRunner
from conftest import REPO
from synthetic import SETTINGS, synthetic_episode

from datasets import format as fmt
from datasets.digests import ATTRS_DIGEST, attrs_digest
from datasets.format import (
    EPISODE_ATTRS,
    STEP_COLUMNS,
    Episode,
    EpisodeAttr,
    EpisodeInfo,
    parse_meta,
    record_value,
    string_rule,
)
from datasets.index import rebuild_index
from datasets.reader import DemoFile
from datasets.validate import validate
from datasets.writer import DemoWriter

DOC = REPO / "docs" / "format.md"


def doc_table(section: str) -> dict[str, list[str]]:
    """The first table of a `## ` section of docs/format.md: {first cell without its backticks
    (and a trailing "(optional)"): the other cells}."""
    body = DOC.read_text().split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    lines = body.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    rows = lines[start + 2 : end]  # after the header and its rule
    cells = [[c.strip() for c in row.strip().strip("|").split(" | ")] for row in rows]
    first = [re.fullmatch(r"`([^`]+)`( \(optional\))?", c[0]) for c in cells]
    assert all(first), [c[0] for c, m in zip(cells, first, strict=True) if not m]
    return {m.group(1): c[1:] for m, c in zip(first, cells, strict=True)}


def test_the_doc_s_attribute_table_is_the_schema():
    table = doc_table("Episode attributes")
    del table[ATTRS_DIGEST]  # the digest of the others, datasets/digests.py's
    assert {a.name: [a.type, a.doc] for a in EPISODE_ATTRS} == table


def test_the_doc_s_column_table_is_the_schema():
    table = doc_table("Datasets of an episode (N steps)")
    del table["observations"], table["rgb"]  # the frames, not per-step columns
    assert {c.name: [c.dtype.name, "(N,)", "(min(2^20, N),)", "none", c.doc]
            for c in STEP_COLUMNS} == table  # fmt: skip


def test_the_records_declare_only_attributes_of_the_schema():
    names = {a.name for a in EPISODE_ATTRS}
    columns = {c.name for c in STEP_COLUMNS}
    episode = {f.name for f in dataclasses.fields(Episode)} - {"observations", "rgb", "extra"}
    assert episode - columns == {a.name for a in EPISODE_ATTRS if a.origin == "episode"}
    assert columns - episode == {"log_rewards"}  # the writer derives it
    assert {"length", "score"} == {a.name for a in EPISODE_ATTRS if a.origin == "columns"}
    info = {f.name for f in dataclasses.fields(EpisodeInfo)} - {"index", "name", "has_rgb", "extra"}
    assert info == names


@pytest.mark.parametrize("text", ["{}", '{"a": [1]}'])
def test_meta_is_a_json_object(text):
    assert parse_meta(text) == json.loads(text)


@pytest.mark.parametrize("text", ["[1]", "{oops", "3", ""])
def test_anything_else_is_not_a_meta(text):
    with pytest.raises(ValueError):
        parse_meta(text)


def set_attr(path, key: str, value: object) -> None:
    """Change an attribute of episode_0 as if the writer had written it: its digest and the
    index row follow."""
    with h5py.File(path, "r+") as f:
        g = f["episode_0"]
        g.attrs[key] = value
        g.attrs[ATTRS_DIGEST] = attrs_digest({k: v for k, v in g.attrs.items()
                                              if k != ATTRS_DIGEST})  # fmt: skip
        rebuild_index(f)


@pytest.mark.parametrize("meta", ["{oops", "[1]"])
def test_one_rule_for_meta_in_every_pass(tmp_path, meta):
    """Was: `inspect --quick` passed a meta that starts with `{` ("{oops"), full validation did
    not, and the reader took "[1]"."""
    path = tmp_path / "demos.h5"
    with DemoWriter(path, SETTINGS) as w:
        w.write(synthetic_episode(5))
    set_attr(path, "meta", meta)
    for quick in (False, True):
        report = validate(path, quick=quick)
        assert [(p.episode, p.field, p.message) for p in report.problems] == [
            ("episode_0", "meta", "not a JSON object")
        ], quick
    with DemoFile(path, strict=False) as demos:
        assert "invalid attribute" in demos.damaged["episode_0"]


PLAYER = EpisodeAttr("player", "str", False, string_rule(lambda v: None), "",
                     "who played it")  # fmt: skip


@pytest.fixture
def player_field(monkeypatch):
    """EPISODE_ATTRS with one more field, `player`, in every module that loops over it."""
    original = fmt.EPISODE_ATTRS  # (this module's name for it is patched too, in the loop)
    extended = (*original, PLAYER)
    for module in list(sys.modules.values()):
        if getattr(module, "EPISODE_ATTRS", None) is original:
            monkeypatch.setattr(module, "EPISODE_ATTRS", extended)
    assert fmt.EPISODE_ATTRS is extended
    return PLAYER


def player_episode(seed: int, player: str | None) -> Episode:
    ep = synthetic_episode(8, seed=seed)
    return ep if player is None else dataclasses.replace(ep, extra={"player": player})


def test_a_field_added_to_the_table_alone_round_trips(player_field, tmp_path):
    path = tmp_path / "demos.h5"
    with DemoWriter(path, SETTINGS) as w:
        w.write(player_episode(0, "ann"))
        w.write(player_episode(1, "bo"))
    with h5py.File(path, "r") as f:
        assert f["episode_0"].attrs["player"] == "ann"
    with DemoFile(path) as demos:  # from the index rows
        assert [record_value(e, player_field) for e in demos.episodes] == ["ann", "bo"]
        assert demos.load(1).extra == {"player": "bo"}
        assert demos.rows["episode_0"].attrs["player"] == "ann"
    for quick in (False, True):
        assert validate(path, quick=quick).problems == []

    from cli import main

    result = CliRunner().invoke(main, ["inspect", str(path), "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)["episodes"]
    assert [r["player"] for r in rows] == ["ann", "bo"]

    pytest.importorskip("minari")
    from datasets.importers.minari_io import export_minari, import_minari

    root = tmp_path / "minari"
    export_minari(path, "dqfd/player-v0", root=root)
    back = tmp_path / "back.h5"
    assert import_minari("dqfd/player-v0", back, root=root) == [0, 1]
    with DemoFile(back) as demos:
        assert [record_value(e, player_field) for e in demos.episodes] == ["ann", "bo"]


def test_a_field_added_to_the_table_is_checked_and_defaults_when_missing(player_field, tmp_path):
    path = tmp_path / "demos.h5"
    with DemoWriter(path, SETTINGS) as w:
        w.write(player_episode(0, None))  # the table's default, ""
        w.write(player_episode(1, "bo"))
    set_attr(path, "player", 5)
    with h5py.File(path, "r+") as f:  # episode_1 as a file from before the field
        g = f["episode_1"]
        del g.attrs["player"]
        g.attrs[ATTRS_DIGEST] = attrs_digest({k: v for k, v in g.attrs.items()
                                              if k != ATTRS_DIGEST})  # fmt: skip
        rebuild_index(f)
    for quick in (False, True):
        problems = [(p.episode, p.field, p.message, p.severity)
                    for p in validate(path, quick=quick).problems]  # fmt: skip
        assert problems == [
            ("episode_0", "player", "5 is not a string", "error"),
            ("episode_1", "player", "attribute missing", "warning"),
        ], quick
    with DemoFile(path) as demos:
        assert record_value(demos.episodes[1], player_field) == ""
