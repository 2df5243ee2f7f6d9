"""Why does a run's score fall? Its learner's numbers beside its evaluations (issue 26).

    python -m experiments.diagnose breakout-human
    python -m experiments.diagnose breakout-human --presets dqfd-shift,dqfd-r0.25

For every finished run of the testbed whose metrics.csv holds the Q-value columns
(`q_mean`, `greedy_top_action`, `greedy_top_share`, `demo_agreement`: runs from 2026-12-25
on), the metric rows are averaged over each evaluation interval (`eval_every` steps) and set
beside the scheduled evaluation that ends it:
  - the mean max_a Q over the sampled states (a Q-value growing while the score falls is
    over-estimation),
  - the mean |TD error| of the sampled transitions,
  - the demo share of the batches (the prioritized replay's choice of demonstrations),
  - the greedy action mix: the commonest greedy action and its share of the sampled states,
  - the share of sampled demo states whose greedy action is the demonstrated one.
Writes experiments/results/<testbed>_diagnosis.md (a table per run and one line per run from
its best scheduled evaluation to its last) and <testbed>_diagnosis.png (the five against the
steps, one line per run).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dqfd.runlog import RunFiles, read_csv
from experiments.testbeds import REPO, RUNS, Testbed, load_testbed, run_dir
from experiments.versus_demo import EvalCurve, demonstrator, load_curves

RESULTS = REPO / "experiments" / "results"
COLUMNS = ("q_mean", "td_mean", "demo_share", "greedy_top_share", "demo_agreement")
LABELS = {
    "q_mean": "mean max Q",
    "td_mean": "mean abs TD",
    "demo_share": "demo share",
    "greedy_top_share": "top greedy share",
    "demo_agreement": "demo agreement",
}
PRETRAIN_TAIL = 1000  # updates at the end of pre-training that its row averages


@dataclass
class Diagnosis:
    """One run: per evaluation interval (index 0: the end of pre-training), the step that
    ends it, the evaluation mean there, and the metric columns averaged over it."""

    preset: str
    seed: int
    step: np.ndarray  # (K,) 0, E, 2E, ...
    score: np.ndarray  # (K,) evaluation mean at `step` (nan where none)
    metrics: dict[str, np.ndarray]  # column -> (K,)
    top_action: np.ndarray  # (K,) the commonest greedy action over the interval's rows

    def turn(self) -> str:
        """From the best scheduled evaluation after pre-training to the last, in numbers."""
        k = np.flatnonzero(np.isfinite(self.score))
        k = k[k > 0]
        if k.size < 2:
            return f"{self.preset} s{self.seed}: too few evaluations"
        best, last = int(k[np.argmax(self.score[k])]), int(k[-1])
        parts = [f"{LABELS[c]} {self.metrics[c][best]:.3g} -> {self.metrics[c][last]:.3g}"
                 for c in COLUMNS]  # fmt: skip
        return (f"{self.preset} s{self.seed}: best {self.score[best]:.1f} at step "
                f"{self.step[best]:,}, last {self.score[last]:.1f} at step {self.step[last]:,}; "
                + "; ".join(parts))  # fmt: skip


def _floats(rows: list[dict[str, str]], col: str) -> np.ndarray:
    return np.array([float(r[col]) for r in rows], dtype=float)


def diagnose_run(folder: Path, curve: EvalCurve, eval_every: int) -> Diagnosis | None:
    """The run's Diagnosis, or None when its metrics lack the Q-value columns."""
    rows = read_csv(RunFiles(folder).metrics_path)
    if not rows or "q_mean" not in rows[0]:
        return None
    phase = np.array([r["phase"] for r in rows])
    update, step = _floats(rows, "update"), _floats(rows, "step")
    pre = phase == "pretrain"
    # interval 0: the last PRETRAIN_TAIL updates of pre-training; k: steps in ((k-1)E, kE]
    tail = pre & (update > (update[pre].max() if pre.any() else 0) - PRETRAIN_TAIL)
    interval = np.where(pre, np.where(tail, 0, -1), np.ceil(step / eval_every).astype(int))
    interval[~pre & (step <= 0)] = -1
    keep = interval >= 0
    k_of = interval[keep]
    n_int = int(k_of.max()) + 1 if keep.any() else 1
    count = np.bincount(k_of, minlength=n_int).astype(float)
    metrics = {}
    for c in COLUMNS:
        v = _floats(rows, c)[keep]
        ok = np.isfinite(v)
        total = np.bincount(k_of[ok], weights=v[ok], minlength=n_int)
        n = np.bincount(k_of[ok], minlength=n_int)
        metrics[c] = np.where(n > 0, total / np.maximum(n, 1), np.nan)
    actions = _floats(rows, "greedy_top_action")[keep].astype(int)
    votes = np.zeros((n_int, max(int(actions.max()) + 1, 1)))
    np.add.at(votes, (k_of[actions >= 0], actions[actions >= 0]), 1)
    top = np.where(count > 0, votes.argmax(1), -1)
    steps = np.arange(n_int) * eval_every
    at = curve.pretrain + steps  # the evaluation positions that end each interval
    pos = curve.position
    idx = np.minimum(np.searchsorted(pos, at), len(pos) - 1)
    score = np.where(pos[idx] == at, curve.mean[idx], np.nan)
    return Diagnosis(curve.preset, curve.seed, steps, score, metrics, top)


