"""Run the paper's comparisons on one or more testbeds: every preset, every seed, same budget.

    python -m experiments.run mountaincar                 # one testbed
    python -m experiments.run mountaincar cartpole breakout --jobs 2
    python -m experiments.run mountaincar --scale 0.1     # a tenth of every budget (a pilot)

Each testbed is a JSON file in experiments/configs/ naming the environment, the demo file
(recorded with `dqfd record` when missing), the presets, the seeds and the config overrides
that every preset gets alike. Runs are queued seed-major (seed 0 of every preset, then
seed 1, ...) so that a sweep cut short has the same number of seeds for each preset. Each run
is a subprocess (`python -m experiments.job`) with one torch thread, under `nice`; at most
`--jobs` run at once. A run directory holding `done.json` is kept, so the command resumes a
sweep; an interrupted run continues from its last checkpoint when it holds one of the same
config (testbeds set `checkpoint_every`), and starts again from scratch otherwise.
With `--ray [ADDRESS]` every run is a Ray task instead, on a cluster or a local Ray instance
(experiments/ray_grid.py; experiments/README.md, "On a cluster").
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dqfd.runlog import RunFiles
from experiments.testbeds import (
    DONE_NAME,
    REPO,
    RUNS,
    Job,
    Testbed,
    done_file,
    job_env,
    load_testbed,
    run_dir,
)


def ensure_demos(tb: Testbed) -> None:
    """Record the testbed's demo file with `dqfd record` unless it exists."""
    if tb.demo_path.exists():
        return
    tb.demo_path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "cli", "record", *tb.record, "--out", str(tb.demo_path)]
    print(f"[{tb.name}] recording demos: {' '.join(cmd[2:])}", flush=True)
    subprocess.run(cmd, cwd=REPO, check=True, env=job_env())


def check_finished_runs(tb: Testbed, root: Path) -> None:
    """ValueError if a finished run of `tb` under `root` learned from other demonstrations."""
    from experiments.job import demo_fingerprint

    if not tb.demo_path.exists():
        return
    now = demo_fingerprint(tb.demo_path)
    for done in sorted((root / tb.name).glob(f"*/{DONE_NAME}")):
        was = json.loads(done.read_text()).get("demos_fingerprint")
        if was is not None and was != now:
            raise ValueError(
                f"{done.parent}: trained on other demonstrations than {tb.demos} holds now "
                f"(fingerprint {was}, the file's {now}); move the testbed's finished runs away "
                "or restore the demo file they learned from"
            )


def measure_random(tb: Testbed, root: Path, episodes: int = 10) -> dict[str, Any]:
    """Mean score of a uniformly random policy (cached in <root>/<testbed>/random.json)."""
    out = root / tb.name / "random.json"
    if out.exists():
        return json.loads(out.read_text())
    import numpy as np

    from datasets.env import make_env, settings_for
    from datasets.episode import rollout

    settings = settings_for(tb.game)
    env = make_env(settings)
    rng = np.random.default_rng(0)
    n = int(env.action_space.n)
    scores = [
        rollout(settings, lambda o, i: int(rng.integers(n)), 10_000 + k, "policy:random",
                max_steps=tb.eval_max_steps, env=env).score
        for k in range(episodes)
    ]  # fmt: skip
    result = {"episodes": episodes, "scores": scores, "mean": float(np.mean(scores))}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    return result


def plan(testbeds: list[Testbed], root: Path, device: str = "cpu") -> list[Job]:
    """Every (testbed, seed, preset) not yet done, testbed by testbed, seed-major."""
    jobs = []
    for tb in testbeds:
        for seed in tb.seeds:
            for p in tb.presets:
                out = run_dir(root, tb.name, p, seed)
                if not done_file(out).exists():
                    jobs.append(Job(tb, p, seed, out, device))
    return jobs


def resumable(job: Job) -> bool:
    """Whether `job.out` holds a checkpoint of exactly this job's config."""
    from experiments.job import holds_run_of

    return RunFiles(job.out).checkpoint_path.exists() and holds_run_of(job.out, job.spec())


