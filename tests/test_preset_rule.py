"""One precedence rule for a preset's config (`dqfd.config.preset`), used by `dqfd train` and by
the experiments alike: a testbed's budget sits under what defines a preset, the caller's own
overrides above it."""

from __future__ import annotations

from dqfd.config import preset
from experiments.job import job_config

BUDGET = {"pretrain_updates": 50, "steps": 100, "target_update": 10}


def test_the_budget_is_under_the_preset_and_overrides_are_over_it():
    pdd = preset("pdd-dqn", budget=BUDGET)
    assert (pdd.pretrain_updates, pdd.steps, pdd.target_update) == (0, 100, 10)
    assert preset("imitation", budget=BUDGET).steps == 0
    assert preset("pdd-dqn", budget=BUDGET, pretrain_updates=7).pretrain_updates == 7
    assert preset("pdd-dqn", pretrain_updates=7).pretrain_updates == 7  # dqfd train --preset
    assert preset("dqfd", budget=BUDGET) == preset("dqfd", **BUDGET)  # nothing to defend


def test_job_config_is_the_preset_rule():
    for name in ("dqfd", "pdd-dqn", "imitation", "her"):
        spec = {"preset": name, "seed": 3, "game": "CartPole-v1", "overrides": BUDGET}
        want = preset(name, budget=BUDGET, seed=3)
        if not want.use_demos:
            want = want.replace(game="CartPole-v1")
        assert job_config(spec) == want
