"""Text read from a demo file reaches the terminal with its control characters escaped and
its rich markup inert: a crafted `source` cannot retitle, clear or restyle the screen."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
from click.testing import CliRunner
from synthetic import SETTINGS, synthetic_episode
from test_integrity import inspect, reseal

from cli import main
from datasets.text import escape_controls
from datasets.writer import DemoWriter

HOSTILE = "\x1b]0;pwned\x07\x1b[2J\x9b31m\u202e[bold red]x[/bold red]"


def test_inspect_escapes_every_string_from_the_file(tmp_path: Path) -> None:
    path = tmp_path / "hostile.h5"
    ep = synthetic_episode(5)
    ep.source = "policy:" + HOSTILE  # a valid source, as far as its prefix goes
    with DemoWriter(path, SETTINGS) as w:
        w.write(ep)
    with h5py.File(path, "r+") as f:
        f.attrs["ale_version"] = "0.1" + HOSTILE  # shown in the version warning
        f.create_group("x" + HOSTILE)  # named in a warning of its own
    reseal(path)  # a crafted file carries digests that match
    result = CliRunner().invoke(main, ["inspect", str(path)], env={"COLUMNS": "400"})
    code, out, err = result.exit_code, result.stdout, result.stderr
    assert code == 0, err
    for text in (out, err):
        assert not any(c in text for c in "\x1b\x07\x9b\u202e"), repr(text)
    assert "policy:\\x1b]0;pwned\\x07\\x1b[2J\\x9b31m\\u202e[bold red]x[/bold red]" in out
    assert "written with ale-py 0.1\\x1b]0;pwned" in err
    assert "x\\x1b]0;pwned\\x07\\x1b[2J" in err
    code, out, _ = inspect(str(path), "--json")  # JSON escapes them itself, and keeps the text
    assert code == 0 and "\x1b" not in out
    assert json.loads(out)["episodes"][0]["source"] == "policy:" + HOSTILE


def test_escape_controls_keeps_printable_text() -> None:
    assert escape_controls("Montezuma é ü 日本 [x] \\") == "Montezuma é ü 日本 [x] \\"
    assert escape_controls("a\nb\tc\x00\x7f") == "a\\nb\\tc\\x00\\x7f"