def execute(jobs: list[Job], parallel: int) -> int:
    """Run `jobs` with at most `parallel` at once, printing each start and end; failures."""
    pending = list(jobs)
    running: list[tuple[Job, subprocess.Popen[bytes], float]] = []
    failures = 0
    total = len(jobs)
    started = 0
    while pending or running:
        while pending and len(running) < parallel:
            job = pending.pop(0)
            if job.out.exists():  # an interrupted run: go on from its checkpoint, or afresh
                job.resume = resumable(job)
                if not job.resume:
                    shutil.rmtree(job.out)
            job.out.parent.mkdir(parents=True, exist_ok=True)
            log = (job.out.parent / f"{job.out.name}.log").open("wb")
            proc = subprocess.Popen(job.command(), cwd=REPO, env=job_env(), stdout=log,
                                    stderr=subprocess.STDOUT)  # fmt: skip
            started += 1
            how = " (resuming its checkpoint)" if job.resume else ""
            print(f"[{started}/{total}] start {job.testbed.name} {job.preset} seed {job.seed}{how}",
                  flush=True)  # fmt: skip
            running.append((job, proc, time.monotonic()))
        time.sleep(0.5)
        for item in list(running):
            job, proc, t0 = item
            if proc.poll() is None:
                continue
            running.remove(item)
            dt = time.monotonic() - t0
            if proc.returncode == 130:  # stopped by Ctrl-C: not done, not failed
                print(f"    interrupted {job.testbed.name} {job.preset} seed {job.seed}; it runs "
                      "again next time", flush=True)  # fmt: skip
            elif proc.returncode == 0:
                done = json.loads(done_file(job.out).read_text())
                print(f"    done  {job.testbed.name} {job.preset} seed {job.seed} in {dt:.0f} s: "
                      f"eval {done['eval_mean']:.1f}, {done['episodes']} training episodes",
                      flush=True)  # fmt: skip
            else:
                failures += 1
                print(f"    FAILED {job.testbed.name} {job.preset} seed {job.seed} "
                      f"(exit {proc.returncode}); see {job.out.parent / (job.out.name + '.log')}",
                      flush=True)  # fmt: skip
    return failures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("testbeds", nargs="+", help="names in experiments/configs/ or JSON paths")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (default 2)")
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every budget")
    ap.add_argument("--seeds", type=int, default=None, help="use only the first N seeds")
    ap.add_argument("--presets", default=None, help="comma-separated subset of the presets")
    ap.add_argument("--root", default=str(RUNS), help="where run directories go")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where runs train")
    ap.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                    help="every run a Ray task: on the cluster at ADDRESS (HOST:PORT, or auto "
                         "for RAY_ADDRESS), on a local Ray instance without ADDRESS")
    ap.add_argument("--storage", metavar="DIR", help="with --ray: a directory every node can "
                    "write; runs train there, and a retried run resumes from its checkpoint")
    ap.add_argument("--cpus-per-run", type=float, default=1.0, help="with --ray (default 1)")
    ap.add_argument("--gpus-per-run", type=float, default=1.0,
                    help="with --ray and --device cuda (default 1; 0.5: two runs per GPU)")
    ap.add_argument("--retries", type=int, default=3,
                    help="with --ray: attempts after a run's worker or node died (default 3)")
    args = ap.parse_args(argv)  # fmt: skip
    try:
        if args.jobs < 1 or args.scale <= 0:
            raise ValueError("--jobs must be >= 1 and --scale > 0")
        ray_opts = None
        if args.ray is not None:
            from experiments import ray_grid  # Ray is imported only under --ray

            ray_opts = ray_grid.options(args)
        elif args.storage is not None:
            raise ValueError("--storage goes with --ray")
        tbs = [load_testbed(t).scaled(args.scale) for t in args.testbeds]
        if args.seeds is not None or args.presets is not None:
            keep = args.presets.split(",") if args.presets else None
            tbs = [Testbed(**{**tb.__dict__,
                              "seeds": tb.seeds[: args.seeds] if args.seeds else tb.seeds,
                              "presets": [p for p in tb.presets if keep is None or p in keep]})
                   for tb in tbs]  # fmt: skip
        root = Path(args.root)
        for tb in tbs:
            ensure_demos(tb)
            check_finished_runs(tb, root)
            rnd = measure_random(tb, root)
            print(f"[{tb.name}] {len(tb.presets)} presets x {len(tb.seeds)} seeds, budget "
                  f"{json.dumps(tb.overrides)}; random policy scores {rnd['mean']:.1f}",
                  flush=True)  # fmt: skip
        jobs = plan(tbs, root, args.device)
        if ray_opts is None:
            print(f"{len(jobs)} runs to do, {args.jobs} at a time, into {root}", flush=True)
            failures = execute(jobs, args.jobs)
        else:
            print(f"{len(jobs)} runs to do on Ray ({ray_opts.address or 'a local instance'}), "
                  f"into {root}", flush=True)  # fmt: skip
            failures = ray_grid.execute(jobs, ray_opts)
    except (ValueError, OSError, subprocess.CalledProcessError) as e:
        print(f"Error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # the runs got Ctrl-C too (or, on Ray, were cancelled)
        print("interrupted: finished runs are kept; run the command again to go on",
              file=sys.stderr)  # fmt: skip
        return 130
    if failures:
        print(f"{failures} run(s) failed", file=sys.stderr)
        return 1
    print("all runs done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
