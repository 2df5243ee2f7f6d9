"""The learner: target copies on schedule, double DQN wiring, weights, acting, state dicts."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from dqfd.agent import Agent, FrameStack, state_shape
from dqfd.config import Config


def hand_batch(b: int = 8, d: int = 4, seed: int = 0, weights=None) -> SimpleNamespace:
    """A minibatch with the fields of dqfd.replay.Batch, made by hand."""
    rng = np.random.default_rng(seed)
    obs = lambda: rng.normal(size=(b, d)).astype(np.float32)  # noqa: E731
    return SimpleNamespace(
        obs=obs(), next_obs=obs(), n_next_obs=obs(),
        actions=rng.integers(0, 2, b).astype(np.int64),
        rewards=rng.normal(size=b).astype(np.float32),
        discounts=np.full(b, 0.99, np.float32), n_returns=rng.normal(size=b).astype(np.float32),
        n_discounts=np.full(b, 0.99**10, np.float32), is_demo=np.arange(b) % 2 == 0,
        weights=np.ones(b, np.float32) if weights is None else np.asarray(weights, np.float32),
        indices=np.arange(b, dtype=np.int64),
    )  # fmt: skip


def agent(**kw) -> Agent:
    return Agent(Config().replace(lr=1e-2, **{"precision": "fp32", **kw}), (4,), 2)


def same(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(
        torch.equal(x, y)
        for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True)
    )


def test_target_network_updates_on_schedule():
    ag = agent(target_update=3)
    assert same(ag.online, ag.target)
    history = []
    for i in range(7):
        ag.update(hand_batch(seed=i))
        history.append(same(ag.online, ag.target))
    assert history == [False, False, True, False, False, True, False]
    assert ag.updates == 7


def test_double_dqn_wiring_online_argmax_target_value():
    ag = agent(lambda_nstep=0.0, lambda_supervised=0.0, lambda_l2=0.0)
    with torch.no_grad():  # make the target net differ from the online net
        for p in ag.target.parameters():
            p.add_(torch.randn_like(p))
    b = hand_batch()
    x = ag.loss_inputs(b)
    nxt = torch.from_numpy(b.next_obs)
    on, tg = ag.online(nxt), ag.target(nxt)
    torch.testing.assert_close(x.next_online, on.detach())
    torch.testing.assert_close(x.next_target, tg.detach())
    q = ag.online(torch.from_numpy(b.obs))
    y = torch.from_numpy(b.rewards) + 0.99 * tg.gather(1, on.argmax(1, keepdim=True)).squeeze(1)
    delta = y - q.gather(1, torch.from_numpy(b.actions)[:, None]).squeeze(1)
    td, parts = ag.update(b)
    np.testing.assert_allclose(td, delta.abs().detach().numpy(), rtol=1e-5, atol=1e-6)
    expect = torch.nn.functional.huber_loss(delta, torch.zeros_like(delta)).item()
    assert parts["total"] == pytest.approx(expect, rel=1e-5)


def test_zero_importance_weights_leave_network_unchanged():
    ag = agent(lambda_l2=0.0)
    before = [p.detach().clone() for p in ag.online.parameters()]
    ag.update(hand_batch(weights=np.zeros(8)))
    assert all(torch.equal(a, p) for a, p in zip(before, ag.online.parameters(), strict=True))
    ag.update(hand_batch(weights=np.r_[1.0, np.zeros(7)]))
    assert not all(torch.equal(a, p) for a, p in zip(before, ag.online.parameters(), strict=True))


def test_imitation_config_skips_td_and_returns_zero_priorities():
    ag = agent(lambda_dq=0.0, lambda_nstep=0.0, supervised="cross_entropy")
    td, parts = ag.update(hand_batch())
    q_summary = {"q_max", "greedy", "agree"}  # every update's, whatever its losses
    assert td.tolist() == [0.0] * 8 and set(parts) - q_summary == {"supervised", "total"}


def test_frame_stack_repeats_reset_frame():
    fs = FrameStack(4)
    f = [np.full((84, 84), i, np.uint8) for i in range(3)]
    assert fs.reset(f[0])[:, 0, 0].tolist() == [0, 0, 0, 0]
    fs.push(f[1])
    assert fs.push(f[2])[:, 0, 0].tolist() == [0, 0, 1, 2]
    assert fs.reset(f[2])[:, 0, 0].tolist() == [2, 2, 2, 2]
    assert FrameStack(4).reset(np.ones(3, np.float32)).shape == (3,)
    assert state_shape((84, 84), 4) == (4, 84, 84) and state_shape((3,), 4) == (3,)


def test_epsilon_greedy():
    ag = agent()
    s = np.ones(4, np.float32)
    greedy = int(np.argmax(ag.q_values(s)))
    assert all(ag.act(s, 0.0) == greedy for _ in range(20))
    acts = np.array([ag.act(s, 1.0) for _ in range(2000)])
    assert abs(acts.mean() - 0.5) < 0.05
    acts = np.array([ag.act(s, 0.2) for _ in range(2000)])
    assert abs((acts != greedy).mean() - 0.1) < 0.03  # half the random draws hit greedy


def test_state_dict_round_trip_continues_identically():
    a, b = agent(), agent(seed=5)
    a.update(hand_batch(seed=1))
    b.load_state_dict(a.state_dict())
    for i in range(3):
        a.update(hand_batch(seed=10 + i))
        b.update(hand_batch(seed=10 + i))
    assert same(a.online, b.online) and same(a.target, b.target)
    assert a.act(np.zeros(4, np.float32), 1.0) == b.act(np.zeros(4, np.float32), 1.0)


def test_l2_term_reaches_adam_as_its_exact_gradient():
    """Adam's weight_decay = 2 * l3 adds exactly the gradient of l3 * ||theta||^2: Adam's first
    moment after one step is (1 - beta1) times autograd's gradient of the loss with the term."""
    from dqfd.loss import dqfd_loss

    ag = agent(lambda_l2=0.05)
    b = hand_batch(seed=3)
    params = list(ag.online.parameters())
    theta = [p.detach().clone() for p in params]
    ref = dqfd_loss(ag.loss_inputs(b), ag.cfg, params)  # the L2 term inside the graph
    grads = torch.autograd.grad(ref.loss, params)
    ag.update(b)
    beta1 = ag.optimizer.defaults["betas"][0]
    moments = [ag.optimizer.state[p]["exp_avg"] / (1 - beta1) for p in params]
    for m, g in zip(moments, grads, strict=True):
        torch.testing.assert_close(m, g, rtol=1e-4, atol=1e-7)
    # and it is really there: without it the moments are those of the loss alone
    ag0 = agent(lambda_l2=0.0)
    ag0.update(b)
    for m, p, t in zip(moments, ag0.online.parameters(), theta, strict=True):
        m0 = ag0.optimizer.state[p]["exp_avg"] / (1 - beta1)
        torch.testing.assert_close(m - m0, 0.1 * t, rtol=1e-4, atol=1e-7)
    now = sum(float((p.detach() ** 2).sum()) for p in params)  # by hand, after the step
    assert ag.l2_norm() == pytest.approx(now, rel=1e-5)
