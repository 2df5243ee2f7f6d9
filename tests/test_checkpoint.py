"""Checkpoints are verified: a damaged checkpoint or model is refused in one line and left as it
is, a state that is not finite is never resumed or written over a good checkpoint, and `eval`
refuses a model that is not for its run's game."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from conftest import write_demos

from cli import main
from dqfd.checkpoint import CheckpointError, atomic_save, verify_file
from dqfd.config import preset
from dqfd.train import read_checkpoint, resume, train

TINY = dict(pretrain_updates=20, steps=30, target_update=25, log_every=10, lr=1e-3,
            checkpoint_every=0, mlp_hidden=16)  # fmt: skip


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def cartpole_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "cartpole.h5"
    return write_demos(path, "CartPole-v1", 2, max_steps=60, scripted="cartpole")


@pytest.fixture(scope="module")
def finished(cartpole_demos: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "run"
    train(preset("dqfd", **TINY), run, cartpole_demos, progress=False)
    return run


@pytest.fixture
def run(finished: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(finished, copy)
    return copy


def flip_4k_in_the_middle(path: Path) -> None:
    """Invert 4 KB (at most the entry) in the middle of the archive's largest entry."""
    import struct
    import zipfile

    with zipfile.ZipFile(path) as z:
        entry = max(z.infolist(), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    name_len, extra_len = struct.unpack(
        "<HH", data[entry.header_offset + 26 : entry.header_offset + 30]
    )
    start = entry.header_offset + 30 + name_len + extra_len
    n = min(4096, entry.file_size)
    mid = start + (entry.file_size - n) // 2
    data[mid : mid + n] = bytes(b ^ 0xFF for b in data[mid : mid + n])
    path.write_bytes(bytes(data))


def one_line_error(args: list[str]) -> str:
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), lines
    return lines[0]


def test_a_damaged_checkpoint_is_not_resumed(run: Path) -> None:
    ck = run / "checkpoint.pt"
    flip_4k_in_the_middle(ck)  # the bytes land in the replay buffer or the network: no matter
    digest = sha256(ck)
    line = one_line_error(["train", "--no-verdict", "--resume", str(run), "--quiet"])
    assert f"{ck}: damaged checkpoint: " in line and "does not match its checksum" in line
    assert sha256(ck) == digest


def test_a_damaged_model_is_not_evaluated(run: Path) -> None:
    model = run / "model.pt"
    flip_4k_in_the_middle(model)
    digest = sha256(model)
    line = one_line_error(["eval", str(run), "--episodes", "1", "--max-steps", "5"])
    assert f"{model}: damaged model: " in line
    assert sha256(model) == digest
    result = CliRunner().invoke(main, ["eval", str(run / "checkpoint.pt"), "--episodes", "1"])
    assert result.exit_code == 0, result.output  # the intact checkpoint.pt still plays


def test_a_state_that_is_not_finite_is_not_resumed(run: Path) -> None:
    ck = run / "checkpoint.pt"
    data = torch.load(ck, weights_only=True)
    state = data["agent"]["optimizer"]["state"]
    first = next(iter(state.values()))
    first["exp_avg_sq"].view(-1)[3] = float("nan")  # a well-formed file, a diverged run
    torch.save(data, ck)
    verify_file(ck)
    digest = sha256(ck)
    line = one_line_error(["train", "--no-verdict",
                           "--resume", str(run), "--quiet", "--steps", "60"])
    assert "the network or optimizer state is not finite (NaN or infinity in optimizer/state/" in (
        line
    )
    assert sha256(ck) == digest


def test_divergence_after_resume_keeps_the_last_good_checkpoint(run: Path) -> None:
    ck = run / "checkpoint.pt"
    digest = sha256(ck)

    def poison(trainer) -> None:  # the network goes NaN a few updates into the resumed run
        if trainer.steps == 35:
            with torch.no_grad():
                next(trainer.agent.online.parameters()).view(-1)[0] = float("inf")

    with pytest.raises(CheckpointError, match="training diverged at update .*: the TD errors"):
        resume(run, progress=False, changes={"steps": 60}, hook=poison)
    assert sha256(ck) == digest
    assert read_checkpoint(ck)["trainer"]["steps"] == 30


def test_a_diverged_state_is_never_written(run: Path, monkeypatch) -> None:
    from dqfd.train import Trainer

    ck = run / "checkpoint.pt"
    digest = sha256(ck)
    real = Trainer.learn

    def learn_then_poison(trainer) -> None:  # divergence that the TD errors do not show yet
        real(trainer)
        if trainer.steps == 40:
            with torch.no_grad():
                next(trainer.agent.online.parameters()).view(-1)[0] = float("nan")
            trainer.save_checkpoint()

    monkeypatch.setattr(Trainer, "learn", learn_then_poison)
    with pytest.raises(CheckpointError, match="training diverged by update .*: NaN or infinity"):
        resume(run, progress=False, changes={"steps": 60})
    assert sha256(ck) == digest


def test_a_checkpoint_that_does_not_read_back_replaces_nothing(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "checkpoint.pt"
    atomic_save({"format": "dqfd-checkpoint", "x": torch.arange(1000)}, path)
    digest = sha256(path)
    real_save = torch.save

    def save_then_damage(data, f) -> None:  # a write that goes wrong on the way to the disk
        real_save(data, f)  # f: the temporary file, written through atomic_save's wrapper
        f.flush()
        flip_4k_in_the_middle(Path(f.name))

    monkeypatch.setattr(torch, "save", save_then_damage)
    with pytest.raises(CheckpointError, match="does not match its checksum"):
        atomic_save({"format": "dqfd-checkpoint", "x": torch.arange(5000)}, path)
    assert sha256(path) == digest and not (tmp_path / "checkpoint.pt.tmp").exists()


def test_eval_refuses_a_model_for_another_game_than_its_run(run: Path) -> None:
    config = run / "config.json"
    meta = json.loads(config.read_text())
    settings = json.loads(meta["settings"])
    settings["game"] = "MountainCar-v0"
    meta["settings"] = json.dumps(settings, sort_keys=True)
    config.write_text(json.dumps(meta))
    line = one_line_error(["eval", str(run), "--episodes", "1", "--max-steps", "5"])
    assert "a network for CartPole-v1, but" in line and "says the run is MountainCar-v0" in line
