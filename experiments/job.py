"""One run of a sweep: train a preset in-process, evaluate the final network, write done.json.

    python -m experiments.job RUN_DIR '{"preset": "dqfd", "seed": 0, "game": ..., "demos": ...,
                                        "overrides": {...}, "eval_episodes": 10}'

Called by `experiments.run` in a subprocess with one torch thread, or by `experiments.ray_grid`
in a Ray worker; done.json is written last, so its presence means the run finished. A run
interrupted by Ctrl-C (SIGINT) writes its checkpoint, no done.json, and exits 130.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from dqfd.runlog import RunFiles
from experiments.testbeds import done_file


class RunInterrupted(Exception):
    """The run was stopped by SIGINT: its checkpoint is written, done.json is not."""


def job_config(spec: dict[str, Any]) -> Any:
    """The run's `Config`: the testbed's overrides are the budget every preset gets alike, under
    what defines the preset (`dqfd.config.preset`'s rule), and a variant's changes and the seed
    on top."""
    from dqfd.config import preset

    base = spec.get("base", spec["preset"])
    changes = {**spec.get("changes", {}), "seed": int(spec["seed"])}
    cfg = preset(base, budget=spec.get("overrides", {}), **changes)
    if not cfg.use_demos:  # PDD DQN: the environment is named, no demo file is read
        cfg = cfg.replace(game=spec["game"])
    return cfg


def holds_run_of(out: Path, spec: dict[str, Any]) -> bool:
    """Whether `out` holds a run (config.json) of exactly the config `spec` makes."""
    from dqfd.config import Config

    try:
        meta = json.loads(RunFiles(out).config_path.read_text())
        saved = Config.from_dict(meta["config"])
        if "precision" in meta:  # config.json holds the precision `auto` was resolved to
            saved = saved.replace(precision=meta["precision"]["requested"])
        return saved == job_config(spec)
    except (OSError, ValueError, KeyError, TypeError):
        return False


def demo_fingerprint(path: Path) -> str:
    """A short digest of what the demo file holds (each episode's seed, length, score and
    source), stored in each run's done.json: a re-recorded file that plays other episodes (a
    changed demonstrator) is then told apart from the one the finished runs learned from."""
    import hashlib

    from datasets.reader import DemoFile

    with DemoFile(path) as f:
        items = [(e.seed, e.length, round(e.score, 6), e.source) for e in f.episodes]
    return hashlib.sha256(json.dumps(items).encode()).hexdigest()[:16]


def run_job(out: Path, spec: dict[str, Any], resume: bool = False) -> dict[str, Any]:
    """Train `spec["preset"]` into `out`, evaluate it, and return (and write) the summary.

    `resume`: continue from `out`'s checkpoint when it holds one of this same config.
    """
    cfg = job_config(spec)  # a bad spec fails here, before torch is imported
    import torch

    from dqfd.evaluate import evaluate
    from dqfd.train import resume as resume_run
    from dqfd.train import train

    torch.set_num_threads(1)
    device = spec.get("device", "cpu")
    t0 = time.monotonic()
    if resume and RunFiles(out).checkpoint_path.exists() and holds_run_of(out, spec):
        # the trainer's resume rules apply here as in `dqfd train --resume` (the config is
        # the spec's already: holds_run_of)
        result = resume_run(out, device=device, progress=False, preset=spec["preset"])
    else:
        demos = spec["demos"] if cfg.use_demos else None
        result = train(cfg, out, demos=demos, device=device, preset=spec["preset"],
                       progress=False)  # fmt: skip
    if result.interrupted:  # Ctrl-C: no done.json, so the sweep runs it again
        raise RunInterrupted(f"interrupted at update {result.updates}; checkpoint in {out}")
    t_train = time.monotonic() - t0
    ev = evaluate(out, episodes=int(spec.get("eval_episodes", 10)), eps=cfg.eval_eps,
                  seed=int(spec["seed"]), max_steps=spec.get("eval_max_steps"),
                  device=device)  # fmt: skip
    summary = {
        "preset": spec["preset"],
        "seed": int(spec["seed"]),
        "updates": result.updates,
        "steps": result.steps,
        "episodes": result.episodes,
        "train_seconds": max(t_train, result.seconds),  # a resumed run: every sitting
        "eval_scores": ev.scores,
        "eval_mean": ev.mean,
        "eval_eps": cfg.eval_eps,
    }
    if cfg.use_demos:
        summary["demos_fingerprint"] = demo_fingerprint(Path(spec["demos"]))
    tmp = done_file(out).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(done_file(out))
    return summary


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m experiments.job RUN_DIR SPEC_JSON", file=sys.stderr)
        return 2
    try:
        spec = json.loads(args[1])
        s = run_job(Path(args[0]), spec, resume=bool(spec.get("resume", False)))
    except RunInterrupted as e:
        print(e, file=sys.stderr)
        return 130
    print(f"{s['preset']} seed {s['seed']}: {s['updates']} updates, {s['steps']} steps, "
          f"eval {s['eval_mean']:.1f} in {s['train_seconds']:.0f} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
