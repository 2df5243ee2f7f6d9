"""Learner updates/s: the full DQfD update in fp32 and bf16 against bare network passes, same run.

    .venv/bin/python -m benchmarks.bench_learner [--iters 30] [--threads 2] [--device cpu]

One minibatch of 32 stacked Atari states (from data/sample_demos.h5 through the prioritized
replay when it exists, else random frames) is used by every variant. All Atari variants use
channels_last (the default). The DQfD variants are `Agent.update(batch)`: 1-step and n-step
double DQN, margin, L2, target schedule, per-sample weights and TD errors back to numpy:

  fp32 as filed   fp32 with foreach Adam: the update when the speed issue was filed (baseline)
  fp32 autocast   the same under torch.autocast(bfloat16) around the forward passes (what
                  `--bf16` did when the issue was filed)
  fp32            `--precision fp32` now (fused Adam)
  bf16            `--precision bf16` (and `auto` on CPUs with AMX/AVX512-BF16): bf16 copies of
                  the weights for the passes, float32 master weights, fused Adam
  bf16 joint forward  the same with one online forward over [s; s'; s_n] with gradients (the
                  next-state rows detached) instead of two calls: an alternative, not shipped

and the bare variants are the same network work with a trivial loss, nothing else:

  bare-4 fp32     uint8 frames cast (not scaled), forward of Q(s) on 32 states, backward, the
                  three no-grad forwards a double-DQN update cannot avoid (online and target on
                  s_t+1 and s_t+n, one call of 64 states each), and a fused Adam step: the
                  network work of an update
  bare-4 bf16     the same on a network cast to bfloat16 (weights, activations and Adam in bf16:
                  no master weights, no float32 output layers)
  passes bf16     bare-4 bf16 without the Adam step

Variants run interleaved, round by round, and the median time per update is reported, so a
busy machine slows all of them alike; the process CPU time per update is reported beside the
wall time (use --threads 1 on a shared machine: idle threads spin and inflate it).
Bars (issue 10): bf16 >= 3.0 x fp32-as-filed updates/s, and bf16 >= 0.85 x bare-4 bf16.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.machine import describe
from dqfd.agent import Agent
from dqfd.config import Config
from dqfd.precision import bf16_support

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_demos.h5"


def machine() -> str:
    return describe(f"torch {torch.__version__}", f"{torch.get_num_threads()} torch threads")


def make_batch(batch_size: int) -> tuple[object, str]:
    """One minibatch of `make_replay`'s buffer, and where its frames came from."""
    rb, source = make_replay()
    return rb.sample(batch_size, 0.6), source


def make_replay() -> tuple[object, str]:
    """A prioritized replay of Atari frames (the sample demos, else random frames), and where
    its frames came from."""
    from dqfd.replay import PrioritizedReplay

    rb = PrioritizedReplay(1000, (84, 84), np.dtype(np.uint8), 4, 10, 0.99, 0.4, seed=0)
    if SAMPLE.exists():
        from dqfd.train import load_demos

        _, episodes = load_demos(SAMPLE)
        source = f"{SAMPLE.name} through PrioritizedReplay"
    else:
        from datasets.format import Episode

        rng = np.random.default_rng(0)
        n = 500
        episodes = [
            Episode(
                observations=rng.integers(0, 256, (n + 1, 84, 84), dtype=np.uint8),
                actions=rng.integers(0, 18, n).astype(np.int32),
                rewards=np.zeros(n, np.float32),
                terminations=np.r_[np.zeros(n - 1, bool), True],
                truncations=np.zeros(n, bool),
                lives=np.zeros(n, np.int32),
                seed=0,
                source="policy:random",
                end_reason="game_over",
            )
        ]
        source = "random frames through PrioritizedReplay"
    rb.add_demos(episodes)
    return rb, source


class AutocastAgent(Agent):
    """The fp32 learner with its forward passes under bf16 autocast (the old `--bf16`)."""

    def forward_passes(self, batch: object) -> dict[str, torch.Tensor]:
        with torch.autocast(self.device.type, dtype=torch.bfloat16):
            return super().forward_passes(batch)


class JointForwardAgent(Agent):
    """The learner with one online forward over [s; s'; s_n] (the next-state rows detached)
    in place of a forward on s with gradients and one on [s'; s_n] without."""

    def forward_passes(self, batch: object) -> dict[str, torch.Tensor]:
        b = len(batch.actions)
        states = self._states([batch.obs, batch.next_obs, batch.n_next_obs])
        q_all = self.work(states).float()
        with torch.no_grad():
            q_tg = self.work_target(states[b:]).float()
        nxt = q_all[b:].detach()
        return {"q": q_all[:b], "next_online": nxt[:b], "next_target": q_tg[:b],
                "n_next_online": nxt[b:], "n_next_target": q_tg[b:]}  # fmt: skip


