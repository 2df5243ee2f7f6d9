"""What `--augment shift` costs an update: sample + update with and without the shift, same run.

    .venv/bin/python -m benchmarks.bench_augment [--iters 60] [--warmup 5] [--precision auto]

The replay holds the sample demos' frames (benchmarks.bench_learner.make_replay); the learner
is the run's (`Agent.update`, the precision `auto` resolves to here, one torch thread unless
--threads). Three variants run interleaved, round by round, medians reported, so a busy
machine slows them alike:

  plain     replay.sample(32) + Agent.update: an update as `--augment none` makes it
  shift     the same with dqfd.augment.shift_batch between them: `--augment shift`
  shift alone   shift_batch on the sampled batch (no update)

Bar (issue 28): the shift costs under 5% of an update (shift alone / plain < 0.05; the
difference of the two updates is printed too, but on a loaded machine it is noise).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from benchmarks.bench_learner import make_replay
from benchmarks.machine import describe
from dqfd.agent import Agent
from dqfd.augment import shift_batch, shift_reference
from dqfd.config import Config
from dqfd.precision import resolve_precision

BAR = 0.05


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--precision", default="auto")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    precision, _ = resolve_precision(args.precision, torch.device("cpu"), frames=True)
    rb, source = make_replay()
    agent = Agent(Config(precision=precision), (4, 84, 84), 18)
    rng = np.random.default_rng(0)
    batch = rb.sample(32, 0.6)
    aug = shift_batch(batch, np.random.default_rng(0))  # compiles the border loop
    assert np.array_equal(aug.obs, shift_reference(batch.obs, _offsets(32)))

    def plain() -> None:
        agent.update(rb.sample(32, 0.6))

    def shift() -> None:
        agent.update(shift_batch(rb.sample(32, 0.6), rng))

    def alone() -> None:
        shift_batch(batch, rng)

    variants = {"plain": plain, "shift": shift, "shift alone": alone}
    times: dict[str, list[float]] = {k: [] for k in variants}
    for i in range(args.warmup + args.iters):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            fn()
            if i >= args.warmup:
                times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"machine: {describe(f'torch {torch.__version__}', f'{args.threads} torch threads')}")
    print(f"{source}; precision {precision}; {args.iters} interleaved rounds, median\n")
    print("| variant | ms | x plain |")
    print("|---|---:|---:|")
    for name, t in med.items():
        print(f"| {name} | {t * 1e3:.3f} | {t / med['plain']:.3f} |")
    alone = med["shift alone"] / med["plain"]  # what the shift adds (the learner then skips
    # the copy that stacks s, s' and s_n, so an update with it costs at most this much more)
    extra = med["shift"] / med["plain"] - 1
    verdict = "PASS" if alone < BAR else "FAIL"
    print(
        f"\nheadline: the shift takes {med['shift alone'] * 1e3:.2f} ms = {alone:.1%} of the "
        f"{med['plain'] * 1e3:.1f} ms update ({verdict} the {BAR:.0%} bar); an update with it "
        f"took {extra:+.1%} against one without (medians of interleaved rounds)"
    )


def _offsets(n: int) -> np.ndarray:
    """The offsets shift_batch drew for obs from the generator seeded 0."""
    from dqfd.augment import draw_offsets

    return draw_offsets(np.random.default_rng(0), 3 * n)[:n]


if __name__ == "__main__":
    main()
