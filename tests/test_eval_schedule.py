"""Scheduled greedy evaluation during a run (`eval_every`): when it happens, what it writes,
that it leaves training bit for bit unchanged, and that a resume neither loses nor repeats one."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
import torch
from conftest import rows, write_demos

from dqfd.config import Config, preset
from dqfd.evaluate import evaluate
from dqfd.train import resume, train

TINY = dict(pretrain_updates=30, steps=50, target_update=25, log_every=10, lr=1e-3,
            checkpoint_every=0, mlp_hidden=32, eval_games=2, eval_max_steps=60)  # fmt: skip


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "cartpole.h5"
    return write_demos(path, "CartPole-v1", 2, max_steps=100, scripted="cartpole")


def online(run: Path) -> dict[str, torch.Tensor]:
    return torch.load(run / "checkpoint.pt", weights_only=True)["agent"]["online"]


def test_evaluations_follow_the_schedule_and_leave_training_unchanged(demos, tmp_path):
    cfg = preset("dqfd", **TINY, eval_every=20)
    plain = train(cfg.replace(eval_every=0), tmp_path / "plain", demos, progress=False)
    run = train(cfg, tmp_path / "eval", demos, progress=False)
    # position 0, every 20, the end of pre-training (30), then 30 + steps, and the end (80)
    ev = rows(tmp_path / "eval" / "evals.csv")
    positions = sorted({int(r["position"]) for r in ev})
    assert positions == [0, 20, 30, 40, 60, 80]
    assert all(sum(int(r["position"]) == p for r in ev) == 2 for p in positions)  # 2 games each
    at40 = [r for r in ev if r["position"] == "40"]
    assert {(r["update"], r["step"]) for r in at40} == {("40", "10")}
    assert all(1 <= int(r["length"]) <= 60 for r in ev)  # eval_max_steps
    assert not (tmp_path / "plain" / "evals.csv").read_text().strip().count("\n")  # header only
    # the same updates, returns and weights with and without the evaluations
    assert run.returns == plain.returns and run.updates == plain.updates
    a, b = online(tmp_path / "plain"), online(tmp_path / "eval")
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the last scheduled evaluation is the final network's first games of `dqfd eval`
    final = evaluate(tmp_path / "eval", episodes=2, eps=cfg.eval_eps, seed=cfg.seed,
                     max_steps=60)  # fmt: skip
    assert [float(r["return"]) for r in ev if r["position"] == "80"] == final.scores


def test_imitation_is_evaluated_through_pretraining(demos, tmp_path):
    cfg = preset("imitation", **{**TINY, "eval_every": 15, "steps": 0})
    train(cfg, tmp_path / "im", demos, progress=False)
    positions = sorted({int(r["position"]) for r in rows(tmp_path / "im" / "evals.csv")})
    assert positions == [0, 15, 30]


def test_a_resume_keeps_every_evaluation_once(demos, tmp_path):
    cfg = preset("dqfd", **TINY, eval_every=20)
    train(cfg, tmp_path / "full", demos, progress=False)
    fired = []

    def stop_at(tr):  # Ctrl-C right after the evaluation at position 40
        if not fired and tr.position == 40:
            fired.append(tr.last_eval)
            signal.raise_signal(signal.SIGINT)

    cut = train(cfg, tmp_path / "cut", demos, progress=False, hook=stop_at)
    assert cut.interrupted and fired == [40]
    resume(tmp_path / "cut", progress=False)
    assert rows(tmp_path / "cut" / "evals.csv") == rows(tmp_path / "full" / "evals.csv")


def test_a_crash_between_checkpoint_and_evaluation_redoes_that_evaluation(demos, tmp_path):
    """A checkpoint at position 40 taken before that position's evaluation (the checkpoint is
    written inside the update): rows written after it are dropped and the evaluation redone."""
    cfg = preset("dqfd", **{**TINY, "eval_every": 20, "checkpoint_every": 40})
    train(cfg, tmp_path / "full", demos, progress=False)

    class Crash(Exception):
        pass

    def crash(tr):
        if tr.position == 41:
            raise Crash

    with pytest.raises(Crash):
        train(cfg, tmp_path / "cut", demos, progress=False, hook=crash)
    resume(tmp_path / "cut", progress=False)
    assert rows(tmp_path / "cut" / "evals.csv") == rows(tmp_path / "full" / "evals.csv")


def test_schedule_fields_are_checked():
    for bad in ({"eval_every": -1}, {"eval_games": 0}, {"eval_max_steps": -5}):
        with pytest.raises(ValueError, match="--" + next(iter(bad)).replace("_", "-")):
            Config(**bad)


def test_dqfd_eval_plays_with_the_runs_eval_eps_unless_told(demos, tmp_path):
    from click.testing import CliRunner

    from cli import main

    cfg = preset("dqfd", **{**TINY, "eval_eps": 1.0, "steps": 0})  # a run that plays at random
    train(cfg, tmp_path / "r", demos, progress=False)
    assert evaluate(tmp_path / "r", episodes=1).eps == 1.0
    assert evaluate(tmp_path / "r", episodes=1, eps=0.0).eps == 0.0
    r = CliRunner().invoke(main, ["eval", str(tmp_path / "r"), "--episodes", "1"])
    summary = [line for line in r.output.splitlines() if " episodes, mean " in line]
    assert r.exit_code == 0 and summary[0].endswith("(eps 1)"), r.output  # then the verdict
    r = CliRunner().invoke(main, ["eval", str(tmp_path / "r"), "--episodes", "1", "--eps", "0"])
    summary = [line for line in r.output.splitlines() if " episodes, mean " in line]
    assert r.exit_code == 0 and summary[0].endswith("(eps 0)"), r.output


def test_gamma_zero_is_refused_where_the_config_is_made():
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        Config(gamma=0.0)
    assert Config(gamma=1.0).gamma == 1.0


def test_load_network_reads_the_shape_model_pt_stores(demos, tmp_path, monkeypatch):
    import dqfd.evaluate as ev

    train(preset("dqfd", **{**TINY, "steps": 0}), tmp_path / "r", demos, progress=False)
    calls = []
    real = ev.make_env
    monkeypatch.setattr(ev, "make_env", lambda *a, **k: calls.append(a) or real(*a, **k))
    net, cfg, _ = ev.load_network(tmp_path / "r" / "model.pt")
    assert calls == [] and net.head.advantage[-1].out_features == 2  # CartPole: 2 actions
    ev.load_network(tmp_path / "r" / "checkpoint.pt")  # stores no shape: one env to ask
    assert len(calls) == 1
