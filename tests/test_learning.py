"""Learning on CartPole-v1 from scripted demos: pre-training alone imitates the demonstrator,
and removing the supervised loss does clearly worse (Hester et al. 2018, Figure 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import write_demos

from datasets.reader import DemoFile
from dqfd.config import preset
from dqfd.evaluate import evaluate, load_network
from dqfd.train import train

PRETRAIN = dict(pretrain_updates=2000, steps=0, target_update=200, log_every=500,
                checkpoint_every=0, lr=1e-3, mlp_hidden=64, seed=0)  # fmt: skip


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("learn") / "cartpole.h5"
    write_demos(path, "CartPole-v1", episodes=4, max_steps=None, scripted="cartpole")
    with DemoFile(path) as f:  # the demonstrator balances to the time limit
        assert [e.score for e in f.episodes] == [500.0] * 4
    return path


def agreement(run: Path, demos: Path) -> float:
    """Fraction of demo states where the greedy action is the demonstrator's."""
    net, _, _ = load_network(run)
    with DemoFile(demos) as f:
        eps = [f.load(i) for i in range(len(f))]
    obs = np.concatenate([e.observations[:-1] for e in eps])
    acts = np.concatenate([e.actions for e in eps])
    with torch.no_grad():
        greedy = net(torch.from_numpy(obs)).argmax(1).numpy()
    return float((greedy == acts).mean())


@pytest.mark.parametrize("precision", ["auto", "bf16"])  # auto is fp32 for this MLP
def test_pretraining_imitates_and_supervised_loss_matters(precision, demos, tmp_path):
    cfg = dict(PRETRAIN, precision=precision)
    train(preset("dqfd", **cfg), tmp_path / "dqfd", demos, progress=False)
    train(preset("dqfd-no-supervised", **cfg), tmp_path / "nosup", demos, progress=False)
    full = evaluate(tmp_path / "dqfd", episodes=8, eps=0.0)
    nosup = evaluate(tmp_path / "nosup", episodes=8, eps=0.0)
    # demonstrator: 500 every episode; random play: about 22
    assert full.mean >= 350, full.scores
    assert nosup.mean <= 150, nosup.scores
    assert full.mean >= 3 * nosup.mean
    a_full, a_nosup = agreement(tmp_path / "dqfd", demos), agreement(tmp_path / "nosup", demos)
    print(f"returns {full.mean:.0f} vs {nosup.mean:.0f}; agreement {a_full:.3f} vs {a_nosup:.3f}")
    assert a_full >= 0.75 and a_nosup < a_full
