"""Every string-valued option has one tuple of values (dqfd.config.FIELD_KINDS), each value is
handled by the code that dispatches on it, and any other value raises there instead of taking
one of the branches."""

from __future__ import annotations

import math

import pytest
import torch

from dqfd.config import (
    FIELD_KINDS,
    FIELD_TYPES,
    INITS,
    PRECISIONS,
    SUPERVISED_KINDS,
    TD_KINDS,
    Config,
    flag,
)
from dqfd.loss import LossInputs, dqfd_loss, supervised_loss, td_loss
from dqfd.memory import BYTES_PER_VALUE, batch_bytes
from dqfd.network import build_network, initialize, resolve_init
from dqfd.precision import resolve_precision

torch.set_num_threads(1)
CPU = torch.device("cpu")
FREE_TEXT = {"game"}  # the one string field with no fixed set of values


def unchecked(cfg: Config, **values: object) -> Config:
    """`cfg` with `values` set past Config's validation (as a bug elsewhere could)."""
    for name, value in values.items():
        object.__setattr__(cfg, name, value)
    return cfg


def only(**lambdas: float) -> Config:
    base = {"lambda_dq": 0.0, "lambda_nstep": 0.0, "lambda_supervised": 0.0, "lambda_l2": 0.0}
    return Config().replace(**{**base, **lambdas})


def td_batch() -> LossInputs:
    """Two samples whose 1-step TD errors are 0.5 and 2 (Q = 0, reward, no bootstrap)."""
    z = torch.zeros(2)
    return LossInputs(
        q=torch.zeros(2, 1, requires_grad=True), actions=torch.tensor([0, 0]),
        rewards=torch.tensor([0.5, 2.0]), discounts=z, n_returns=torch.tensor([0.5, 2.0]),
        n_discounts=z, is_demo=torch.ones(2, dtype=torch.bool), weights=torch.ones(2),
        next_online=torch.zeros(2, 1), next_target=torch.zeros(2, 1),
        n_next_online=torch.zeros(2, 1), n_next_target=torch.zeros(2, 1),
    )  # fmt: skip


def demo_batch() -> LossInputs:
    """One demo sample, Q = (1, 0), demonstrated action 1."""
    z = torch.zeros(1)
    return LossInputs(
        q=torch.tensor([[1.0, 0.0]], requires_grad=True), actions=torch.tensor([1]),
        rewards=z, discounts=z, n_returns=z, n_discounts=z,
        is_demo=torch.ones(1, dtype=torch.bool), weights=torch.ones(1),
    )  # fmt: skip


def test_every_string_field_but_the_game_has_its_tuple_and_config_checks_it():
    strings = {name for name, kind in FIELD_TYPES.items() if kind is str}
    assert set(FIELD_KINDS) == strings - FREE_TEXT
    for name, kinds in FIELD_KINDS.items():
        assert getattr(Config(), name) in kinds  # the default is one of them
        for value in kinds:
            assert getattr(Config().replace(**{name: value}), name) == value
        with pytest.raises(ValueError, match=f"{flag(name)} must be one of {', '.join(kinds)}"):
            Config().replace(**{name: "nonsense"})


# --- every value is handled --------------------------------------------------------------
@pytest.mark.parametrize("kind", TD_KINDS)
def test_every_td_kind_computes_its_loss(kind: str) -> None:
    # Huber (delta 1) of 0.5 and 2: 0.125 and 1.5; the square: 0.25 and 4
    per_sample = {"huber": [0.125, 1.5], "mse": [0.25, 4.0]}[kind]
    assert td_loss(torch.tensor([0.5, 2.0]), kind).tolist() == pytest.approx(per_sample)
    for lambdas in ({"lambda_dq": 1.0}, {"lambda_nstep": 1.0}):
        out = dqfd_loss(td_batch(), only(**lambdas).replace(td_loss=kind))
        assert out.loss.item() == pytest.approx(sum(per_sample) / 2)
        assert out.td_errors.tolist() == pytest.approx([0.5, 2.0])


@pytest.mark.parametrize("kind", SUPERVISED_KINDS)
def test_every_supervised_kind_computes_its_loss(kind: str) -> None:
    # margin 0.8: max(1 + 0.8, 0) - 0; cross-entropy: -log softmax(1, 0)[1] = log(1 + e)
    want = {"margin": 1.8, "cross_entropy": math.log(1 + math.e)}[kind]
    x = demo_batch()
    assert supervised_loss(x.q, x.actions, kind, 0.8).tolist() == pytest.approx([want])
    out = dqfd_loss(x, only(lambda_supervised=1.0).replace(supervised=kind))
    assert out.loss.item() == pytest.approx(want)
    out.loss.backward()
    assert torch.isfinite(x.q.grad).all() and x.q.grad.abs().sum() > 0


