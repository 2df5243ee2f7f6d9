"""`dqfd.checkpoint` owns what checkpoint.pt and model.pt hold: no other module of dqfd spells
their formats, and the files keep the keys (in order) they had before the move."""

from __future__ import annotations

from pathlib import Path

import torch
from conftest import tiny_cartpole_run

import dqfd

CHECKPOINT_KEYS = ["format", "version", "config", "settings", "agent", "replay", "trainer",
                   "torch_rng"]  # fmt: skip
MODEL_KEYS = ["format", "config", "settings", "state_shape", "n_actions", "online", "updates",
              "steps"]  # fmt: skip


def test_only_checkpoint_py_spells_the_formats():
    here = Path(dqfd.__file__).parent
    formats = ('"dqfd-model"', '"dqfd-checkpoint"')
    spelled = sorted(p.name for p in here.glob("*.py") if any(f in p.read_text() for f in formats))
    assert spelled == ["checkpoint.py"]


def test_the_files_keep_their_keys(tmp_path):
    from dqfd.checkpoint import read_checkpoint, read_model

    run = tiny_cartpole_run(tmp_path, steps=5)
    ck = read_checkpoint(run / "checkpoint.pt")
    assert list(ck) == CHECKPOINT_KEYS and (ck["format"], ck["version"]) == ("dqfd-checkpoint", 1)
    model = torch.load(run / "model.pt", weights_only=True)
    assert list(model) == MODEL_KEYS and model["format"] == "dqfd-model"
    assert list(read_model(run / "model.pt")) == MODEL_KEYS
    assert (model["updates"], model["steps"]) == (10, 5)
