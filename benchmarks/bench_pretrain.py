"""Pre-training efficiency: updates until the greedy policy agrees with the demonstrator.

    python -m benchmarks.bench_pretrain --synthetic              # the data-defect check
    python -m benchmarks.bench_pretrain --demos experiments/demos/pong.h5 --updates 3000

10% of the demo transitions (blocks of 100 consecutive steps, drawn with a fixed seed) are
held out (`dqfd/holdout.py`, as the `--hours` plan holds them out); the rest are cut into
pieces at the held-out blocks and pre-trained on by the trainer itself
(`dqfd.train.Trainer.learn`: the same buffer, sampler, learner and loss as `dqfd train`).
Every `--eval-every` updates the greedy action argmax_a Q(s, a) is compared with the
demonstrator's on the held-out states, stacked as the trainer stacks them; the table gives the
first update at which agreement reaches 50, 80 and 90%, the final agreement, and the share of
the commonest held-out action (what copying the majority scores).

`--synthetic` replaces every action of the demo file by a uniform draw and paints it into the
frame the action is taken on (a white 12x12 square in one of four places): the action is then
a pure function of the state's last frame and unrelated to the three before it, so a pipeline
that aligns stacks and actions must learn it to ~100% in a few hundred updates, and one whose
stack is off by a frame stays near 25%.

Variants are preset names with `key=value` overrides, e.g. `dqfd`, `imitation`,
`dqfd:lr=0.001`, `dqfd:lambda_dq=0,lambda_nstep=0`, `dqfd:init=he`; separate variants with
';' (or ',' when none has overrides). Every variant starts from the same base
overrides (`--base`, by default the Atari testbeds' lr 2.5e-4 and target_update 1000).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.machine import describe
from dqfd.holdout import agreement, split_demos, stacked_states

LEVELS = (0.5, 0.8, 0.9)
SYNTHETIC_ACTIONS = (0, 2, 3, 4)  # NOOP, UP, RIGHT, LEFT
_SQUARE = 12
_CORNERS = ((4, 4), (4, 68), (68, 4), (68, 68))  # one place per synthetic action


def synthetic(episodes: list[Any], seed: int = 0) -> list[Any]:
    """Each episode's actions replaced by uniform draws, painted into the frame they act on."""
    rng = np.random.default_rng(seed)
    out = []
    for ep in episodes:
        k = rng.integers(len(SYNTHETIC_ACTIONS), size=ep.length)
        obs = np.array(ep.observations)
        for i, (r, c) in enumerate(_CORNERS):
            rows = np.flatnonzero(k == i)
            obs[rows, r : r + _SQUARE, c : c + _SQUARE] = 255
        actions = np.asarray(SYNTHETIC_ACTIONS, np.int32)[k]
        out.append(dataclasses.replace(ep, observations=obs, actions=actions, rgb=None))
    return out


def parse_variant(spec: str) -> tuple[str, dict[str, Any]]:
    """'dqfd:lr=0.001,margin=0.5' -> ('dqfd', {'lr': 0.001, 'margin': 0.5})."""
    name, _, rest = spec.partition(":")
    over: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        try:
            over[key] = json.loads(value)  # numbers, true/false
        except json.JSONDecodeError:
            over[key] = value  # a bare string: init=he
    return name, over


@dataclasses.dataclass
class Curve:
    variant: str
    updates: list[int]
    agreement: list[float]
    seconds: float

    def first(self, level: float) -> int | None:
        hits = (u for u, a in zip(self.updates, self.agreement, strict=True) if a >= level)
        return next(hits, None)


def pretrain_curve(
    variant: str,
    settings: Any,
    pieces: list[Any],
    states: np.ndarray,
    actions: np.ndarray,
    updates: int,
    eval_every: int,
    base: dict[str, Any],
    seed: int = 0,
) -> Curve:
    """Agreement with `actions` on `states` every `eval_every` updates of pre-training; the
    trained learner is left in the curve's `agent` attribute."""
    import torch

    from dqfd.config import preset
    from dqfd.precision import resolve_precision
    from dqfd.runlog import ProgressDisplay, RunDir
    from dqfd.train import Trainer

    name, over = parse_variant(variant)
    cfg = preset(name, **{**base, **over, "pretrain_updates": updates, "seed": seed,
                          "log_every": 10**9, "checkpoint_every": 0})  # fmt: skip
    frames = settings.kind == "atari"  # auto decided here, as `train` decides it
    cfg = cfg.replace(precision=resolve_precision(cfg.precision, torch.device("cpu"), frames)[0])
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, RunDir(tmp), settings, pieces, torch.device("cpu"),
                          ProgressDisplay(False))  # fmt: skip
        xs, ys = [0], [agreement(trainer.agent, states, actions)]
        t0 = time.perf_counter()
        while trainer.updates < updates:
            trainer.learn()
            if trainer.updates % eval_every == 0:
                xs.append(trainer.updates)
                ys.append(agreement(trainer.agent, states, actions))
                print(f"  {variant}: update {xs[-1]:>6}  agreement {ys[-1]:.3f}", flush=True)
        curve = Curve(variant, xs, ys, time.perf_counter() - t0)
        curve.agent = trainer.agent  # not a field: kept out of the JSON
        return curve


