"""Prioritized sample + priority update of stacked Atari transitions: dqfd's replay vs cpprb.

Both buffers are filled with the same synthetic 84x84 frames in the same episodes, then each
runs `--iters` rounds of "sample a batch, update its priorities", timed one round at a time.
Our batch holds obs, next_obs and n_next_obs (stacks of 4) plus n-step targets; cpprb's
PrioritizedReplayBuffer (next_of="obs", stack_compress="obs") returns obs and next_obs only,
it has no way to return a third stack from the same storage, so the comparison favours cpprb.
Both are dominated by copying frames: ours copies 9 per sample (s_t and s_{t+1} share 3),
cpprb 8 (two separate stacks of 4); the "floor" rows time only those copies. One core's
memory bandwidth bounds that copy, so ours is timed with each `--gather-threads` count
(threads that split the copy); cpprb copies on one thread.
Memory per transition is every array's bytes divided by the capacity (ours), and the growth
of the process's resident memory while filling, divided by the capacity (both).

    python -m benchmarks.bench_replay                 # 1,000,000 transitions, ~7 GB each
    python -m benchmarks.bench_replay --capacity 100000
"""

from __future__ import annotations

import argparse
import gc
import importlib.metadata
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from benchmarks.machine import describe
from dqfd.replay import PrioritizedReplay

FRAME = (84, 84)
FRAME_BYTES = FRAME[0] * FRAME[1]
STACK = 4