def as_filed(agent: Agent) -> Agent:
    """`agent` with the foreach Adam the learner used when the speed issue was filed."""
    agent.optimizer = torch.optim.Adam(
        agent.online.parameters(), lr=agent.cfg.lr, eps=agent.cfg.adam_eps, foreach=True
    )
    return agent


class Bare:
    """The network work of an update with a trivial loss: forward+backward on B, no-grad
    online and target forwards on 2B, and (optionally) a fused Adam step on its own weights."""

    def __init__(self, agent: Agent, dtype: torch.dtype, optimizer: bool):
        self.agent = agent
        self.net = copy.deepcopy(agent.online).to(dtype)
        self.target = copy.deepcopy(self.net).requires_grad_(False)
        self.dtype = dtype
        self.opt = torch.optim.Adam(self.net.parameters(), fused=True) if optimizer else None

    def __call__(self, batch: object) -> None:
        b = len(batch.actions)
        block = np.concatenate([batch.obs, batch.next_obs, batch.n_next_obs])
        # the cheapest conversion (no scaling: its values do not matter to the timing)
        x = torch.from_numpy(block).to(self.agent.device).to(self.dtype)
        x = x.contiguous(memory_format=torch.channels_last)
        q = self.net(x[:b])
        with torch.no_grad():
            self.net(x[b:])
            self.target(x[b:])
        self.net.zero_grad(set_to_none=True)
        q.float().mean().backward()
        if self.opt is not None:
            self.opt.step()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    batch, source = make_batch(args.batch)

    def agent(precision: str, cls: type[Agent] = Agent) -> Agent:
        return cls(Config().replace(precision=precision), (4, 84, 84), 18, dev)

    fp32_bare_agent = agent("fp32")
    variants = {
        "fp32 as filed": as_filed(agent("fp32")).update,
        "fp32 autocast": as_filed(agent("fp32", AutocastAgent)).update,
        "fp32": agent("fp32").update,
        "bf16": agent("bf16").update,
        "bf16 joint forward": agent("bf16", JointForwardAgent).update,
        "bare-4 fp32": Bare(fp32_bare_agent, torch.float32, True),
        "bare-4 bf16": Bare(fp32_bare_agent, torch.bfloat16, True),
        "passes bf16": Bare(fp32_bare_agent, torch.bfloat16, False),
    }

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    times: dict[str, list[float]] = {k: [] for k in variants}
    cpu: dict[str, list[float]] = {k: [] for k in variants}
    for i in range(args.warmup + args.iters):
        for name, fn in variants.items():
            sync()
            t0, c0 = time.perf_counter(), time.process_time()
            fn(batch)
            sync()
            if i >= args.warmup:
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
    med = {k: statistics.median(v) for k, v in times.items()}
    cmed = {k: statistics.median(v) for k, v in cpu.items()}
    base = "fp32 as filed"

    print(f"machine: {machine()}, device {dev}; bf16 units: {bf16_support(dev)[1]}")
    print(f"batch: {args.batch} states of 4x84x84 uint8 ({source}); {args.iters} rounds, median")
    print()
    print("| variant | wall ms / update | updates/s | x fp32 as filed | CPU ms / update |")
    print("|---|---:|---:|---:|---:|")
    for name, t in med.items():
        print(
            f"| {name} | {t * 1e3:.1f} | {1 / t:.1f} | {med[base] / t:.2f} "
            f"| {cmed[name] * 1e3:.1f} |"
        )
    print()
    speedup = med[base] / med["bf16"]
    vs_bare = med["bare-4 bf16"] / med["bf16"]
    vs_passes = med["passes bf16"] / med["bf16"]
    fp32_bare = med["bare-4 fp32"] / med["fp32"]
    print(
        f"bf16 update: {1 / med['bf16']:.1f} updates/s = {speedup:.2f} x fp32 as filed "
        f"({'meets' if speedup >= 3.0 else 'MISSES'} the 3.0 bar) and {vs_bare:.2f} x bare-4 bf16 "
        f"({'meets' if vs_bare >= 0.85 else 'MISSES'} the 0.85 bar); {vs_passes:.2f} x the bf16 "
        "passes alone (no optimizer step)"
    )
    print(
        f"fp32 update (fused Adam): {1 / med['fp32']:.1f} updates/s = "
        f"{med[base] / med['fp32']:.2f} x as filed, {fp32_bare:.2f} x bare-4 fp32; autocast as "
        f"filed: {med[base] / med['fp32 autocast']:.2f} x"
    )


if __name__ == "__main__":
    main()
