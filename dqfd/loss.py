"""The DQfD loss on one minibatch, from the Q-values the learner computed.

    J(Q) = lambda_dq * J_DQ + lambda_nstep * J_n + lambda_supervised * J_E + lambda_l2 * J_L2

    J_DQ = mean_i w_i * H(r_i + g_i * Q'(s_i+1, argmax_a Q(s_i+1, a)) - Q(s_i, a_i))
    J_n  = mean_i w_i * H(R^n_i + g^m_i * Q'(s_i+m, argmax_a Q(s_i+m, a)) - Q(s_i, a_i))
    J_E  = mean_i w_i * demo_i * (max_a [Q(s_i, a) + l(a_i, a)] - Q(s_i, a_i)),
           l(a_E, a) = margin if a != a_E else 0   (or cross-entropy of softmax Q, for ADET)
    J_L2 = sum over all weights and biases theta of theta^2

H is the Huber loss (delta 1) or the square; Q' is the target network; g_i and g^m_i are
0 after a termination. Importance weights w_i multiply each sample's loss before the mean,
and the TD terms apply to demo and agent samples alike.

The L2 term is lambda_l2 * ||theta||^2, with gradient 2 * lambda_l2 * theta. `dqfd_loss(...,
params)` puts it in the autograd graph; the learner instead passes no params and gives Adam
`weight_decay = 2 * lambda_l2`: torch's Adam (not AdamW) adds weight_decay * theta to each
gradient, the gradient of (weight_decay / 2) ||theta||^2, so 2 * lambda_l2 is exactly this
term, applied inside Adam's one fused pass over the weights (autograd through 3.3M squared
weights costs more than a forward pass of the Atari network).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from dqfd.config import SUPERVISED_KINDS, TD_KINDS, Config

# The names of the loss terms, the one list train.py and runlog.py derive theirs from: the
# minibatch terms (J_DQ, J_n, J_E), the L2 term (J_L2 = ||theta||^2, read from the weights when
# logging) and their weighted total.
BATCH_TERMS = ("dq", "nstep", "supervised")
LOSS_TERMS = ("total", *BATCH_TERMS, "l2")


@dataclass
class LossInputs:
    """Q-values and minibatch columns as tensors (B = batch size, A = actions).

    `q` carries gradients; the `*_online` / `*_target` values of the next states are
    computed without gradients and may be None when no TD loss is used.
    """

    q: torch.Tensor  # (B, A) online Q(s_t, .)
    actions: torch.Tensor  # (B,) int64
    rewards: torch.Tensor  # (B,)
    discounts: torch.Tensor  # (B,) gamma or 0
    n_returns: torch.Tensor  # (B,)
    n_discounts: torch.Tensor  # (B,) gamma^m or 0
    is_demo: torch.Tensor  # (B,) bool
    weights: torch.Tensor  # (B,) importance weights
    next_online: torch.Tensor | None = None  # (B, A) online Q(s_t+1, .)
    next_target: torch.Tensor | None = None  # (B, A) target Q(s_t+1, .)
    n_next_online: torch.Tensor | None = None  # (B, A) online Q(s_t+m, .)
    n_next_target: torch.Tensor | None = None  # (B, A) target Q(s_t+m, .)


@dataclass
class LossOutput:
    loss: torch.Tensor  # scalar, to backpropagate
    td_errors: torch.Tensor  # (B,) |delta| per sample, detached, for the priorities
    parts: dict[str, torch.Tensor]  # detached scalars: total, dq, nstep, supervised, l2


def double_dqn_target(
    returns: torch.Tensor,
    discounts: torch.Tensor,
    next_online: torch.Tensor,
    next_target: torch.Tensor,
) -> torch.Tensor:
    """returns + discounts * Q_target(s', argmax_a Q_online(s', a)), per sample."""
    best = next_online.argmax(dim=1, keepdim=True)
    return returns + discounts * next_target.gather(1, best).squeeze(1)


def margin_loss(q: torch.Tensor, actions: torch.Tensor, margin: float) -> torch.Tensor:
    """Per sample max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E) (linear, >= 0)."""
    bonus = torch.full_like(q, margin)
    bonus.scatter_(1, actions.unsqueeze(1), 0.0)
    q_e = q.gather(1, actions.unsqueeze(1)).squeeze(1)
    return (q + bonus).max(dim=1).values - q_e


def l2_penalty(params: Iterable[torch.Tensor]) -> torch.Tensor:
    """sum of theta^2 over every tensor in `params` (weights and biases)."""
    return torch.stack([p.pow(2).sum() for p in params]).sum()


def td_loss(delta: torch.Tensor, kind: str) -> torch.Tensor:
    """Per sample loss of the TD errors `delta`: `kind` one of TD_KINDS (Huber, delta 1, or
    the square)."""
    match kind:
        case "huber":
            return F.huber_loss(delta, torch.zeros_like(delta), reduction="none", delta=1.0)
        case "mse":
            return delta.pow(2)
    raise ValueError(f"unknown td_loss {kind!r}; known: {', '.join(TD_KINDS)}")


def supervised_loss(
    q: torch.Tensor, actions: torch.Tensor, kind: str, margin: float
) -> torch.Tensor:
    """Per sample supervised loss J_E of the demonstrated `actions`: `kind` one of
    SUPERVISED_KINDS (the large-margin loss, or cross-entropy of softmax Q)."""
    match kind:
        case "margin":
            return margin_loss(q, actions, margin)
        case "cross_entropy":
            return F.cross_entropy(q, actions, reduction="none")
    raise ValueError(f"unknown supervised {kind!r}; known: {', '.join(SUPERVISED_KINDS)}")


def dqfd_loss(
    x: LossInputs, cfg: Config, params: Iterable[torch.Tensor] | None = None
) -> LossOutput:
    """The DQfD loss of the module docstring; with `params` (the online net's) the L2 term
    is part of the returned loss, without it the caller adds it (Adam's weight decay)."""
    q_sa = x.q.gather(1, x.actions.unsqueeze(1)).squeeze(1)
    per_sample = torch.zeros_like(q_sa)
    td_errors = torch.zeros_like(q_sa)
    parts: dict[str, torch.Tensor] = {}
    w = x.weights
    if cfg.lambda_dq > 0:
        assert x.next_online is not None and x.next_target is not None
        y1 = double_dqn_target(x.rewards, x.discounts, x.next_online, x.next_target)
        delta1 = y1 - q_sa
        j_dq = td_loss(delta1, cfg.td_loss)
        per_sample = per_sample + cfg.lambda_dq * j_dq
        td_errors = delta1.detach().abs()
        parts["dq"] = (w * j_dq).mean().detach()
    if cfg.lambda_nstep > 0:
        assert x.n_next_online is not None and x.n_next_target is not None
        yn = double_dqn_target(x.n_returns, x.n_discounts, x.n_next_online, x.n_next_target)
        deltan = yn - q_sa
        j_n = td_loss(deltan, cfg.td_loss)
        per_sample = per_sample + cfg.lambda_nstep * j_n
        if cfg.lambda_dq <= 0:
            td_errors = deltan.detach().abs()
        parts["nstep"] = (w * j_n).mean().detach()
    if cfg.lambda_supervised > 0:
        j_e = supervised_loss(x.q, x.actions, cfg.supervised, cfg.margin)
        j_e = j_e * x.is_demo.to(j_e.dtype)
        per_sample = per_sample + cfg.lambda_supervised * j_e
        parts["supervised"] = (w * j_e).mean().detach()
    loss = (w * per_sample).mean()
    if cfg.lambda_l2 > 0 and params is not None:
        j_l2 = l2_penalty(params)
        loss = loss + cfg.lambda_l2 * j_l2
        parts["l2"] = j_l2.detach()
    parts["total"] = loss.detach()
    return LossOutput(loss=loss, td_errors=td_errors, parts=parts)