def rule_stop(c: Curve, majority: float) -> tuple[int, float] | None:
    """Where the `--hours` plan's rule (`dqfd/plan.py`, no cap) would end pre-training on
    this curve (`majority`: the commonest held-out action's share), and the agreement there;
    None if not within it."""
    from dqfd.plan import Plan

    plan = Plan(budget_s=1.0, cap=10**9, majority=majority)
    for u, a in zip(c.updates, c.agreement, strict=True):
        plan.agreement.append([u, a])
        if plan.should_stop(u):
            return u, a
    return None


def table(curves: list[Curve], majority: float, updates: int) -> str:
    """The updates-to-agreement table in markdown."""
    head = "| variant | " + " | ".join(f"updates to {int(lv * 100)}%" for lv in LEVELS)
    lines = [head + " | final agreement | --hours rule stops at (agreement) | s per 100 updates |",
             "|---|" + "---:|" * (len(LEVELS) + 3)]  # fmt: skip
    for c in curves:
        cells = [str(c.first(lv)) if c.first(lv) is not None else f"> {updates}" for lv in LEVELS]
        per100 = 100 * c.seconds / max(1, c.updates[-1])
        stop = rule_stop(c, majority)
        at = "not within the curve" if stop is None else f"{stop[0]} ({stop[1]:.3f})"
        lines.append(f"| {c.variant} | " + " | ".join(cells)
                     + f" | {c.agreement[-1]:.3f} | {at} | {per100:.1f} |")  # fmt: skip
    lines.append(f"\nCommonest held-out action: {majority:.3f} of the held-out states.")
    return "\n".join(lines)


def merge(paths: list[str]) -> int:
    """Print the table of the curves in several --out JSON files of the same demos and base."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    keys = {(r["demos"], r["synthetic"], json.dumps(r["base"]), r["seed"]) for r in runs}
    if len(keys) != 1:
        print(f"Error: {', '.join(paths)} are not runs of the same demos, base and seed",
              file=sys.stderr)  # fmt: skip
        return 1
    curves = [Curve(**c) for r in runs for c in r["curves"]]
    updates = max(c.updates[-1] for c in curves)
    machines = sorted({r["machine"].split(", load average")[0] for r in runs})
    loads = [float(r["machine"].split("load average ")[1].split(",")[0]) for r in runs
             if "load average " in r["machine"]]  # fmt: skip
    load = f"; load average {min(loads):.1f}-{max(loads):.1f} at the starts" if loads else ""
    print(
        f"demos {runs[0]['demos']}, base {runs[0]['base']}, seed {runs[0]['seed']}; "
        f"{'; '.join(machines)}{load}\n"
    )
    print(table(curves, runs[0]["majority"], updates))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demos", default="experiments/demos/pong.h5")
    ap.add_argument("--synthetic", action="store_true", help="the data-defect check")
    ap.add_argument("--variants", default=None, help="comma-separated; see the module doc "
                    "(separate variants with ';' when overrides contain commas)")  # fmt: skip
    ap.add_argument("--updates", type=int, default=None)
    ap.add_argument("--eval-every", type=int, default=None)
    ap.add_argument("--base", default='{"lr": 0.00025, "target_update": 1000}',
                    help="JSON overrides every variant starts from")  # fmt: skip
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the table (markdown) and curves "
                    "(JSON) here, as PATH.md / PATH.json")  # fmt: skip
    ap.add_argument(
        "--merge",
        nargs="+",
        metavar="JSON",
        help="print one table of the curves "
        "in these --out JSON files (variants run apart, e.g. one per core)",
    )
    args = ap.parse_args(argv)
    if args.merge:
        return merge(args.merge)
    import torch

    from dqfd.train import load_demos

    torch.set_num_threads(args.threads)
    settings, episodes = load_demos(args.demos)
    if args.synthetic:
        episodes = synthetic(episodes, args.seed)
    updates = args.updates or (400 if args.synthetic else 3000)
    every = args.eval_every or (25 if args.synthetic else 100)
    default = "imitation;dqfd" if args.synthetic else "imitation;dqfd"
    raw = args.variants or default
    variants = raw.split(";") if ";" in raw or ":" in raw else raw.split(",")
    pieces, pairs, actions = split_demos(episodes, seed=args.seed)
    states = stacked_states(episodes, pairs, 4)
    majority = float(np.bincount(actions).max() / len(actions))
    kind = "synthetic (action painted into the last frame)" if args.synthetic else "recorded"
    print(f"# Pre-training: updates to agreement with the demonstrator on held-out states\n\n"
          f"{describe()}, {args.threads} threads\n"
          f"demos: {args.demos} ({kind} actions), {sum(p.length for p in pieces)} training "
          f"transitions in {len(pieces)} pieces, {len(actions)} held out\n"
          f"base overrides: {args.base}; {updates} updates, agreement every {every}\n",
          flush=True)  # fmt: skip
    base = json.loads(args.base)
    curves = [pretrain_curve(v, settings, pieces, states, actions, updates, every, base,
                             args.seed) for v in variants]  # fmt: skip
    text = table(curves, majority, updates)
    print("\n" + text)
    if args.out:
        Path(args.out + ".md").write_text(text + "\n")
        Path(args.out + ".json").write_text(json.dumps(
            {"demos": args.demos, "synthetic": args.synthetic, "base": base, "seed": args.seed,
             "majority": majority, "machine": describe(),
             "curves": [dataclasses.asdict(c) for c in curves]}, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
