"""Checkpointing the replay buffer: arrays as tensors (what dqfd saves) vs pickled numpy arrays.

A checkpoint holds the whole buffer. torch.save pickles a numpy array through copies of its
bytes (protocol 2 also stores bytes as latin-1 text, 1.5x their size for random frames), while
it writes a tensor's memory as it is; `dqfd.train` therefore saves the buffer's arrays as
tensors that share their memory (`as_tensors`) and loads them memory-mapped. Each method
runs in its own process on a buffer of `--transitions` synthetic 84x84 Atari transitions, so
each peak of resident memory is its own.

    python -m benchmarks.bench_checkpoint                       # 200,000 transitions (1.4 GB)
    python -m benchmarks.bench_checkpoint --transitions 50000
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.bench_replay import fill, rss_bytes
from benchmarks.machine import describe
from dqfd.checkpoint import as_arrays, as_tensors
from dqfd.replay import PrioritizedReplay
from dqfd.train import read_checkpoint

REPO = Path(__file__).resolve().parents[1]
# what torch's restricted unpickler needs to rebuild pickled numpy arrays (the baseline only)
NUMPY_GLOBALS = [np._core.multiarray._reconstruct, np.ndarray, np.dtype,
                 *{type(np.dtype(t)) for t in (np.uint8, np.int32, np.int64, np.float32,
                                               np.float64, np.bool_)}]  # fmt: skip

METHODS = {
    "pickled arrays": "torch.save of the state with numpy arrays, torch.load",
    "tensors (dqfd)": "arrays as tensors sharing memory, torch.load(mmap=True)",
}


def peak_rss() -> int:
    """High-water mark of this process's resident memory, bytes (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def filled_replay(n: int, seed: int) -> PrioritizedReplay:
    pool = np.random.default_rng(seed).integers(0, 256, (512, 84, 84), dtype=np.uint8)
    replay = PrioritizedReplay(n, (84, 84), np.uint8, 4, n_step=10, alpha=0.4, seed=seed)
    fill(replay, pool, n, 2000, seed)
    return replay


def worker(method: str, n: int, seed: int, path: Path) -> dict:
    """Save and load one buffer with `method`; the figures as a dict."""
    replay = filled_replay(n, seed)
    state = replay.state_dict()
    before = max(peak_rss(), rss_bytes())
    t0 = time.perf_counter()
    data = {"format": "dqfd-checkpoint", "replay": state}
    if method == "tensors (dqfd)":
        data["replay"] = as_tensors(state)
    torch.save(data, path)
    save_s = time.perf_counter() - t0
    save_peak = peak_rss()
    t0 = time.perf_counter()
    if method == "tensors (dqfd)":
        replay.load_state_dict(as_arrays(read_checkpoint(path)["replay"]))
    else:
        # the baseline's pickled arrays: numpy's reconstructors allowed, as a reader of such
        # files would have to (dqfd's own files need none)
        with torch.serialization.safe_globals(NUMPY_GLOBALS):
            replay.load_state_dict(torch.load(path, weights_only=True)["replay"])
    load_s = time.perf_counter() - t0
    return {
        "buffer_bytes": replay.nbytes,
        "save_s": save_s,
        "file_bytes": path.stat().st_size,
        "save_growth": max(0, save_peak - before),
        "load_s": load_s,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--transitions", type=int, default=200_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--worker", choices=list(METHODS), help=argparse.SUPPRESS)
    p.add_argument("--path", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.transitions < 100:
        p.error("--transitions must be at least 100")
    if args.worker:
        print(json.dumps(worker(args.worker, args.transitions, args.seed, args.path)))
        return 0

    print(f"machine: {describe(f'torch {torch.__version__}')}")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for method in METHODS:
            cmd = [sys.executable, "-m", "benchmarks.bench_checkpoint", "--worker", method]
            cmd += ["--path", f"{tmp}/ck.pt", "--transitions", str(args.transitions)]
            cmd += ["--seed", str(args.seed)]
            print(f"  {method} ...", file=sys.stderr, flush=True)
            out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=True).stdout
            results[method] = json.loads(out.strip().splitlines()[-1])
    buf = results["tensors (dqfd)"]["buffer_bytes"]
    print(f"buffer: {args.transitions:,} Atari transitions, {buf / 1e9:.2f} GB of arrays")
    print()
    print("| method | save (s) | file (GB) | file / buffer | memory growth while saving (GB) "
          "| load (s) |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    for method, r in results.items():
        print(
            f"| {method}: {METHODS[method]} | {r['save_s']:.1f} | {r['file_bytes'] / 1e9:.2f} | "
            f"{r['file_bytes'] / buf:.2f} | {r['save_growth'] / 1e9:.2f} | {r['load_s']:.1f} |"
        )
    old, new = results["pickled arrays"], results["tensors (dqfd)"]
    print()
    print(
        f"headline: saving as tensors takes {old['save_s'] / new['save_s']:.1f}x less time, "
        f"{old['file_bytes'] / new['file_bytes']:.2f}x less disk and "
        f"{new['save_growth'] / 1e9:.2f} GB extra memory instead of "
        f"{old['save_growth'] / 1e9:.2f} GB; loading is {old['load_s'] / new['load_s']:.1f}x faster"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
