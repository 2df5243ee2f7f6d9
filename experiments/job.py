"""One run of a sweep: train a preset in-process, evaluate the final network, write done.json.

    python -m experiments.job RUN_DIR '{"preset": "dqfd", "seed": 0, "game": ..., "demos": ...,
                                        "overrides": {...}, "eval_episodes": 10}'

Called by `experiments.run` in a subprocess with one torch thread; done.json is written last,
so its presence means the run finished.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any


def run_job(out: Path, spec: dict[str, Any]) -> dict[str, Any]:
    """Train `spec["preset"]` into `out`, evaluate it, and return (and write) the summary."""
    import torch

    from dqfd.config import PRESETS, Config
    from dqfd.evaluate import evaluate
    from dqfd.train import train

    torch.set_num_threads(1)
    name = spec["preset"]
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    # the testbed's budget for every preset, but what defines a preset wins (PDD DQN keeps
    # pretrain_updates=0, imitation steps=0)
    cfg = Config().replace(
        **{**spec.get("overrides", {}), **PRESETS[name], "seed": int(spec["seed"])}
    )
    if not cfg.use_demos:  # PDD DQN: the environment is named, no demo file is read
        cfg = cfg.replace(game=spec["game"])
        demos = None
    else:
        demos = spec["demos"]
    t0 = time.monotonic()
    result = train(cfg, out, demos=demos, device="cpu", preset=spec["preset"], progress=False)
    if result.interrupted:  # Ctrl-C: no done.json, so the sweep runs it again
        print(f"interrupted at update {result.updates}; checkpoint in {out}", file=sys.stderr)
        raise SystemExit(130)
    t_train = time.monotonic() - t0
    ev = evaluate(out, episodes=int(spec.get("eval_episodes", 10)), eps=cfg.eval_eps,
                  seed=int(spec["seed"]), max_steps=spec.get("eval_max_steps"))  # fmt: skip
    summary = {
        "preset": spec["preset"],
        "seed": int(spec["seed"]),
        "updates": result.updates,
        "steps": result.steps,
        "episodes": result.episodes,
        "train_seconds": t_train,
        "eval_scores": ev.scores,
        "eval_mean": ev.mean,
        "eval_eps": cfg.eval_eps,
    }
    tmp = out / "done.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(out / "done.json")
    return summary


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m experiments.job RUN_DIR SPEC_JSON", file=sys.stderr)
        return 2
    s = run_job(Path(args[0]), json.loads(args[1]))
    print(f"{s['preset']} seed {s['seed']}: {s['updates']} updates, {s['steps']} steps, "
          f"eval {s['eval_mean']:.1f} in {s['train_seconds']:.0f} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
