"""Speed and memory of `dqfd inspect`'s work (validate + summarize) on a large demo file, as
`dqfd inspect --quick` (no frames read) and as plain `dqfd inspect` (every chunk read and its
checksum verified), against the baseline of loading every episode into memory.

    .venv/bin/python -m benchmarks.bench_inspect --episodes 100 --steps 2500

`--small N` times many small episodes instead: N one-step episodes, `dqfd inspect --quick`
(the whole command, tables printed) and its validate + summarize, in this tree and, with
`--baseline DIR` (a copy of an older tree, e.g. `git archive <commit> | tar -x -C DIR`), in
that one, alternating, in the same run, each tree on the file its own writer makes of the
same episodes (format version 4 here, 3 in a tree before it); CPU seconds (user + system)
are the figure, as they move less than wall time with the load of a shared machine.

    .venv/bin/python -m benchmarks.bench_inspect --small 5000 --baseline /tmp/before
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.machine import describe

REPO = Path(__file__).resolve().parents[1]

MAKE = r"""
import sys
import numpy as np
from datasets.env import EnvSettings
from datasets.format import Episode
from datasets.writer import DemoWriter

path, episodes, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rng = np.random.default_rng(0)
t = np.arange(steps + 1)
obs = np.zeros((steps + 1, 84, 84), np.uint8)  # a bar moving over a still background
obs[:, 70:74, :] = 90
for k in range(steps + 1):
    obs[k, 20:30, (3 * k) % 76 : (3 * k) % 76 + 8] = 200
writer = DemoWriter(path, EnvSettings(game="breakout"))
for i in range(episodes):
    writer.write(Episode(
        observations=np.roll(obs, i, axis=0), actions=rng.integers(0, 18, steps).astype(np.int32),
        rewards=rng.integers(0, 2, steps).astype(np.float32),
        terminations=np.r_[np.zeros(steps - 1, bool), True], truncations=np.zeros(steps, bool),
        lives=np.zeros(steps, np.int32), seed=i, source="policy:bench", end_reason="game_over"))
"""

INSPECT = r"""
import sys
from datasets.reader import DemoFile
from datasets.summary import summarize
from datasets.validate import validate
with DemoFile(sys.argv[1], strict=False) as demos:
    try:  # --quick: a version 4 file from its index (a tree before version 4 has no quick=)
        report = validate(demos, quick=True) if sys.argv[2] == "quick" else None
    except TypeError:
        report = None
    report = report or validate(demos, frames=sys.argv[2] == "full")
    summary = summarize(demos, report)
assert report.ok, report.problems[:3]
import resource
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

LOAD_ALL = r"""
import sys
from datasets.reader import DemoFile
with DemoFile(sys.argv[1]) as demos:
    episodes = [demos.load(i) for i in range(len(demos))]
import resource
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def cpu_run(cwd: Path, argv: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + system) of one child process run in `cwd`."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=cwd, check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, "PYTHONPATH": str(cwd)})  # fmt: skip
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def small_episodes(n: int, baseline: Path | None, rounds: int) -> None:
    """`dqfd inspect --quick` on n one-step episodes, here and in `baseline`, alternating."""
    import statistics

    trees = {"this tree": REPO, **({"baseline": baseline} if baseline else {})}
    with tempfile.TemporaryDirectory() as tmp:
        # each tree inspects the file its own writer makes of the same episodes (a tree before
        # format version 4 cannot read a version 4 file)
        paths = {tree: Path(tmp) / f"small-{k}.h5" for k, tree in enumerate(trees)}
        for tree, where in trees.items():
            seconds, _ = run(MAKE, str(paths[tree]), str(n), "1", cwd=where)
            size = paths[tree].stat().st_size / 2**20
            print(f"file ({tree}): {n} episodes x 1 step, {size:.0f} MB (written in "
                  f"{seconds:.1f} s)")  # fmt: skip
        jobs = {
            "dqfd inspect --quick": [sys.executable, "-m", "cli", "inspect", "--quick"],
            "validate + summarize, --quick": [sys.executable, "-c", INSPECT],
        }
        last = {"dqfd inspect --quick": [], "validate + summarize, --quick": ["quick"]}
        times: dict[tuple[str, str], list[tuple[float, float]]] = {}
        for _ in range(rounds):
            for job, argv in jobs.items():
                for tree, where in trees.items():
                    full = [*argv, str(paths[tree]), *last[job]]
                    times.setdefault((job, tree), []).append(cpu_run(where, full))
    for job in jobs:
        cells = []
        for tree in trees:
            wall = statistics.median(w for w, _ in times[(job, tree)])
            cpu = statistics.median(c for _, c in times[(job, tree)])
            cells.append(f"{tree} {cpu:6.2f} s CPU ({wall:6.2f} s wall)")
        line = f"{job:30s}: " + "; ".join(cells)
        if baseline:
            base = statistics.median(c for _, c in times[(job, "baseline")])
            here = statistics.median(c for _, c in times[(job, "this tree")])
            line += f"; baseline / this tree: {base / here:.1f}x CPU"
        print(line)
    print(f"medians of {rounds} rounds")


def run(code: str, *args: str, cwd: Path = REPO) -> tuple[float, float]:
    """Seconds and peak resident MB (the child prints its own) of `python -c code args`, run
    in the tree `cwd`."""
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=cwd, check=True, capture_output=True, text=True,
        env={**os.environ, "PYTHONPATH": str(cwd)},
    ).stdout
    seconds = time.perf_counter() - t0
    lines = out.split()
    return seconds, (int(lines[-1]) / 1024 if lines else float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--steps", type=int, default=2500)
    ap.add_argument("--small", type=int, help="N one-step episodes, --quick only (see above)")
    ap.add_argument("--baseline", type=Path, help="an older tree to time beside this one")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    print(describe())
    if args.small:
        small_episodes(args.small, args.baseline, args.rounds)
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "large.h5"
        seconds, _ = run(MAKE, str(path), str(args.episodes), str(args.steps))
        size = path.stat().st_size / 2**20
        frames_mb = args.episodes * (args.steps + 1) * 84 * 84 / 2**20
        print(
            f"file: {args.episodes} episodes x {args.steps} steps, {size:.0f} MB on disk, "
            f"{frames_mb:.0f} MB of frames uncompressed (written in {seconds:.1f} s)"
        )
        t_quick, m_quick = run(INSPECT, str(path), "quick")
        t_full, m_full = run(INSPECT, str(path), "full")
        t_load, m_load = run(LOAD_ALL, str(path))
    print(f"validate + summarize, --quick : {t_quick:6.2f} s, peak {m_quick:7.0f} MB")
    print(f"validate + summarize, all     : {t_full:6.2f} s, peak {m_full:7.0f} MB")
    print(f"load every episode            : {t_load:6.2f} s, peak {m_load:7.0f} MB  (baseline)")
    print(
        f"ratio (baseline / inspect --quick): time {t_load / t_quick:.1f}x, memory "
        f"{m_load / m_quick:.1f}x; (baseline / inspect, every chunk): time "
        f"{t_load / t_full:.1f}x, memory {m_load / m_full:.1f}x"
    )


if __name__ == "__main__":
    main()
