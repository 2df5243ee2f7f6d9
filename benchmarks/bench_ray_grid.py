"""Ray's cost per run: the same small grid through the local process pool and a local Ray instance.

    .venv/bin/python -m benchmarks.bench_ray_grid [--seeds 2] [--jobs 2] [--rounds 2]

The grid: MountainCar-v0 and CartPole-v1 (demos recorded once with the scripted
demonstrators, 2 episodes each) x dqfd and pdd-dqn x `--seeds` seeds, a tiny budget so that
the fixed cost of a run shows. Both ways run `python -m experiments.run` as a user does, with
`--jobs` runs at once; the baseline, measured in the same run, is the local pool. Ray's wall time
includes starting and stopping the local instance (timed alone as well). The two ways
alternate for `--rounds` rounds; the table has each way's fastest round (the machine is shared)
and all rounds. Also checked: both ways give the same done.json scores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.machine import describe

REPO = Path(__file__).resolve().parents[1]

TESTBEDS = (("bmc", "MountainCar-v0", "mountaincar"), ("bcp", "CartPole-v1", "cartpole"))


def write_grid(tmp: Path, seeds: int, pretrain: int, steps: int) -> list[str]:
    paths = []
    for name, game, scripted in TESTBEDS:
        cfg = {"name": name, "title": game, "game": game, "demos": str(tmp / f"{name}.h5"),
               "record": ["--game", game, "--policy", f"scripted:{scripted}", "--headless",
                          "--episodes", "2", "--seed", "0"],
               "presets": ["dqfd", "pdd-dqn"], "seeds": list(range(seeds)),
               "overrides": {"pretrain_updates": pretrain, "steps": steps, "lr": 0.001,
                             "target_update": 50, "replay_capacity": 10_000,
                             "checkpoint_every": 0},
               "eval_episodes": 1, "eval_max_steps": 200, "first_steps": 100}  # fmt: skip
        (tmp / f"{name}.json").write_text(json.dumps(cfg))
        paths.append(str(tmp / f"{name}.json"))
    return paths


def grid(args: list[str], env: dict[str, str]) -> float:
    """Wall seconds of `python -m experiments.run ARGS` (which must succeed)."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "experiments.run", *args], cwd=REPO, env=env,
                       capture_output=True, text=True)  # fmt: skip
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        sys.exit(f"experiments.run {' '.join(args)} failed:\n{r.stdout}\n{r.stderr}")
    return dt


def ray_start_stop(jobs: int, env: dict[str, str]) -> float:
    code = ("import os, time; os.environ.setdefault('RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER', '0'); "
            "import ray; t0 = time.perf_counter(); "
            f"ray.init(num_cpus={jobs}, include_dashboard=False, object_store_memory=100 << 20,"
            " log_to_driver=False); ray.get(ray.remote(lambda: 0).remote()); ray.shutdown(); "
            "print(time.perf_counter() - t0)")  # fmt: skip
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       check=True)  # fmt: skip
    return float(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--pretrain", type=int, default=100, help="pre-training updates per run")
    ap.add_argument("--steps", type=int, default=200, help="environment steps per run")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of both ways, alternating")
    args = ap.parse_args()
    print(f"machine: {describe()}")
    tmp = Path(tempfile.mkdtemp(prefix="bray", dir="/tmp"))  # short: Ray's socket paths
    env = {**os.environ, "TMPDIR": str(tmp), "RAY_TMPDIR": str(tmp),
           "RAY_USAGE_STATS_ENABLED": "0"}  # fmt: skip
    try:
        cfgs = write_grid(tmp, args.seeds, args.pretrain, args.steps)
        n = len(TESTBEDS) * 2 * args.seeds
        # record the demos and measure the random policy once, outside the timings
        grid([*cfgs, "--root", str(tmp / "warm"), "--presets", "none"], env)
        times: dict[str, list[float]] = {"local": [], "ray": []}
        for _ in range(args.rounds):
            for way, extra in (("local", []), ("ray", ["--ray"])):
                shutil.rmtree(tmp / way, ignore_errors=True)
                for name, _, _ in TESTBEDS:
                    (tmp / way / name).mkdir(parents=True)
                    shutil.copy(tmp / "warm" / name / "random.json", tmp / way / name)
                times[way].append(grid([*cfgs, "--root", str(tmp / way), "--jobs",
                                        str(args.jobs), *extra], env))  # fmt: skip
        t_local, t_ray = min(times["local"]), min(times["ray"])
        t_start = min(ray_start_stop(args.jobs, env) for _ in range(args.rounds))
        same = all(
            json.loads((tmp / "local" / d.relative_to(tmp / "ray") / "done.json").read_text())
            ["eval_scores"] == json.loads((d / "done.json").read_text())["eval_scores"]
            for d in (tmp / "ray").glob("*/*-s*") if d.is_dir()
        )  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"\n{n} runs ({args.pretrain} pre-training updates + {args.steps} steps each), "
          f"{args.jobs} at a time\n")
    rounds = {w: ", ".join(f"{t:.1f}" for t in ts) for w, ts in times.items()}
    print("| way | wall s (fastest round) | s per run | vs local pool | every round |")
    print("|---|---:|---:|---:|---|")
    print(f"| local pool (`--jobs {args.jobs}`), baseline | {t_local:.1f} | {t_local / n:.2f} | "
          f"1.00 | {rounds['local']} |")
    print(f"| local Ray instance (`--ray`) | {t_ray:.1f} | {t_ray / n:.2f} | "
          f"{t_ray / t_local:.2f} | {rounds['ray']} |")
    print(f"| Ray start + one task + stop, alone | {t_start:.1f} | | | |")
    print(f"\nRay costs {(t_ray - t_local) / n:+.2f} s per run of grid wall time "
          f"({(t_ray - t_local - t_start) / n:+.2f} s without its start and stop); "
          f"same done.json scores: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