def diagnose(tb: Testbed, presets: list[str] | None, root: Path) -> list[Diagnosis]:
    """The Diagnosis of every finished run of `tb` (of `presets`) that can have one."""
    every = int(tb.overrides.get("eval_every", 0))
    if every <= 0:
        raise ValueError(f"testbed {tb.name} has no eval_every: nothing to set the metrics beside")
    out = []
    for p, runs in load_curves(root, tb).items():
        if presets and p not in presets:
            continue
        for r in runs:
            d = diagnose_run(run_dir(root, tb.name, p, r.seed), r, every)
            if d is not None:
                out.append(d)
    return out


def table(d: Diagnosis) -> list[str]:
    """The run's markdown table."""
    lines = [f"#### {d.preset} seed {d.seed}", "",
             "| after step | eval mean | " + " | ".join(LABELS[c] for c in COLUMNS[:3])
             + " | commonest greedy action (share) | " + LABELS["demo_agreement"] + " |",
             "|---:|---:|---:|---:|---:|---|---:|"]  # fmt: skip
    for k, s in enumerate(d.step):
        m = {c: d.metrics[c][k] for c in COLUMNS}
        where = "pre-training's end" if k == 0 else f"{s:,}"
        score = "" if math.isnan(d.score[k]) else f"{d.score[k]:.1f}"
        lines.append(f"| {where} | {score} | {m['q_mean']:.3f} | {m['td_mean']:.3f} | "
                     f"{m['demo_share']:.3f} | {d.top_action[k]} ({m['greedy_top_share']:.2f}) | "
                     f"{m['demo_agreement']:.3f} |")  # fmt: skip
    return lines


def plot(tb: Testbed, found: list[Diagnosis], path: Path) -> None:
    """The evaluations and the five metric columns against the steps, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(COLUMNS) + 1, 1, figsize=(8, 2.1 * (len(COLUMNS) + 1)),
                             sharex=True)  # fmt: skip
    demo = demonstrator(tb)
    axes[0].axhspan(demo.worst, demo.best, color="black", alpha=0.08, label="demonstrator band")
    axes[0].axhline(demo.mean, color="black", ls=":", lw=1.2)
    colors = {p: f"C{i}" for i, p in enumerate(dict.fromkeys(d.preset for d in found))}
    for d in found:
        style = {"color": colors[d.preset], "ls": ["-", "--", ":", "-."][d.seed % 4], "lw": 1.3}
        ok = np.isfinite(d.score)
        axes[0].plot(d.step[ok], d.score[ok], marker="o", ms=3,
                     label=f"{d.preset} s{d.seed}", **style)  # fmt: skip
        for ax, c in zip(axes[1:], COLUMNS, strict=True):
            ax.plot(d.step, d.metrics[c], marker=".", ms=3, **style)
    axes[0].set(ylabel="evaluation", title=tb.figure_title("the learner beside its score"))
    axes[0].legend(fontsize=7, ncol=2)
    for ax, c in zip(axes[1:], COLUMNS, strict=True):
        ax.set_ylabel(LABELS[c], fontsize=8)
    axes[-1].set_xlabel("environment steps (0: end of pre-training; each point averages the "
                        "interval that ends there)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def write(tb: Testbed, found: list[Diagnosis], results: Path) -> str:
    """Write <testbed>_diagnosis.md and .png; the markdown."""
    lines = [f"### {tb.title}: the learner beside its score", "",
             f"`python -m experiments.diagnose {tb.name}`. Each row averages the metric rows "
             f"of the {tb.overrides.get('eval_every'):,} steps that end at its evaluation "
             f"(the first: the last {PRETRAIN_TAIL:,} pre-training updates): the mean max_a Q and "
             "the mean abs TD error of the sampled states, the demo share of the batches, the "
             "commonest greedy action with its share of the sampled states, and the share of "
             "sampled demo states whose greedy action is the demonstrated one.", "",
             "From each run's best scheduled evaluation to its last:", "",
             *[f"- {d.turn()}" for d in found], ""]  # fmt: skip
    for d in found:
        lines += [*table(d), ""]
    results.mkdir(parents=True, exist_ok=True)
    plot(tb, found, results / f"{tb.name}_diagnosis.png")
    lines.append(f"![the learner beside its score]({tb.name}_diagnosis.png)")
    text = "\n".join(lines) + "\n"
    (results / f"{tb.name}_diagnosis.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("testbed")
    ap.add_argument("--presets", help="comma-separated (default: every preset and variant)")
    ap.add_argument("--root", type=Path, default=RUNS)
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    try:
        tb = load_testbed(args.testbed)
        found = diagnose(tb, args.presets.split(",") if args.presets else None, args.root)
        if not found:
            raise ValueError(f"no finished run of {tb.name} logs the Q-value columns yet")
        print(write(tb, found, args.results))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
