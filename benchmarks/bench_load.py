"""Loading a demo file of 75,000 Atari transitions into the replay buffer: seconds, transitions/s;
and what the Fletcher-32 checksums of format version 2, the CRC-32 digests of version 3 and the
episode index of version 4 cost when reading and verifying it.

    .venv/bin/python -m benchmarks.bench_load [--transitions 75000] [--rounds 3]

The file is made once (cached in $XDG_CACHE_HOME/dqfd-bench or ~/.cache/dqfd-bench) from the
real Breakout frames of data/sample_demos.h5, its episodes written again and again through
`DemoWriter` until the count is reached (the last one cut short), four times: as format
version 4 (the index too), 3 (checksums and digests), 2 (checksums) and 1 (none), the same
episodes. Timed on the version 4 file, as the trainer does it
(`dqfd.train.load_demos` then `PrioritizedReplay.add_demos`):

  read       every episode read into memory (h5py, gzip-decompressed)
  add        those episodes into the replay buffer (frames stored once, priorities set)
  total      read + add

The baseline, measured in the same run: h5py reading every episode's observations dataset
into numpy, nothing else (the decompression floor any loader pays). Then, on both files:
`dqfd inspect`'s validation reading every chunk (the default) and with --quick (no frames),
and the trainer's read, each as the ratio of every version to the one before it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import describe
from datasets.env import log_reward
from datasets.format import FORMAT_VERSION, READABLE_VERSIONS
from datasets.format import VERSION_ADDS as ADDS
from datasets.reader import DemoFile
from datasets.writer import DemoWriter

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample_demos.h5"
VERSIONS = READABLE_VERSIONS


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dqfd-bench"


def cut(ep, n: int):  # noqa: ANN001, ANN201 - an Episode in, an Episode out
    """The first `n` steps of an episode, ended by the player (truncated, as
    `EpisodeBuilder.finish("player")` marks it)."""
    truncations = np.zeros(n, dtype=ep.truncations.dtype)
    truncations[-1] = True
    return dataclasses.replace(
        ep,
        observations=ep.observations[: n + 1],
        actions=ep.actions[:n],
        rewards=ep.rewards[:n],
        terminations=np.zeros(n, dtype=ep.terminations.dtype),
        truncations=truncations,
        lives=ep.lives[:n],
        end_reason="player",
        rgb=None,
    )


def make_file(path: Path, transitions: int, version: int = FORMAT_VERSION) -> Path:
    """Write `transitions` steps of the sample's episodes (repeated) into `path` once, as
    format `version`."""
    if path.exists():
        with DemoFile(path) as f:
            if f.num_transitions == transitions and f.version == version:
                return path
        path.unlink()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)
    with DemoFile(SAMPLE) as f:
        settings = f.settings
        source = [f.load(i) for i in range(len(f))]
    writer = DemoWriter(tmp, settings, version=version)
    done, k = 0, 0
    while done < transitions:
        ep = source[k % len(source)]
        if done + ep.length > transitions:
            ep = cut(ep, transitions - done)
        writer.write(ep)
        done += ep.length
        k += 1
        print(f"\r  making {path.name}: {done:,}/{transitions:,} transitions", end="",
              file=sys.stderr)  # fmt: skip
    print(file=sys.stderr)
    writer.close()
    os.replace(tmp, path)
    return path


def time_floor(path: Path) -> float:
    """Seconds to read every episode's observations with bare h5py."""
    import h5py

    t = time.perf_counter()
    with h5py.File(path, "r") as h:
        for name in h:
            if name.startswith("episode_"):
                h[name]["observations"][()]
    return time.perf_counter() - t


def time_validate(path: Path, frames: bool = False, quick: bool = False) -> float:
    """Seconds of `dqfd inspect`'s validation: every chunk (frames=True) or --quick."""
    from datasets.validate import validate

    t = time.perf_counter()
    report = validate(path, frames=frames, quick=quick)
    dt = time.perf_counter() - t
    assert report.ok, report.problems[:3]
    return dt


def time_read(path: Path) -> float:
    """Seconds of the trainer's read (`load_demos`: quick validation, then every episode)."""
    from dqfd.train import load_demos

    t = time.perf_counter()
    load_demos(path)
    return time.perf_counter() - t


