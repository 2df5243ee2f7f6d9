"""Config: paper defaults, presets as exact overrides, JSON round trip, bad values rejected."""

from __future__ import annotations

import dataclasses

import pytest

from dqfd.config import PRESETS, Config, preset


def changed(cfg: Config) -> dict:
    base = Config()
    return {
        f.name: getattr(cfg, f.name)
        for f in dataclasses.fields(cfg)
        if getattr(cfg, f.name) != getattr(base, f.name)
    }


def test_paper_defaults():
    c = Config()
    assert (c.pretrain_updates, c.n_step, c.margin) == (750_000, 10, 0.8)
    assert (c.lambda_dq, c.lambda_nstep, c.lambda_supervised, c.lambda_l2) == (1, 1, 1, 1e-5)
    assert (c.alpha, c.beta0, c.eps_demo, c.eps_agent) == (0.4, 0.6, 1.0, 0.001)
    assert (c.batch_size, c.gamma, c.target_update, c.replay_capacity) == (32, 0.99, 10_000, 10**6)
    assert (c.explore_eps, c.eval_eps, c.lr, c.frame_stack) == (0.01, 0.001, 6.25e-5, 4)
    assert c.supervised == "margin" and c.td_loss == "huber" and c.dueling


def test_presets_differ_exactly_as_specified():
    expected = {
        "dqfd": {},
        "pdd-dqn": {
            "use_demos": False,
            "pretrain_updates": 0,
            "lambda_supervised": 0.0,
            "lambda_l2": 0.0,
        },
        "imitation": {
            "supervised": "cross_entropy",
            "lambda_dq": 0.0,
            "lambda_nstep": 0.0,
            "steps": 0,
        },
        "rbs": {"demo_permanent": False, "pretrain_updates": 0, "lambda_supervised": 0.0},
        "her": {"demo_per_batch": 8, "pretrain_updates": 0, "lambda_supervised": 0.0},
        "adet": {"supervised": "cross_entropy"},
        "dqfd-no-supervised": {"lambda_supervised": 0.0},
        "dqfd-no-nstep": {"lambda_nstep": 0.0},
    }
    assert set(PRESETS) == set(expected)
    for name, diff in expected.items():
        assert changed(preset(name)) == diff, name
    assert not preset("pdd-dqn").needs_demos and preset("rbs").needs_demos


def test_overrides_on_top_of_preset():
    c = preset("dqfd-no-nstep", seed=3, lambda_nstep=0.5)
    assert c.seed == 3 and c.lambda_nstep == 0.5


def test_json_round_trip():
    c = preset("her", seed=7, lr=1e-3, game="CartPole-v1")
    assert Config.from_json(c.to_json()) == c
    assert Config.from_dict({"lr": 1}).lr == 1.0  # int accepted for a float field


@pytest.mark.parametrize(
    "bad, word",
    [
        ({"n_step": 0}, "--n-step"),  # each field named as its flag
        ({"gamma": 1.5}, "--gamma"),
        ({"supervised": "hinge"}, "--supervised"),
        ({"demo_per_batch": 33}, "--demo-per-batch"),
        ({"explore_eps": -0.1}, "--explore-eps"),
    ],
)
def test_bad_values_rejected(bad, word):
    with pytest.raises(ValueError, match=word):
        Config().replace(**bad)


def test_bad_json_and_names():
    with pytest.raises(ValueError, match="unknown config fields: nope"):
        Config.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="n_step must be int"):
        Config.from_dict({"n_step": "10"})
    with pytest.raises(ValueError, match="unknown preset 'dqn'"):
        preset("dqn")


def test_every_field_has_help_and_train_help_shows_it():
    from click.testing import CliRunner

    from cli import main
    from dqfd.config import field_help

    helps = field_help()
    names = [f.name for f in dataclasses.fields(Config)]
    assert sorted(helps) == sorted(names) and all(helps.values())
    assert helps["lambda_nstep"].startswith("l1: weight of J_n")
    out = CliRunner().invoke(main, ["train", "--help"], terminal_width=200).output
    assert "--n-step INTEGER" in out and "n of the n-step return  [dqfd default: 10]" in out
