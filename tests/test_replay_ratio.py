"""`--updates-per-step R`: floor(t*R) interaction updates by step t, beta over the updates,
the evaluation and warm-up schedules in steps, and exact resumes (from Ctrl-C and from a
periodic checkpoint after a crash) when a step makes several updates or none."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from conftest import rows, write_demos

from dqfd.config import Config, preset
from dqfd.plan import Plan, long_run_line
from dqfd.train import resume, train

TINY = dict(pretrain_updates=10, steps=60, target_update=25, log_every=1, lr=1e-3,
            checkpoint_every=0, mlp_hidden=16, batch_size=8)  # fmt: skip


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "cartpole.h5"
    return write_demos(path, "CartPole-v1", 2, max_steps=60, scripted="cartpole")


def brute_force_updates(steps: int, r: float, starts: int = 0) -> int:
    """Interaction updates of a run, one step at a time: the step t makes the updates by which
    floor(t*r) grew, from the warm-up's end on."""
    steps_made = range(max(starts, 1), steps + 1)
    return sum(math.floor(t * r) - math.floor((t - 1) * r) for t in steps_made)


@pytest.mark.parametrize(("r", "expected"), [(1.0, 60), (0.25, 15), (0.3, 18), (2.0, 120),
                                             (1.5, 90)])  # fmt: skip
def test_a_run_makes_floor_steps_times_r_updates(demos, tmp_path, r, expected):
    cfg = preset("dqfd", updates_per_step=r, **TINY)
    assert cfg.total_updates == 10 + expected == 10 + brute_force_updates(60, r)
    res = train(cfg, tmp_path / "run", demos, progress=False)
    assert (res.updates, res.steps) == (10 + expected, 60)
    metrics = rows(tmp_path / "run" / "metrics.csv")
    step_of = {int(m["update"]): int(m["step"]) for m in metrics}
    for u, t in step_of.items():  # each update row was made at the step floor(t*r) reached it
        if u > 10:
            assert math.floor(t * r) - math.floor((t - 1) * r) >= 1
            assert math.floor((t - 1) * r) < u - 10 <= math.floor(t * r)
    # beta rises linearly over all updates to 1 at the last
    beta = {int(m["update"]): float(m["beta"]) for m in metrics}
    total = 10 + expected
    assert beta[total] == pytest.approx(1.0)
    assert beta[5] == pytest.approx(0.6 + 0.4 * 5 / total)


def test_the_warm_up_is_in_steps_and_its_updates_are_not_made_up(demos, tmp_path):
    cfg = preset("pdd-dqn", updates_per_step=0.3, learning_starts=20, steps=60, log_every=1,
                 mlp_hidden=16, batch_size=8, checkpoint_every=0, game="CartPole-v1")  # fmt: skip
    res = train(cfg, tmp_path / "run", None, progress=False)
    assert res.updates == brute_force_updates(60, 0.3, starts=20) == 18 - 5
    first = min(int(m["step"]) for m in rows(tmp_path / "run" / "metrics.csv"))
    assert first >= 20


def test_evaluations_stay_on_the_step_schedule(demos, tmp_path):
    cfg = preset("dqfd", updates_per_step=0.25, eval_every=20, eval_games=1,
                 eval_max_steps=10, **TINY)  # fmt: skip
    train(cfg, tmp_path / "run", demos, progress=False)
    evals = rows(tmp_path / "run" / "evals.csv")
    positions = sorted({int(e["position"]) for e in evals})
    assert positions == [0, 10, 20, 40, 60, 70]  # 0, pre-training's end, then every 20
    for e in evals:  # positions are pre-training updates plus steps, whatever the updates
        p, u, t = int(e["position"]), int(e["update"]), int(e["step"])
        assert p == (u if t == 0 else 10 + t)
        assert t == 0 or u == 10 + math.floor(t * 0.25)


@pytest.mark.parametrize("r", [2.0, 0.5])
def test_ctrl_c_and_a_crash_after_a_checkpoint_resume_to_the_same_bits(demos, tmp_path, r):
    torch.set_num_threads(1)
    cfg = preset("dqfd", updates_per_step=r, **{**TINY, "checkpoint_every": 7})
    full = train(cfg, tmp_path / "full", demos, progress=False)

    # Ctrl-C while interacting
    stop = lambda tr: setattr(tr, "stop_requested", tr.steps == 23)  # noqa: E731
    cut = train(cfg, tmp_path / "cut", demos, progress=False, hook=stop)
    assert cut.interrupted and cut.steps == 23
    done = resume(tmp_path / "cut", progress=False)

    # a crash (no checkpoint at the stop) some steps after a periodic checkpoint
    def crash(tr):
        if tr.steps == 43:
            raise RuntimeError("power cut")

    with pytest.raises(RuntimeError, match="power cut"):
        train(cfg, tmp_path / "crash", demos, progress=False, hook=crash)
    ck = torch.load(tmp_path / "crash" / "checkpoint.pt", weights_only=True)
    saved_steps = ck["trainer"]["steps"]
    assert 0 < saved_steps < 43 and ck["agent"]["updates"] % 7 < max(r, 1)  # at a crossing
    after = resume(tmp_path / "crash", progress=False)

    for run, res in (("cut", done), ("crash", after)):
        assert (res.updates, res.steps) == (full.updates, full.steps)
        a = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=True)["agent"]
        b = torch.load(tmp_path / run / "checkpoint.pt", weights_only=True)["agent"]
        assert all(torch.equal(a["online"][k], b["online"][k]) for k in a["online"])
        assert res.returns == full.returns
        strip = lambda rs: [{k: v for k, v in r.items() if not k.endswith("_per_s")} for r in rs]  # noqa: E731
        assert strip(rows(tmp_path / run / "metrics.csv")) == strip(
            rows(tmp_path / "full" / "metrics.csv")
        )


def test_r_is_checked_and_prices_the_plan_and_the_long_run_warning():
    for bad in (0.0, -1.0, 65.0):
        with pytest.raises(ValueError, match=r"--updates-per-step must be in \(0, 64\]"):
            Config().replace(updates_per_step=bad)
    plan = Plan(budget_s=100.0, update_s=0.1, step_s=0.01, updates_per_step=0.25)
    assert plan.step_cost() == pytest.approx(0.25 * 0.1 + 0.01)
    assert plan.ratio_words() == " with 0.25 updates per step"
    assert Plan(budget_s=1.0).ratio_words() == ""
    # 750,000 + 50M/4 updates at 0.2 s, 50M steps at 1 ms: the line says the hours
    cfg = Config().replace(updates_per_step=0.25)
    hours = (cfg.total_updates * 0.2 + cfg.steps * 0.001) / 3600
    assert f"about {hours:.0f} h" in long_run_line(cfg, 0.2, 0.001)
