"""The DQfD learner: online and target networks, Adam, one update per minibatch, and acting."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from dqfd.config import Config
from dqfd.loss import LossInputs, LossOutput, dqfd_loss, l2_penalty
from dqfd.network import build_network, prepare_input
from dqfd.precision import DTYPES, ComputeCopy


class FrameStack:
    """The agent's acting-time state: the last `stack` frames, the reset frame repeated.

    Vector observations (1-D) are not stacked: the state is the observation itself.
    """

    def __init__(self, stack: int):
        self.stack = stack
        self._frames: np.ndarray | None = None

    def reset(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.ndim == 1:
            self._frames = frame.copy()
        else:
            self._frames = np.repeat(frame[None], self.stack, axis=0)
        return self._frames

    def push(self, frame: np.ndarray) -> np.ndarray:
        if self._frames is None:
            raise RuntimeError("FrameStack.push before reset")
        frame = np.asarray(frame)
        if frame.ndim == 1:
            self._frames = frame.copy()
        else:
            self._frames = np.concatenate([self._frames[1:], frame[None]], axis=0)
        return self._frames

    @property
    def state(self) -> np.ndarray:
        if self._frames is None:
            raise RuntimeError("FrameStack.state before reset")
        return self._frames


def state_shape(obs_shape: tuple[int, ...], frame_stack: int) -> tuple[int, ...]:
    """Shape of one network input: frames are stacked, vectors are not."""
    return (frame_stack, *obs_shape) if len(obs_shape) == 2 else tuple(obs_shape)


class Agent:
    """Online and target Q-networks with Adam; `update(batch)` is one DQfD gradient step.

    `batch` is a `dqfd.replay.Batch` (numpy arrays). The target network is a hard copy of
    the online one, refreshed every `cfg.target_update` updates.

    Precision (`cfg.precision`, fp32 or bf16: the caller resolves `auto` with
    `dqfd.precision.resolve_precision`, as `dqfd.train.train` does once for a run):
    `online` and `target` always hold float32 master weights, which Adam (moments included)
    updates and checkpoints save. In bf16 the forward and backward passes run on bfloat16
    compute copies of them (`work`, `work_target`, see `dqfd.precision.ComputeCopy`): frames go
    uint8 -> bf16 once, the bf16 gradients are copied into the masters' float32 `.grad`, and
    after each step the masters are cast back into the copies. Q-values, targets, the loss,
    importance weights and TD errors are float32 in both precisions.

    The L2 term l3 * ||theta||^2 is applied by Adam: `weight_decay = 2 * l3` adds 2 * l3 *
    theta to each gradient (torch's Adam, not AdamW, so exactly the gradient of that term) in
    the same fused pass over the weights. Its value is `l2_norm()`, read when logging.
    """

    def __init__(
        self,
        cfg: Config,
        state_shape: tuple[int, ...],
        n_actions: int,
        device: str | torch.device = "cpu",
    ):
        self.cfg = cfg
        self.device = torch.device(device)
        self.n_actions = int(n_actions)
        self.state_shape = tuple(state_shape)
        self.frames = len(self.state_shape) == 3
        if cfg.precision not in DTYPES:
            raise ValueError(
                f"Agent computes in a resolved precision ({', '.join(DTYPES)}), not "
                f"{cfg.precision!r}: resolve it first (dqfd.precision.resolve_precision)"
            )
        self.precision = cfg.precision
        self.dtype = DTYPES[self.precision]
        torch.manual_seed(cfg.seed)
        self.online = build_network(
            self.state_shape, self.n_actions, cfg.dueling, cfg.mlp_hidden, cfg.mlp_layers,
            cfg.init,
        ).to(self.device)
        self.memory_format = (
            torch.channels_last if cfg.channels_last and self.frames else torch.contiguous_format
        )
        self.online.to(memory_format=self.memory_format)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.copies: tuple[ComputeCopy, ComputeCopy] | None = None
        if self.dtype == torch.float32:
            self.work, self.work_target = self.online, self.target
        else:
            self.copies = (ComputeCopy(self.online), ComputeCopy(self.target))
            self.work, self.work_target = self.copies[0].net, self.copies[1].net
        # what uint8 frames are divided by on the way in (1 where the copy folded it in)
        self.input_divisor = float(getattr(self.work, "input_divisor", 1.0))
        self.optimizer = make_adam(
            self.online.parameters(), cfg.lr, cfg.adam_eps, weight_decay=2.0 * cfg.lambda_l2
        )
        self.updates = 0
        self.rng = np.random.default_rng([cfg.seed, 1])  # exploration draws
        self.needs_td = cfg.lambda_dq > 0 or cfg.lambda_nstep > 0

    # --- learning --------------------------------------------------------------------------
    def _states(self, arrays: list[np.ndarray]) -> torch.Tensor:
        """Stack state arrays into one tensor on the device in the compute dtype (and memory
        format), uint8 -> float in one pass."""
        block = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
        t = torch.from_numpy(block)
        if self.device.type == "cuda":
            t = t.pin_memory()
        t = t.to(self.device, non_blocking=True)
        if not self.frames:
            return t.to(self.dtype)
        t = prepare_input(t, self.dtype, self.input_divisor)
        return t.contiguous(memory_format=self.memory_format)

    def forward_passes(self, batch: Any) -> dict[str, torch.Tensor | None]:
        """Q(s) with gradients, and the next states' online and target values without, all
        float32: the `q` and `*_online` / `*_target` fields of `LossInputs`."""
        b = len(batch.actions)
        if not self.needs_td:
            q = self.work(self._states([batch.obs])).float()
            return {"q": q, "next_online": None, "next_target": None,
                    "n_next_online": None, "n_next_target": None}  # fmt: skip
        stacked = getattr(batch, "stacked", None)
        parts = [batch.obs, batch.next_obs, batch.n_next_obs] if stacked is None else [stacked]
        states = self._states(parts)
        q = self.work(states[:b]).float()
        with torch.no_grad():
            nxt = states[b:]
            q_on = self.work(nxt).float()
            q_tg = self.work_target(nxt).float()
        return {"q": q, "next_online": q_on[:b], "next_target": q_tg[:b],
                "n_next_online": q_on[b:], "n_next_target": q_tg[b:]}  # fmt: skip

    def loss_inputs(self, batch: Any) -> LossInputs:
        """The forward passes and the minibatch's columns as tensors on the device."""
        dev = self.device

        def col(a: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
            return torch.as_tensor(a, dtype=dtype).to(dev, non_blocking=True)

        return LossInputs(
            actions=col(batch.actions, torch.int64),
            rewards=col(batch.rewards, torch.float32),
            discounts=col(batch.discounts, torch.float32),
            n_returns=col(batch.n_returns, torch.float32),
            n_discounts=col(batch.n_discounts, torch.float32),
            is_demo=col(batch.is_demo, torch.bool),
            weights=col(batch.weights, torch.float32),
            **self.forward_passes(batch),
        )

    def backward(self, batch: Any) -> LossOutput:
        """Gradients of the minibatch loss (J without the L2 term, which Adam adds) on `batch`
        in the online (master) net's float32 `.grad`."""
        x = self.loss_inputs(batch)
        out = dqfd_loss(x, self.cfg)
        out.parts.update(q_summary(x.q.detach(), x.actions, x.is_demo))
        self.work.zero_grad(set_to_none=True)
        out.loss.backward()
        if self.copies is not None:
            self.copies[0].push_grads()
        return out

    def update(self, batch: Any) -> tuple[np.ndarray, dict[str, torch.Tensor]]:
        """One gradient step on `batch`; returns per-sample |TD error| (for the priorities) and
        the minibatch loss parts as 0-d tensors (read them when logging, not every update)."""
        out = self.backward(batch)
        if self.cfg.grad_clip > 0:  # clips the minibatch loss's gradient; L2 is added after
            torch.nn.utils.clip_grad_norm_(self.online.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        if self.copies is not None:
            self.copies[0].pull()
        self.updates += 1
        if self.updates % self.cfg.target_update == 0:
            self.sync_target()
        return out.td_errors.cpu().numpy(), out.parts

    @torch.no_grad()
    def l2_norm(self) -> float:
        """||theta||^2 over the online net's weights and biases (the J_L2 of the loss)."""
        return float(l2_penalty(self.online.parameters()))

    def sync_target(self) -> None:
        """Hard copy of the online weights into the target network."""
        self.target.load_state_dict(self.online.state_dict())
        if self.copies is not None:
            self.copies[1].pull()

    # --- acting ----------------------------------------------------------------------------
    @torch.no_grad()
    def q_values(self, state: np.ndarray) -> np.ndarray:
        """Online Q(state, .) for one state, in the learner's precision."""
        x = self._states([np.asarray(state)[None]])
        return self.work(x)[0].float().cpu().numpy()

    def act(self, state: np.ndarray, eps: float) -> int:
        """Epsilon-greedy action; one uniform draw per call (plus one when exploring)."""
        if self.rng.random() < eps:
            return int(self.rng.integers(self.n_actions))
        return int(np.argmax(self.q_values(state)))

    # --- checkpoints -----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.online.load_state_dict(d["online"])
        self.target.load_state_dict(d["target"])
        # a copy: torch's Adam would otherwise share moment tensors with the source
        self.optimizer.load_state_dict(copy.deepcopy(d["optimizer"]))
        if self.copies is not None:
            for c in self.copies:
                c.pull()
        self.updates = int(d["updates"])
        self.rng.bit_generator.state = d["rng"]


def q_summary(
    q: torch.Tensor, actions: torch.Tensor, is_demo: torch.Tensor
) -> dict[str, torch.Tensor]:
    """What the minibatch's Q-values say, as tensors a log window sums: `q_max`, the mean over
    the states of max_a Q(s, a); `greedy`, how many states have each greedy action; `agree`,
    how many demo states have the demonstrated action as their greedy one."""
    greedy = q.argmax(dim=1)
    return {
        "q_max": q.max(dim=1).values.mean(),
        "greedy": torch.bincount(greedy, minlength=q.shape[1]),
        "agree": ((greedy == actions) & is_demo).sum(),
    }


def make_adam(
    params: Any, lr: float, eps: float, weight_decay: float = 0.0
) -> torch.optim.Optimizer:
    """Adam with torch's fused kernel (one pass over the weights instead of several; measured
    in benchmarks/bench_learner.py), else the foreach implementation of the same algorithm."""
    params = list(params)
    kw = dict(lr=lr, eps=eps, weight_decay=weight_decay)
    try:
        return torch.optim.Adam(params, fused=True, **kw)
    except (RuntimeError, ValueError):  # pragma: no cover - devices without a fused Adam
        return torch.optim.Adam(params, foreach=True, **kw)
