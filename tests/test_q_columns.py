"""The Q-value columns of metrics.csv (what Breakout's fall needed and the logs lacked): the
minibatch summary by hand, the log window's columns, and old run folders' headers kept."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import rows, write_demos

from dqfd.agent import q_summary
from dqfd.config import preset
from dqfd.runlog import METRIC_COLUMNS, RunDir
from dqfd.train import train


def test_q_summary_by_hand():
    q = torch.tensor([[1.0, 3.0, 0.0], [2.0, 0.0, -1.0], [0.0, 5.0, 4.0]])
    actions = torch.tensor([1, 1, 1])
    is_demo = torch.tensor([True, False, True])
    s = q_summary(q, actions, is_demo)
    assert float(s["q_max"]) == pytest.approx((3 + 2 + 5) / 3)
    assert s["greedy"].tolist() == [1, 2, 0]  # greedy actions 1, 0, 1
    assert int(s["agree"]) == 2  # states 0 and 2 are demos whose greedy action is theirs


def test_a_run_logs_the_q_columns_of_its_windows(tmp_path: Path):
    demos = write_demos(tmp_path / "c.h5", "CartPole-v1", 2, max_steps=60, scripted="cartpole")
    cfg = preset("dqfd", pretrain_updates=100, steps=30, log_every=10, mlp_hidden=16,
                 batch_size=8, checkpoint_every=0, lr=1e-3)  # fmt: skip
    train(cfg, tmp_path / "run", demos, progress=False)
    metrics = rows(tmp_path / "run" / "metrics.csv")
    assert tuple(metrics[0]) == METRIC_COLUMNS
    for m in metrics:
        assert np.isfinite(float(m["q_mean"]))
        assert int(m["greedy_top_action"]) in (0, 1)
        assert 0.5 <= float(m["greedy_top_share"]) <= 1.0  # 2 actions: the top has half or more
        agree = float(m["demo_agreement"])
        assert 0.0 <= agree <= 1.0 or (m["phase"] == "interact" and agree != agree)
    # pre-training on a scripted demonstrator: the agreement rises above chance
    agreement = [float(m["demo_agreement"]) for m in metrics if m["phase"] == "pretrain"]
    assert np.mean(agreement[-3:]) > 0.7  # measured 0.78-0.83; chance is about 0.5


def test_rows_appended_to_an_older_run_keep_its_header(tmp_path: Path):
    run = RunDir(tmp_path / "run")
    run.path.mkdir()
    old = [c for c in METRIC_COLUMNS if not c.startswith(("q_", "greedy_", "demo_agreement"))]
    with run.metrics_path.open("w", newline="") as f:
        csv.writer(f).writerow(old)
    run.open_logs()
    try:
        run.log_metrics({c: 1 for c in METRIC_COLUMNS} | {"phase": "pretrain"})
    finally:
        run.close()
    with run.metrics_path.open(newline="") as f:
        lines = list(csv.reader(f))
    assert lines[0] == old and len(lines[1]) == len(old)
