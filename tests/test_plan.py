"""`dqfd train --hours`: the plan's rule on agreement curves made by hand, its arithmetic
against brute force, and a planned run that resumes to the same bits, its decisions read
from the checkpoint rather than remade."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from conftest import write_demos

import dqfd.train
from cli import main
from dqfd.config import Config, preset
from dqfd.holdout import split_demos
from dqfd.plan import (
    HOLDOUT,
    MIN_GAIN,
    MIN_PRETRAIN,
    PATIENCE,
    RESERVE_S,
    Clock,
    Plan,
    long_run_line,
)
from dqfd.train import load_demos, resume, train


def plan_with(curve: list[tuple[int, float]], cap: int = 100_000) -> Plan:
    plan = Plan(budget_s=3600.0, cap=cap)
    plan.agreement = [[u, a] for u, a in curve]
    return plan


def first_stop(plan: Plan, curve: list[tuple[int, float]]) -> int:
    """The first checked update at which the rule ends pre-training, the checks coming in turn."""
    plan.agreement = []
    for u, a in curve:
        plan.agreement.append([u, a])
        if plan.should_stop(u):
            return u
    raise AssertionError("never stopped")


def test_a_plateau_then_a_rise_then_a_plateau_stops_as_long_after_the_best_as_it_took():
    # flat at 0.5 to update 1,000, 0.7 from 1,100 on: the best is at 1,100, so the stop comes
    # at 1,100 + max(PATIENCE, 1,100) = 2,200
    curve = [(u, 0.5 if u <= 1000 else 0.7) for u in range(0, 10_001, 100)]
    assert PATIENCE == 1000 and MIN_PRETRAIN == 2000
    assert first_stop(Plan(budget_s=1.0, cap=100_000), curve) == 2200


def test_a_late_best_doubles_the_wait_and_small_gains_do_not_count():
    # rising by 0.01 every 100 updates to update 3,000, then flat: best at 3,000, stop at 6,000
    curve = [(u, 0.3 + 0.01 * min(u, 3000) / 100) for u in range(0, 10_001, 100)]
    assert first_stop(Plan(budget_s=1.0, cap=100_000), curve) == 6000
    # a new best must beat the best by MIN_GAIN: creeping by 0.4 MIN_GAIN a check, the best
    # moves every third check (300, 600, 900), not every one
    creep = [(u, 0.5 + 0.4 * MIN_GAIN * u / 100) for u in range(0, 1001, 100)]
    assert plan_with(creep).best()[0] == 900
    assert plan_with(creep[:9]).best()[0] == 600
    tiny = [(0, 0.5), (100, 0.5 + 0.9 * MIN_GAIN), (200, 0.5 + 1.1 * MIN_GAIN)]
    assert plan_with(tiny).best() == (200, pytest.approx(0.5 + 1.1 * MIN_GAIN))
    assert plan_with(tiny[:2]).best() == (0, 0.5)


def test_a_flat_curve_stops_at_the_minimum_unless_it_is_the_commonest_actions_plateau():
    flat = [(u, 0.6) for u in range(0, 10_001, 100)]
    assert first_stop(Plan(budget_s=1.0, cap=100_000, majority=0.5), flat) == MIN_PRETRAIN
    # 0.6 is what always playing the commonest action gets: nothing learned yet, on to the cap
    assert first_stop(Plan(budget_s=1.0, cap=5000, majority=0.6), flat) == 5000
    # pong-human's curve (bench_pretrain, 2026-12-24): 0.742 (the commonest action) to update
    # 1,500, then a slow climb; the rule goes on while the climb goes on
    pong = [(u, 0.742) for u in range(0, 1501, 100)] + [(1800, 0.748), (2200, 0.753),
                                                          (2700, 0.758), (3100, 0.763)]  # fmt: skip
    plan = Plan(budget_s=1.0, cap=100_000, majority=0.742)
    assert first_stop(plan, [*pong, (6000, 0.763), (6200, 0.76)]) == 6200  # 3,100 + 3,100
    assert plan.best() == (3100, 0.763)
    rising = [(u, u / 20_000) for u in range(0, 10_001, 100)]
    assert first_stop(Plan(budget_s=1.0, cap=700), rising) == 700  # the cap, below the minimum


def test_the_cap_is_the_pretraining_share_of_the_budget_at_the_calibrated_speed():
    plan = Plan(budget_s=1000.0, check_every=100)
    plan.calibrate(update_s=0.01, step_s=0.002, check_s=0.5, game_steps=400)
    # 30% of 1,000 s at 0.01 + 0.5/100 s an update
    assert plan.cap == int(0.3 * 1000 / 0.015) == 20_000
    assert plan.eval_game_steps == 400 and plan.eval_cost(3) == pytest.approx(3 * 400 * 0.002)


@pytest.mark.parametrize("eval_every", [0, 1000, 250])
@pytest.mark.parametrize("final_eval", [False, True])
def test_the_steps_are_the_most_that_fit_what_is_left(eval_every, final_eval):
    plan = Plan(budget_s=100.0, update_s=0.01, step_s=0.01, eval_game_steps=50,
                final_eval=final_eval)  # fmt: skip
    cfg = Config(eval_every=eval_every, eval_games=2)
    left = 100.0 - 40.0 - RESERVE_S
    steps = plan.decide_steps(cfg, update=500, used_s=40.0)

    def cost(s: int) -> float:  # by hand: 0.02 s a step, 1 s an evaluation (2 games x 0.5 s)
        n = int(final_eval) + ((500 + s) // eval_every - 500 // eval_every if eval_every else 0)
        return 0.02 * s + 1.0 * n

    best = max(s for s in range(0, 3000) if cost(s) <= left)
    assert steps == best
    assert plan.decide_steps(cfg, update=500, used_s=200.0) == 0  # over budget already


def test_refitting_uses_the_speed_measured_since_pretraining_ended():
    plan = Plan(budget_s=100.0, update_s=0.01, step_s=0.01)
    cfg = Config()
    plan.decide(cfg, update=1000, used_s=20.0)  # 75 s left at 0.02 s a step
    assert plan.steps == 3750 and plan.refit_at == 750
    plan.eval_s += 2.0  # an evaluation of 2 s since, not counted as stepping
    plan.refit(cfg, update=1750, steps_done=750, used_s=20.0 + 2.0 + 750 * 0.03)
    assert plan.measured_step_s == pytest.approx(0.03)
    left = 100.0 - (20.0 + 2.0 + 22.5) - RESERVE_S
    assert plan.steps == 750 + int(left / 0.03 + 1e-9)
    assert "made it" in plan.why
    plan.refit(cfg, update=1750, steps_done=750, used_s=20.0 + 2.0)  # 0 s: not believed
    assert plan.measured_step_s == pytest.approx(0.02 / 5)


def test_the_plan_round_trips_and_a_run_over_12_hours_says_so():
    plan = Plan(budget_s=60.0, update_s=0.1, agreement=[[0, 0.25], [100, 0.5]], steps=7)
    assert Plan.from_dict(json.loads(json.dumps(plan.to_dict()))) == plan
    paper = Config()  # 750,000 updates and 50M steps
    line = long_run_line(paper, 1 / 5.4, 0.001)
    assert line is not None and "750,000 pre-training updates" in line and "--hours 3" in line
    hours = (750_000 / 5.4 + 50_000_000 * (1 / 5.4 + 0.001)) / 3600
    assert f"about {hours:.0f} h" in line
    assert long_run_line(Config(pretrain_updates=1000, steps=1000), 0.01, 0.01) is None


# --- a planned run ---------------------------------------------------------------------------
SPEEDS = (0.02, 0.01, 0.0)  # seconds per update, per acted step, per agreement check
BUDGET_H = 10 / 3600  # 10 s: a cap of 0.3 * 10 / 0.02 = 150 updates, then (10 - 5) / 0.03 steps


@pytest.fixture
def fixed_clock(monkeypatch):
    """Speeds and a clock that say the same whatever the CPU: the plan is the same each time."""
    monkeypatch.setattr(dqfd.train, "measure_speeds", lambda trainer: SPEEDS)
    monkeypatch.setattr(Clock, "now", staticmethod(lambda: 0.0))


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("plan")
    return write_demos(root / "cp.h5", "CartPole-v1", 2, max_steps=300, scripted="cartpole")


def cfg_for_plan() -> Config:
    return preset("dqfd", log_every=10, checkpoint_every=0, mlp_hidden=16, batch_size=16,
                  target_update=50, seed=2)  # fmt: skip


def weights(run: Path) -> dict[str, torch.Tensor]:
    return torch.load(run / "checkpoint.pt", weights_only=True)["agent"]["online"]


def test_a_planned_run_keeps_its_plan_in_config_json_and_the_checkpoint(
    fixed_clock, cartpole, tmp_path
):
    res = train(cfg_for_plan(), tmp_path / "a", cartpole, progress=False, hours=BUDGET_H)
    meta = json.loads((tmp_path / "a" / "config.json").read_text())
    plan = Plan.from_dict(meta["plan"])
    assert plan.cap == 150 and plan.pretrain_end == 150 and "the cap" in plan.why
    assert plan.steps == int((10 - RESERVE_S) / 0.03) == 166
    assert (res.updates, res.steps) == (150 + 166, 166)
    assert meta["config"]["pretrain_updates"] == 150 and meta["config"]["steps"] == 166
    assert [u for u, _ in plan.agreement] == [0, 100]  # the untrained network, then each check
    _, episodes = load_demos(cartpole)  # held out: whole blocks of 100, one an episode here
    assert plan.holdout_states == len(split_demos(episodes, HOLDOUT, seed=2)[1]) == 200
    saved = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["trainer"]["plan"]
    assert Plan.from_dict(saved).steps == 166


def test_a_planned_run_stopped_after_its_decision_resumes_to_the_same_bits(
    fixed_clock, cartpole, tmp_path, monkeypatch
):
    train(cfg_for_plan(), tmp_path / "whole", cartpole, progress=False, hours=BUDGET_H)

    def stop_in_interaction(trainer):
        if trainer.steps == 60:
            trainer.stop_requested = True

    cut = train(cfg_for_plan(), tmp_path / "cut", cartpole, progress=False, hours=BUDGET_H,
                hook=stop_in_interaction)  # fmt: skip
    assert cut.interrupted and cut.steps == 60
    # the resume reads the plan: another clock and other speeds change nothing
    monkeypatch.setattr(Clock, "now", staticmethod(lambda: 1e6))
    monkeypatch.setattr(dqfd.train, "measure_speeds", lambda trainer: (1.0, 1.0, 1.0))
    done = resume(tmp_path / "cut", progress=False)
    assert (done.updates, done.steps) == (316, 166)
    a, b = weights(tmp_path / "whole"), weights(tmp_path / "cut")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_planned_run_stopped_in_pretraining_resumes_to_the_same_decision(
    fixed_clock, cartpole, tmp_path
):
    train(cfg_for_plan(), tmp_path / "whole", cartpole, progress=False, hours=BUDGET_H)

    def stop_in_pretraining(trainer):
        if trainer.updates == 120:
            trainer.stop_requested = True

    cut = train(cfg_for_plan(), tmp_path / "cut", cartpole, progress=False, hours=BUDGET_H,
                hook=stop_in_pretraining)  # fmt: skip
    assert cut.interrupted and cut.steps == 0
    before = json.loads((tmp_path / "cut" / "config.json").read_text())["plan"]
    assert before["pretrain_end"] is None and before["cap"] == 150
    resume(tmp_path / "cut", progress=False)
    plans = [json.loads((tmp_path / r / "config.json").read_text())["plan"]
             for r in ("whole", "cut")]  # fmt: skip
    assert plans[0]["pretrain_end"] == plans[1]["pretrain_end"] == 150
    assert plans[0]["steps"] == plans[1]["steps"]
    a, b = weights(tmp_path / "whole"), weights(tmp_path / "cut")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_hours_conflicts_are_one_line(cartpole, tmp_path):
    def err(*args: str) -> str:
        r = CliRunner().invoke(main, ["train", "--demos", str(cartpole), "--out",
                                      str(tmp_path / "r"), "--quiet", *args])  # fmt: skip
        assert r.exit_code != 0 and "Traceback" not in r.output, r.output
        return r.output.strip().splitlines()[-1]

    assert "--hours conflicts with --steps" in err("--hours", "1", "--steps", "10")
    assert "--minutes conflicts with --pretrain-updates" in err("--minutes", "5",
                                                                "--pretrain-updates", "3")
    assert "--hours and --minutes both" in err("--hours", "1", "--minutes", "5")
    assert "'--hours'" in err("--hours", "0") and "'--hours'" in err("--hours", "nan")
    assert "does not pre-train" in err("--hours", "1", "--preset", "rbs")
    assert not (tmp_path / "r").exists()  # nothing was written


def test_a_resumed_run_counts_the_seconds_of_its_earlier_sittings(cartpole, tmp_path, monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(Clock, "now", staticmethod(lambda: clock[0]))

    def tick(trainer):  # one second an iteration; the first sitting stops at step 60
        clock[0] += 1.0
        if trainer.steps == 60:
            trainer.stop_requested = True

    cfg = preset("dqfd", log_every=10, checkpoint_every=0, mlp_hidden=16, batch_size=16,
                 target_update=50, seed=2, pretrain_updates=50, steps=100)  # fmt: skip
    cut = train(cfg, tmp_path / "r", cartpole, progress=False, hook=tick)
    assert cut.interrupted and cut.seconds == 50 + 60
    clock[0] = 5000.0  # another process: its monotonic clock starts elsewhere
    done = resume(tmp_path / "r", progress=False, hook=tick)
    assert done.steps == 100 and done.seconds == 110 + 40