def rss_bytes() -> int:
    """Resident memory of this process (Linux), 0 when unknown."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def episodes(capacity: int, mean_len: int, seed: int) -> Iterator[tuple[np.ndarray, bool]]:
    """(frame ids 0..L, terminated) of synthetic episodes whose steps total `capacity`."""
    rng = np.random.default_rng(seed)
    left, start = capacity, 0
    while left > 0:
        n = int(min(left, rng.integers(mean_len // 2, mean_len * 3 // 2 + 1)))
        yield start + np.arange(n + 1), bool(rng.random() < 0.7)
        left -= n
        start += n + 1


def fill(
    replay: PrioritizedReplay, pool: np.ndarray, n: int, mean_len: int, seed: int, what: str = ""
) -> None:
    """Add `n` transitions of synthetic episodes (frames from `pool`, random actions) one
    `add()` at a time, with a progress line when `what` names the job."""
    rng = np.random.default_rng(seed)
    progress = Progress(what, n) if what else None
    done = 0
    for ids, terminated in episodes(n, mean_len, seed):
        frames = pool[ids % len(pool)]
        replay.begin_episode(frames[0])
        steps = len(ids) - 1
        actions = rng.integers(0, 18, steps)
        for t in range(steps):
            end = t == steps - 1
            replay.add(
                int(actions[t]), 0.5, frames[t + 1], end and terminated, end and not terminated
            )
        done += steps
        if progress is not None:
            progress(done)


class Progress:
    """A one-line progress counter on stderr."""

    def __init__(self, what: str, total: int):
        self.what, self.total, self.shown, self.t0 = what, total, -1, time.perf_counter()

    def __call__(self, done: int) -> None:
        pct = 100 * done // self.total
        if pct != self.shown and (pct % 5 == 0 or done == self.total):
            self.shown = pct
            rate = done / max(time.perf_counter() - self.t0, 1e-9)
            print(f"\r  {self.what}: {pct:3d}% ({rate:,.0f} steps/s)", end="", file=sys.stderr)
            if done == self.total:
                print(file=sys.stderr)


def time_rounds(step: Callable[[], None], iters: int, warmup: int) -> np.ndarray:
    """Seconds per call of `step`, one measurement per call."""
    for _ in range(warmup):
        step()
    out = np.empty(iters)
    for i in range(iters):
        t0 = time.perf_counter()
        step()
        out[i] = time.perf_counter() - t0
    return out


def bench_ours(args, pool: np.ndarray) -> dict:
    rss0 = rss_bytes()
    replay = PrioritizedReplay(
        args.capacity, FRAME, np.uint8, STACK, n_step=10, alpha=0.4, backend=args.backend
    )
    t0 = time.perf_counter()
    fill(replay, pool, args.capacity, args.episode_length, args.seed, "filling dqfd replay")
    fill_s = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    rss = rss_bytes() - rss0
    slots = np.arange(replay.tree.size)
    replay.update_priorities(slots, rng.exponential(size=slots.size))  # non-uniform priorities
    td = rng.exponential(size=args.batch)

    def step() -> None:
        batch = replay.sample(args.batch, beta=0.6)
        replay.update_priorities(batch.indices, td)

    times, floors = {}, {}
    for k in args.gather_threads:
        replay.gather_threads = k
        times[k] = time_rounds(step, args.iters, args.warmup)
    # Floors: only copying frames from the same storage at fresh random places. Our batch
    # copies 2 * STACK + 1 per sample (s_t and s_{t+1} share STACK - 1 frames, plus the n-step
    # stack); cpprb copies obs and next_obs as two separate stacks, 2 * STACK frames. cpprb's
    # copy is timed on one thread (numpy's take, as cpprb copies); ours with each thread count.
    floors = {}
    for per, threads in [(2 * STACK, 1)] + [(2 * STACK + 1, k) for k in args.gather_threads]:
        replay.gather_threads = threads
        starts = rng.integers(0, args.capacity - per, (args.iters + args.warmup, args.batch))
        rows = iter(starts[:, :, None] + np.arange(per))
        copy = lambda: replay._copy_frames(next(rows).ravel())  # noqa: B023, E731
        floors[per, threads] = time_rounds(copy, args.iters, args.warmup)
    return {
        "times": times,
        "floors": floors,
        "fill_s": fill_s,
        "bytes": replay.nbytes,
        "rss": rss,
        "len": len(replay),
    }


def bench_cpprb(args, pool: np.ndarray) -> dict | None:
    try:
        import cpprb
    except ImportError:
        print("cpprb is not installed (pip install cpprb): no baseline", file=sys.stderr)
        return None
    rss0 = rss_bytes()
    env = {
        "obs": {"shape": (*FRAME, STACK), "dtype": np.uint8},
        "act": {"dtype": np.int64},
        "rew": {},
        "done": {},
    }
    rb = cpprb.PrioritizedReplayBuffer(
        args.capacity, env, alpha=0.4, next_of="obs", stack_compress="obs"
    )
    progress = Progress("filling cpprb", args.capacity)
    done = 0
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    for ids, terminated in episodes(args.capacity, args.episode_length, args.seed):
        frames = pool[ids % len(pool)]
        n = len(ids) - 1
        padded = np.concatenate([np.repeat(frames[:1], STACK - 1, axis=0), frames])
        stacks = np.lib.stride_tricks.sliding_window_view(padded, STACK, axis=0)  # (n+1,84,84,4)
        dones = np.zeros(n)
        dones[-1] = float(terminated)
        rb.add(
            obs=stacks[:n],
            next_obs=stacks[1:],
            act=rng.integers(0, 18, n),
            rew=np.full(n, 0.5),
            done=dones,
        )
        rb.on_episode_end()
        done += n
        progress(done)
    fill_s = time.perf_counter() - t0
    rss = rss_bytes() - rss0
    n = rb.get_stored_size()
    rb.update_priorities(np.arange(n), rng.exponential(size=n))
    td = rng.exponential(size=args.batch)

    def step() -> None:
        batch = rb.sample(args.batch, beta=0.6)
        rb.update_priorities(batch["indexes"], td)

    times = time_rounds(step, args.iters, args.warmup)
    version = importlib.metadata.version("cpprb")
    return {"times": times, "fill_s": fill_s, "rss": rss, "len": n, "version": version}


def report(args, ours: dict, theirs: dict | None) -> list[str]:
    cap = args.capacity
    us = 1e6
    rows = [
        "| | dqfd replay | cpprb | dqfd / cpprb |",
        "|---|---:|---:|---:|",
    ]

    def row(name: str, a: float, b: float | None, fmt: str) -> None:
        if b is None:
            rows.append(f"| {name} | {a:{fmt}} | - | - |")
        else:
            ratio = f"{a / b:.2f}" if b > 0 else "-"
            rows.append(f"| {name} | {a:{fmt}} | {b:{fmt}} | {ratio} |")

    tt = None if theirs is None else theirs["times"] * us
    for k, times in ours["times"].items():
        ot = times * us
        threads = f"{k} gather thread" + ("s" if k > 1 else "")
        for name, stat in (
            ("median", np.median),
            ("mean", np.mean),
            ("90th percentile", lambda a: np.percentile(a, 90)),
        ):
            b = None if tt is None else stat(tt)
            row(f"sample + update, {threads}, {name} (us)", stat(ot), b, ".0f")
    f_theirs = np.median(ours["floors"][2 * STACK, 1]) * us
    for k in ours["times"]:
        f_ours = np.median(ours["floors"][2 * STACK + 1, k]) * us
        rows.append(
            f"| floor: only the frame copy ({2 * STACK + 1} / {2 * STACK} frames per sample; "
            f"ours on {k} thread(s), cpprb's on 1), median (us) | {f_ours:.0f} | "
            f"{f_theirs:.0f} | {f_ours / f_theirs:.2f} |"
        )
    row("fill (s)", ours["fill_s"], None if theirs is None else theirs["fill_s"], ".1f")
    row("resident memory growth / capacity (B)", ours["rss"] / cap,
        None if theirs is None else theirs["rss"] / cap, ".0f")  # fmt: skip
    rows.append(f"| array bytes / capacity (B) | {ours['bytes'] / cap:.0f} | - | - |")
    rows.append(
        f"| array bytes / capacity, in 84x84 frames ({FRAME_BYTES} B) | "
        f"{ours['bytes'] / cap / FRAME_BYTES:.4f} | - | - |"
    )
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--capacity", type=int, default=1_000_000, help="agent transitions")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--iters", type=int, default=3000, help="timed sample+update rounds")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--episode-length", type=int, default=2000, help="mean synthetic length")
    p.add_argument("--backend", default="auto", choices=["auto", "numba", "numpy"])
    p.add_argument(
        "--gather-threads",
        default="1,2",
        type=lambda v: [int(x) for x in v.split(",")],
        help="comma-separated thread counts for our frame copy (numba backend)",
    )
    p.add_argument("--no-cpprb", action="store_true", help="skip the baseline")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.capacity < 100:
        p.error("--capacity must be at least 100")

    print(f"machine: {describe()}")
    versions = [f"numpy {np.__version__}"]
    try:
        import numba

        versions.append(f"numba {numba.__version__}")
    except ImportError:
        pass
    pool = np.random.default_rng(args.seed).integers(0, 256, (4096, *FRAME), dtype=np.uint8)
    ours = bench_ours(args, pool)
    gc.collect()  # one buffer in memory at a time
    theirs = None if args.no_cpprb else bench_cpprb(args, pool)
    gc.collect()
    if theirs is not None:
        versions.append(f"cpprb {theirs['version']}")
    print(
        f"capacity {args.capacity:,} agent transitions (held: dqfd {ours['len']:,}"
        + ("" if theirs is None else f", cpprb {theirs['len']:,}")
        + f"), batch {args.batch}, {args.iters} timed rounds, backend "
        f"{PrioritizedReplay(100, (1,), np.float32, 1, 1, backend=args.backend).backend}; "
        + ", ".join(versions)
    )
    print()
    print("\n".join(report(args, ours, theirs)))
    print()
    per = ours["bytes"] / args.capacity
    print(
        f"memory bar (<= 7200 B per transition): {per:.0f} B -> {'PASS' if per <= 7200 else 'FAIL'}"
    )
    if theirs is not None:
        for k, times in ours["times"].items():
            ratio = np.median(times) / np.median(theirs["times"])
            verdict = "PASS" if ratio <= 0.5 else "FAIL"
            floor = np.median(ours["floors"][2 * STACK + 1, k]) / np.median(theirs["times"])
            print(
                f"speed bar (<= 0.5 x cpprb, medians), {k} gather thread(s): {ratio:.2f} -> "
                f"{verdict}; the frame copy alone is {floor:.2f} x cpprb's sample + update"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
