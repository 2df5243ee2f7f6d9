"""`dqfd train` end to end: pre-training updates/s and interaction steps/s of the whole process,
in fp32 and the default precision, against the sum of the loop's parts measured in this run.

    .venv/bin/python -m benchmarks.bench_train [--threads 2] [--rounds 2]

Each rate comes from two `dqfd train` processes on data/sample_demos.h5 (Breakout) that differ
only in length (--pretrain-updates A vs B with --steps 0; --steps A vs B with no pre-training),
timed as whole processes: (B - A) / (time_B - time_A), so start-up (imports, loading the demos,
the first checkpoint) cancels. The median over rounds is reported.

The parts are timed in this process, with the same thread count, on the same demos:
  env step   `make_env` on Breakout, uniformly random actions, resets included
  act        `Agent.act` on one stacked state (the epsilon-greedy forward)
  sample     a prioritized sample of 32 and its priority update (`PrioritizedReplay`)
  update     `Agent.update` on that batch
1 / (env step + act + sample + update) is what a loop with no overhead of its own would do.
Bar (issue 10): interaction steps/s >= 0.85 x that.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.machine import describe
from datasets.env import log_reward, make_env
from dqfd.agent import Agent, FrameStack
from dqfd.config import Config
from dqfd.precision import resolve_precision
from dqfd.replay import PrioritizedReplay
from dqfd.train import load_demos

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample_demos.h5"
CAPACITY = 100_000  # agent transitions: the paper's 1M would only cost memory here


def dqfd_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("dqfd")
    return [str(exe)] if exe.exists() else [sys.executable, str(REPO / "cli.py")]


def timed_run(args: list[str], out: Path) -> float:
    """Wall seconds of one `dqfd train` process."""
    cmd = [*dqfd_cmd(), "train", "--demos", str(SAMPLE), "--out", str(out), "--quiet",
           "--device", "cpu", "--replay-capacity", str(CAPACITY), "--checkpoint-every", "0",
           *args]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=dict(os.environ))
    return time.perf_counter() - t0


def process_rate(flag: str, a: int, b: int, extra: list[str], tmp: Path, tag: str) -> float:
    """(b - a) / (time with b - time with a) for `--<flag>` = a and b."""
    other = ["--steps", "0"] if flag == "--pretrain-updates" else ["--pretrain-updates", "0"]
    ta = timed_run([flag, str(a), *other, *extra], tmp / f"{tag}-a")
    tb = timed_run([flag, str(b), *other, *extra], tmp / f"{tag}-b")
    return (b - a) / max(tb - ta, 1e-9)


def median_ms(fn, n: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def parts(precision: str, n: int) -> dict[str, float]:
    """Median ms of each part of one interaction step, in `precision`."""
    settings, episodes = load_demos(SAMPLE)
    env = make_env(settings)
    rng = np.random.default_rng(0)
    env.reset(seed=0)

    def env_step() -> None:
        _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            env.reset()

    t0 = time.perf_counter()
    for _ in range(n * 10):
        env_step()
    env_ms = (time.perf_counter() - t0) / (n * 10) * 1e3  # mean: resets included
    cfg = Config().replace(precision=resolve_precision(precision, torch.device("cpu"))[0])
    rb = PrioritizedReplay(CAPACITY, (84, 84), np.dtype(np.uint8), 4, cfg.n_step, cfg.gamma,
                           cfg.alpha, cfg.eps_demo, cfg.eps_agent, seed=0)  # fmt: skip
    rb.add_demos(episodes, reward_fn=log_reward)
    agent = Agent(cfg, (4, 84, 84), env.action_space.n)
    stack = FrameStack(4)
    stack.reset(episodes[0].observations[0])
    batch = rb.sample(32, 0.6)

    def sample() -> None:
        b = rb.sample(32, 0.6)
        rb.update_priorities(b.indices, np.abs(b.rewards) + 0.1)

    return {
        "env step": env_ms,
        "act": median_ms(lambda: agent.act(stack.state, 0.01), n),
        "sample": median_ms(sample, n),
        "update": median_ms(lambda: agent.update(batch), n),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--updates", type=int, nargs=2, default=(50, 300), metavar=("A", "B"))
    ap.add_argument("--steps", type=int, nargs=2, default=(50, 300), metavar=("A", "B"))
    ap.add_argument("--parts-iters", type=int, default=60)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    auto, why = resolve_precision("auto", torch.device("cpu"))
    print(f"machine: {describe(f'torch {torch.__version__}', f'{args.threads} torch threads')}")
    print(f"demos: {SAMPLE.name} (Breakout); auto precision here: {auto} ({why})")
    print(f"{args.rounds} rounds; rates from runs of {args.updates} updates and {args.steps} steps")
    print()
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, precision in (("fp32", "fp32"), (f"auto ({auto})", "auto")):
            extra = ["--threads", str(args.threads), "--precision", precision]
            pre, inter, part = [], [], []
            for r in range(args.rounds):
                tag = f"{precision}-{r}"
                pre.append(process_rate("--pretrain-updates", *args.updates, extra,
                                        Path(tmp), f"p{tag}"))  # fmt: skip
                inter.append(process_rate("--steps", *args.steps, extra, Path(tmp), f"i{tag}"))
                part.append(parts(precision, args.parts_iters))
            p = {k: statistics.median(x[k] for x in part) for k in part[0]}
            rows[label] = (statistics.median(pre), statistics.median(inter), p)

    print("| precision | pre-training updates/s | interaction steps/s | env step ms | act ms "
          "| sample ms | update ms | 1 / sum of parts (steps/s) | interaction / parts |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for label, (pre, inter, p) in rows.items():
        ideal = 1e3 / sum(p.values())
        print(f"| {label} | {pre:.1f} | {inter:.1f} | {p['env step']:.2f} | {p['act']:.2f} "
              f"| {p['sample']:.2f} | {p['update']:.1f} | {ideal:.1f} | {inter / ideal:.2f} |")
    print()
    fp = rows["fp32"]
    for label, (pre, inter, p) in rows.items():
        ratio = inter / (1e3 / sum(p.values()))
        verdict = "meets" if ratio >= 0.85 else "MISSES"
        hours = 750_000 / pre / 3600
        print(f"{label}: interaction {inter:.1f} steps/s = {ratio:.2f} x 1/(sum of parts) "
              f"({verdict} the 0.85 bar); pre-training {pre:.1f} updates/s = "
              f"{pre / fp[0]:.2f} x fp32; the paper's 750k pre-training updates: {hours:.1f} h")


if __name__ == "__main__":
    main()