@pytest.mark.parametrize("init", INITS)
def test_every_init_builds_both_networks(init: str) -> None:
    for shape, frames in (((4, 84, 84), True), ((4,), False)):
        chosen = resolve_init(init, frames)
        assert chosen in ("he", "torch") and (init == "auto" or chosen == init)
        torch.manual_seed(0)
        net = build_network(shape, 3, init=init)
        first = net.torso[0]
        assert (torch.count_nonzero(first.bias) == 0) == (chosen == "he")  # He zeroes biases
        q = net(torch.zeros(2, *shape, dtype=torch.uint8 if frames else torch.float32))
        assert q.shape == (2, 3) and torch.isfinite(q).all()
    assert resolve_init("auto", True) == "he" and resolve_init("auto", False) == "torch"


@pytest.mark.parametrize("name", PRECISIONS)
def test_every_precision_resolves_and_prices_its_batch(name: str) -> None:
    for frames in (True, False):
        chosen, why = resolve_precision(name, CPU, frames)
        assert chosen in ("fp32", "bf16") and why
        if name != "auto":
            assert chosen == name
    per_value = {"auto": 5, "fp32": 5, "bf16": 3}[name]  # auto: the larger of the two
    assert batch_bytes(Config(precision=name, batch_size=2), 10) == 2 * 3 * 10 * per_value
    assert set(BYTES_PER_VALUE) == set(PRECISIONS) - {"auto"}


# --- any other value raises where it is dispatched on ------------------------------------
def test_an_unknown_td_loss_raises_in_the_loss():
    with pytest.raises(ValueError, match="unknown td_loss 'l1'; known: huber, mse"):
        td_loss(torch.tensor([0.5]), "l1")
    for lambdas in ({"lambda_dq": 1.0}, {"lambda_nstep": 1.0}):
        cfg = unchecked(only(**lambdas), td_loss="l1")
        with pytest.raises(ValueError, match="unknown td_loss 'l1'"):
            dqfd_loss(td_batch(), cfg)


def test_an_unknown_supervised_kind_raises_in_the_loss():
    x = demo_batch()
    with pytest.raises(ValueError, match="unknown supervised 'hinge'; known: margin, cross"):
        supervised_loss(x.q, x.actions, "hinge", 0.8)
    with pytest.raises(ValueError, match="unknown supervised 'hinge'"):
        dqfd_loss(x, unchecked(only(lambda_supervised=1.0), supervised="hinge"))


def test_an_unknown_init_raises_in_the_network():
    with pytest.raises(ValueError, match="unknown init 'xavier'; known: auto, he, torch"):
        resolve_init("xavier", True)
    for shape in ((4, 84, 84), (4,)):
        with pytest.raises(ValueError, match="unknown init 'xavier'"):
            build_network(shape, 3, init="xavier")
    net = build_network((4,), 3)
    with pytest.raises(ValueError, match="unknown init 'xavier'"):
        initialize(net, "xavier")
    with pytest.raises(ValueError, match="resolve it first"):
        initialize(net, "auto")  # auto depends on the network: resolve_init says which


def test_an_unknown_precision_raises_where_it_is_resolved_and_priced():
    for frames in (True, False):
        with pytest.raises(ValueError, match="unknown precision 'fp16'; known: auto, fp32"):
            resolve_precision("fp16", CPU, frames)
    with pytest.raises(ValueError, match="unknown precision 'fp16'"):
        batch_bytes(unchecked(Config(), precision="fp16"), 10)


def test_the_replay_check_counts_every_slot_of_a_full_buffer(monkeypatch):
    import dqfd.memory as memory

    cfg = Config().replace(replay_capacity=1_000_000)
    per_slot = 84 * 84 + memory.REPLAY_SLOT_OVERHEAD  # a frame, its record and tree leaves
    need = (1_000_000 + 500) * per_slot
    monkeypatch.setattr(memory, "total_memory", lambda: need)
    memory.check_replay_memory(cfg, 84 * 84, 500)  # exactly fits
    monkeypatch.setattr(memory, "total_memory", lambda: need - 1)
    with pytest.raises(ValueError, match=r"--replay-capacity 1000000: the replay buffer needs "
                                         r"7.093 GB when full"):  # fmt: skip
        memory.check_replay_memory(cfg, 84 * 84, 500)
    monkeypatch.setattr(memory, "total_memory", lambda: None)  # unknown: not refused
    memory.check_replay_memory(cfg, 84 * 84, 500)
