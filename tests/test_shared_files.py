"""A shared run never runs its author's code: a model.pt or checkpoint.pt whose pickle names a
Python callable (the `__reduce__` trick) is refused by every command that reads one, in one
line, before the callable is built; and no module of the project reads a file in a way that
could run code from it."""

from __future__ import annotations

import ast
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from click.testing import CliRunner
from conftest import REPO, tiny_cartpole_run

from cli import main

MARKER_ENV = "DQFD_TEST_PWNED"


class Payload:
    """Unpickled, it would create the marker file: `open(marker, "w")`."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (self.marker, "w"))


class ShellPayload(Payload):
    """Unpickled, it would run a shell command: `os.system("touch marker")`."""

    def __reduce__(self) -> tuple[Any, ...]:
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def honest_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_cartpole_run(tmp_path_factory.mktemp("shared"), steps=10)


def hostile_copy(honest: Path, tmp: Path, name: str, payload: type[Payload]) -> tuple[Path, Path]:
    """A copy of the run whose `name` is the real payload plus one hostile object (a valid
    torch archive: every CRC checks out); the marker file it would create."""
    run = tmp / "run"
    shutil.copytree(honest, run)
    marker = tmp / "pwned"
    data = torch.load(run / name, weights_only=True)
    data["note"] = payload(marker)  # rides along with the real keys
    torch.save(data, run / name)
    return run, marker


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.is_file()}  # fmt: skip


def one_line(output: str) -> str:
    assert "Traceback" not in output, output
    lines = output.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


COMMANDS = {  # what reads model.pt or checkpoint.pt, and how a user types it
    "eval": lambda run: ["eval", str(run), "--episodes", "1"],
    "eval model.pt": lambda run: ["eval", str(run / "model.pt"), "--episodes", "1"],
    "watch": lambda run: ["watch", str(run), "--episodes", "1", "--speed", "100"],
    "record --policy": lambda run: ["record", "--game", "CartPole-v1", "--policy",
                                    str(run / "model.pt"), "--headless", "--episodes", "1",
                                    "--out", str(run.parent / "rec.h5")],  # fmt: skip
    "train --resume": lambda run: ["train", "--no-verdict", "--resume", str(run)],
}
READS = {"eval": "model.pt", "eval model.pt": "model.pt", "watch": "model.pt",
         "record --policy": "model.pt", "train --resume": "checkpoint.pt"}  # fmt: skip


@pytest.mark.parametrize("payload", [Payload, ShellPayload], ids=["open", "os.system"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_hostile_file_is_refused_by_every_command_and_never_runs(
    honest_run: Path, tmp_path: Path, command: str, payload: type[Payload]
) -> None:
    name = READS[command]
    run, marker = hostile_copy(honest_run, tmp_path, name, payload)
    before = digests(run)
    result = CliRunner().invoke(main, COMMANDS[command](run))
    assert result.exit_code == 1, result.output
    line = one_line(result.output)
    assert line.startswith(f"Error: {run / name}: not a plain dqfd file: it holds the Python "
                           "object "), line  # fmt: skip
    assert ("open" if payload is Payload else "system") in line, line
    assert not marker.exists(), "the payload ran"
    assert digests(run) == before  # nothing in the run changed
    assert not (run.parent / "rec.h5").exists()


def test_a_hostile_checkpoint_is_refused_where_the_model_is_read_from_it(
    honest_run: Path, tmp_path: Path
) -> None:
    run, marker = hostile_copy(honest_run, tmp_path, "checkpoint.pt", ShellPayload)
    result = CliRunner().invoke(main, ["eval", str(run / "checkpoint.pt"), "--episodes", "1"])
    assert result.exit_code == 1
    assert "not a plain dqfd file" in one_line(result.output)
    assert not marker.exists()


def test_the_analyzer_never_opens_model_files(honest_run: Path, tmp_path: Path) -> None:
    """experiments.analyze reads a run's CSV and JSON files only: hostile model and checkpoint
    files beside them are never unpickled (it exits as it would without them)."""
    root = tmp_path / "runs"
    run, marker = hostile_copy(honest_run, tmp_path, "model.pt", ShellPayload)
    data = torch.load(run / "checkpoint.pt", weights_only=True)
    data["note"] = ShellPayload(marker)
    torch.save(data, run / "checkpoint.pt")
    (root / "cartpole").mkdir(parents=True)
    shutil.move(run, root / "cartpole" / "dqfd-s0")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "experiments.analyze", "cartpole", "--root",
                           str(root), "--results", str(tmp_path / "results")],
                          cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert "Traceback" not in proc.stderr, proc.stderr
    assert not marker.exists()


def test_plain_files_of_every_kind_load_without_pickled_objects(honest_run: Path) -> None:
    """What dqfd writes needs nothing beyond torch's restricted unpickler (so old files of
    only such types keep loading)."""
    for name in ("model.pt", "checkpoint.pt"):
        data = torch.load(honest_run / name, weights_only=True)
        assert data["format"] in ("dqfd-model", "dqfd-checkpoint")


# --- no module reads files in a way that runs code ----------------------------------------------
FORBIDDEN_TEXT = ("weights_only=False", "pickle.load", "allow_pickle=True", "yaml.load(",
                  "yaml.unsafe_load", "marshal.load", "dill.load", "cloudpickle.load",
                  "shelve.open", "jsonpickle")  # fmt: skip
OWN = ("datasets", "recorder", "dqfd", "experiments", "benchmarks")


def project_modules() -> list[Path]:
    files = [REPO / "cli.py"]
    for room in OWN:
        files += [p for p in sorted((REPO / room).rglob("*.py"))
                  if "runs" not in p.relative_to(REPO).parts]  # fmt: skip
    return files


def test_no_module_unpickles_or_evaluates_what_it_reads() -> None:
    found = []
    for path in project_modules():
        text = path.read_text()
        found += [f"{path.relative_to(REPO)}: {t}" for t in FORBIDDEN_TEXT if t in text]
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            if isinstance(f, ast.Name) and f.id in ("eval", "exec"):  # builtins, not .eval()
                found.append(f"{path.relative_to(REPO)}:{node.lineno}: {f.id}(")
            if isinstance(f, ast.Attribute) and f.attr == "load" and (
                isinstance(f.value, ast.Name) and f.value.id == "torch"
            ):
                kw = {k.arg: k.value for k in node.keywords}
                safe = isinstance(kw.get("weights_only"), ast.Constant) and (
                    kw["weights_only"].value is True
                )
                if not safe:  # torch.load must say weights_only=True, not rely on a default
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}: torch.load without "
                                 "weights_only=True")  # fmt: skip
    assert not found, found
    assert len(project_modules()) > 50  # the walk saw the project


def test_the_check_catches_what_it_is_for(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The scan above finds each forbidden form in a module that has it."""
    bad = tmp_path / "datasets"
    bad.mkdir()
    (bad / "m.py").write_text("import torch\nx = torch.load('f')\ny = eval('1')\nnet.eval()\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "OWN", ("datasets",))
    (tmp_path / "cli.py").write_text("import numpy as np\nnp.load('a', allow_pickle=True)\n")
    with pytest.raises(AssertionError) as e:
        test_no_module_unpickles_or_evaluates_what_it_reads()
    text = str(e.value)
    assert "torch.load without weights_only=True" in text and "eval(" in text
    assert "allow_pickle=True" in text and "m.py:4" not in text  # net.eval() is fine