def time_load(path: Path, capacity: int) -> tuple[float, float, int]:
    """Seconds to read the file, seconds to add it to a replay buffer, transitions."""
    from dqfd.replay import PrioritizedReplay
    from dqfd.train import load_demos

    t0 = time.perf_counter()
    _, episodes = load_demos(path)
    t1 = time.perf_counter()
    obs_shape = episodes[0].observations.shape[1:]
    replay = PrioritizedReplay(capacity, obs_shape, np.dtype(np.uint8), frame_stack=4, n_step=10)
    replay.add_demos(episodes, reward_fn=log_reward)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, replay.num_demo


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--transitions", type=int, default=75_000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--capacity", type=int, default=1_000_000, help="agent ring of the buffer")
    args = ap.parse_args(argv)
    if args.transitions < 1 or args.rounds < 1 or args.capacity < 1:
        print("Error: --transitions, --rounds and --capacity must be >= 1", file=sys.stderr)
        return 1
    if not SAMPLE.exists():
        print(f"Error: {SAMPLE}: the bundled sample is missing", file=sys.stderr)
        return 1
    files = {
        v: make_file(cache_dir() / f"breakout_{args.transitions}_fmt{v}.h5", args.transitions, v)
        for v in VERSIONS[::-1]
    }
    path = files[FORMAT_VERSION]
    size = path.stat().st_size
    print(f"machine: {describe()}")
    print(
        f"file: {path} ({size / 1e6:.1f} MB, {args.transitions:,} transitions of Breakout); "
        f"buffer capacity {args.capacity:,} agent transitions; median of {args.rounds}"
    )
    floor, read, add = [], [], []
    n = 0
    for r in range(args.rounds):
        floor.append(time_floor(path))
        a, b, n = time_load(path, args.capacity)
        read.append(a)
        add.append(b)
        print(f"  round {r + 1}/{args.rounds}: read {a:.2f} s, add {b:.2f} s", file=sys.stderr)
    f_, r_, a_ = (float(np.median(x)) for x in (floor, read, add))
    total = float(np.median(np.add(read, add)))
    print()
    print("| step | seconds | transitions/s | seconds / h5py floor |")
    print("|---|---:|---:|---:|")
    for name, s in (("h5py floor (observations only)", f_), ("read (load_demos)", r_),
                    ("add (add_demos)", a_), ("total", total)):  # fmt: skip
        print(f"| {name} | {s:.2f} | {n / s:,.0f} | {s / f_:.2f}x |")
    print()
    print(f"headline: {n:,} demo transitions into the buffer in {total:.2f} s "
          f"({n / total:,.0f} transitions/s) = {total / f_:.2f}x the h5py floor")  # fmt: skip
    version_cost(files, args.rounds)
    return 0


def version_cost(files: dict[int, Path], rounds: int) -> None:
    """Reading and verifying the same episodes as every format version (1: no checksums, 2:
    Fletcher-32, 3: and CRC-32 digests, 4: and the episode index), alternating the files so all
    see the same machine load."""
    timers = {
        "validate, every chunk (dqfd inspect)": lambda p: time_validate(p, frames=True),
        "validate, no frames (dqfd inspect --quick)": lambda p: time_validate(p, quick=True),
        "read every episode (load_demos)": time_read,
    }
    times: dict[tuple[str, int], list[float]] = {}
    for r in range(rounds):
        for name, timer in timers.items():
            for version, p in files.items():
                times.setdefault((name, version), []).append(timer(p))
        print(f"  version round {r + 1}/{rounds} done", file=sys.stderr)
    sizes = ", ".join(f"version {v} {files[v].stat().st_size / 1e6:.1f} MB" for v in VERSIONS)
    print()
    print(f"Format versions {', '.join(f'{v} ({w})' for v, w in ADDS.items())}, the same "
          f"episodes: {sizes}; median of {rounds}")  # fmt: skip
    print()
    steps = [(b, b - 1) for b in VERSIONS[1:]]
    print("| step | " + " | ".join(f"version {v}, s" for v in VERSIONS) + " | "
          + " | ".join(f"{b} / {a}" for b, a in steps) + " |")  # fmt: skip
    print("|---|" + "---:|" * (len(VERSIONS) + len(steps)))
    ratios: dict[int, list[float]] = {b: [] for b, _ in steps}
    for name in timers:
        t = {v: float(np.median(times[(name, v)])) for v in VERSIONS}
        for b, a in steps:
            ratios[b].append(t[b] / t[a])
        print(f"| {name} | " + " | ".join(f"{t[v]:.2f}" for v in VERSIONS) + " | "
              + " | ".join(f"{t[b] / t[a]:.3f}x" for b, a in steps) + " |")  # fmt: skip
    print()
    costs = "; ".join(f"{ADDS[b]} {min(r) - 1:+.1%} to {max(r) - 1:+.1%} (version {b} / {b - 1})"
                      for b, r in ratios.items())  # fmt: skip
    first = np.median(times[(next(iter(timers)), FORMAT_VERSION)])
    print(f"headline: on reading, {costs}; dqfd inspect verifies "
          f"{files[FORMAT_VERSION].name} in {first:.2f} s")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
