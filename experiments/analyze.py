"""Figures and tables of a sweep made by `experiments.run`.

    python -m experiments.analyze mountaincar cartpole breakout

For each testbed it reads every finished run (done.json) under experiments/runs/<testbed>/
and writes into experiments/results/:
    <testbed>_curves.png    training episode return against environment steps: mean over
                            seeds and a 95% t-interval band; the interaction phase starts at
                            step 0 after the pre-training updates; imitation (no interaction)
                            is its final evaluation, drawn flat
    <testbed>_upsample.png  demo up-sample ratio (demo share of minibatches / demo share of the
                            buffer) over environment steps
    <testbed>.md            the tables: return over the first N steps and over the last 20% of
                            the budget, final evaluation, the step at which each preset first
                            catches up with DQfD, the up-sample ratio at three points

With `--together NAME` it also draws the testbeds' scheduled evaluations against their
demonstrators side by side, one panel per testbed, into experiments/results/NAME.png.

A run's curve at step x is the mean return of its last 5 training episodes finished by x.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dqfd.runlog import RunFiles, read_csv
from experiments.stats import fmt_ci, mean_ci, t975
from experiments.testbeds import CONFIGS, RUNS, Testbed, done_file, load_testbed, run_dir

RESULTS = Path(__file__).resolve().parent / "results"
SMOOTH = 5  # episodes in a run's running mean
GRID = 200  # points of the step grid
LAST_FRACTION = 0.2  # "end of training": episodes finished in the last 20% of the steps

@dataclass
class Run:
    preset: str
    seed: int
    ep_step: np.ndarray  # env step at which each training episode finished
    ep_return: np.ndarray
    ratio_step: np.ndarray  # interaction-phase metric rows: step and up-sample ratio
    ratio: np.ndarray
    done: dict[str, Any]


def load_runs(root: Path, tb: Testbed) -> dict[str, list[Run]]:
    """Finished runs of the testbed by preset (in the testbed's preset order)."""
    out: dict[str, list[Run]] = {p: [] for p in tb.presets}
    for p in tb.presets:
        for s in tb.seeds:
            d = RunFiles(run_dir(root, tb.name, p, s))
            if not done_file(d.path).exists():
                continue
            eps = read_csv(d.episodes_path)
            rows = [r for r in read_csv(d.metrics_path) if r["phase"] == "interact"]
            ratio = [(int(r["step"]), float(r["upsample_ratio"])) for r in rows
                     if r["upsample_ratio"] not in ("", "nan")]  # fmt: skip
            out[p].append(Run(
                p, s,
                np.array([int(r["step"]) for r in eps], dtype=np.int64),
                np.array([float(r["return"]) for r in eps]),
                np.array([x for x, _ in ratio], dtype=np.int64),
                np.array([y for _, y in ratio]),
                json.loads(done_file(d.path).read_text()),
            ))  # fmt: skip
    return out


def curve(run: Run, grid: np.ndarray, k: int = SMOOTH) -> np.ndarray:
    """Mean return of the last `k` episodes finished by each grid step (nan before the first)."""
    if len(run.ep_return) == 0:
        return np.full(len(grid), np.nan)
    csum = np.concatenate([[0.0], np.cumsum(run.ep_return)])
    n = np.searchsorted(run.ep_step, grid, side="right")  # episodes finished by each step
    lo = np.maximum(n - k, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (csum[n] - csum[lo]) / (n - lo)
    out[n == 0] = np.nan
    return out


def window_mean(run: Run, start: int, end: int) -> float:
    """Mean return of the episodes finished in steps (start, end]; nan if none."""
    sel = (run.ep_step > start) & (run.ep_step <= end)
    return float(run.ep_return[sel].mean()) if sel.any() else math.nan


def interacts(runs: list[Run]) -> bool:
    return any(r.done["steps"] > 0 for r in runs)


def catch_up(base: np.ndarray, other: np.ndarray, grid: np.ndarray) -> int | str:
    """First grid step, after `base` has led, where `other`'s mean curve reaches `base`'s.

    "never within budget" if it does not; "never behind" if `base` never led (a tie while
    both fail, e.g. -200 on MountainCar, is not a lead).
    """
    both = np.isfinite(base) & np.isfinite(other)
    lead = both & (base > other)
    if not lead.any():
        return "never behind"
    after = np.arange(len(grid)) > np.argmax(lead)
    ok = after & both & (other >= base)
    return int(grid[np.argmax(ok)]) if ok.any() else "never within budget"


def demo_score(tb: Testbed) -> tuple[float, int]:
    """Mean score and count of the demonstration episodes."""
    from datasets.reader import DemoFile

    with DemoFile(tb.demo_path) as f:
        scores = [e.score for e in f.episodes]
    return float(np.mean(scores)), len(scores)


def _policy(tb: Testbed) -> str:
    """The `--policy` the testbed's demonstrations were recorded with."""
    rec = tb.record
    return f"`{rec[rec.index('--policy') + 1]}`" if "--policy" in rec[:-1] else "the demo file"


def _machine(folder: Path) -> str:
    """The machines the runs' config.json files name (CPU model where recorded: runs from
    before it was recorded say so rather than borrow this machine's)."""
    seen: dict[str, None] = {}
    for cfg in sorted(folder.glob(f"*/{RunFiles.CONFIG}")):
        if not done_file(cfg.parent).exists():  # a run still going is not in the tables
            continue
        meta = json.loads(cfg.read_text())
        cpu = meta.get("cpu", "CPU not recorded")
        seen[f"{meta.get('machine', '?')} ({cpu}), torch {meta.get('torch', '?')}"] = None
    return "; ".join(seen) or "no runs"


def analyze(tb: Testbed, root: Path = RUNS, results: Path = RESULTS) -> str:
    """Write the testbed's figures and markdown table; return the markdown."""
    with warnings.catch_warnings():  # nan means of grid points no run has reached yet
        warnings.simplefilter("ignore", RuntimeWarning)
        return _analyze(tb, root, results)


@dataclass
class Budget:
    """What the runs of a testbed had and are drawn against: steps, pre-training, the grid."""

    steps: int  # environment steps of the longest run (a --scale sweep: fewer than planned)
    first: int  # the "first N steps" window of the table, scaled as the steps were
    pre: int  # pre-training updates of the presets that pre-train
    grid: np.ndarray  # the step grid the curves are drawn on
    random: float  # the random policy's mean return
    demo_mean: float  # the demonstrations' mean score
    demo_n: int  # and their number


def budget(tb: Testbed, runs: dict[str, list[Run]], root: Path) -> Budget:
    """The budget the runs had (a sweep made with --scale has smaller ones than the config)."""
    steps = max(r.done["steps"] for rs in runs.values() for r in rs)
    planned = int(tb.overrides.get("steps", steps)) or steps
    first = max(1, round(tb.first_steps * steps / planned)) if planned else tb.first_steps
    pre = max(r.done["updates"] - r.done["steps"] for rs in runs.values() for r in rs)
    grid = np.linspace(0, steps, GRID + 1).astype(np.int64)[1:]
    random = json.loads((root / tb.name / "random.json").read_text())["mean"]
    demo_mean, demo_n = demo_score(tb)
    return Budget(steps, first, pre, grid, random, demo_mean, demo_n)


def other_step_budgets(tb: Testbed) -> dict[str, int]:
    """Variants whose interaction budget is not the testbed's (another updates-per-step ratio).

    Their returns against environment steps are not comparable with the others', so the
    step-axis tables and curves leave them out; experiments/cpu_hour.py compares them at
    equal updates.
    """
    planned = tb.overrides.get("steps")
    return {p: int(v["steps"]) for p, v in tb.variants.items()
            if "steps" in v and v["steps"] != planned}  # fmt: skip


def _analyze(tb: Testbed, root: Path, results: Path) -> str:
    apart = other_step_budgets(tb)
    runs = load_runs(root, tb)
    runs = {p: rs for p, rs in runs.items() if rs and p not in apart}
    if not runs:
        raise ValueError(f"{root / tb.name}: no finished runs of testbed {tb.name}"
                         " on its own step budget")  # fmt: skip
    b = budget(tb, runs, root)
    results.mkdir(parents=True, exist_ok=True)
    curves = plot_curves(tb, runs, b, results / f"{tb.name}_curves.png")
    ratio_rows = plot_upsample(tb, runs, b, results / f"{tb.name}_upsample.png")
    text = tables(tb, runs, b, curves, ratio_rows, root, apart)
    (results / f"{tb.name}.md").write_text(text)
    return text


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (no window)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(
    tb: Testbed, runs: dict[str, list[Run]], b: Budget, out: Path
) -> dict[str, np.ndarray]:
    """Draw the learning curves into `out`; return each interacting preset's mean curve."""
    plt = _pyplot()
    grid = b.grid
    fig, ax = plt.subplots(figsize=(10, 4.8))
    levels: list[float] = []  # what the y range must show: means and reference lines
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    curves: dict[str, np.ndarray] = {}
    for i, (p, rs) in enumerate(runs.items()):
        color = colors[i % len(colors)]
        label = f"{p} ({len(rs)} seeds)"
        if not interacts(rs):
            m, h = mean_ci([r.done["eval_mean"] for r in rs])
            ax.axhline(m, color=color, ls="--", lw=1.2, label=f"{label}, final eval")
            levels.append(m)
            if h == h:
                ax.axhspan(m - h, m + h, color=color, alpha=0.12)
            continue
        c = np.array([curve(r, grid) for r in rs])
        with np.errstate(all="ignore"):
            m = np.nanmean(c, axis=0)
            n = np.sum(np.isfinite(c), axis=0)
            sd = np.nanstd(c, axis=0, ddof=1) if len(rs) > 1 else np.zeros(len(grid))
        h = (
            np.array([t975(int(k) - 1) if k > 1 else 0.0 for k in n])
            * sd
            / np.sqrt(np.maximum(n, 1))
        )
        curves[p] = m
        levels += [float(np.nanmin(m)), float(np.nanmax(m))] if np.isfinite(m).any() else []
        ax.plot(grid, m, color=color, lw=1.6, label=label)
        ax.fill_between(grid, m - h, m + h, color=color, alpha=0.15, lw=0)
    demo_mean, random = b.demo_mean, b.random
    ax.axhline(demo_mean, color="black", ls=":", lw=1, label=f"demonstrator ({b.demo_n} episodes)")
    ax.axhline(random, color="grey", ls="-.", lw=1, label="random policy")
    ax.set(xlabel=f"environment steps (after {b.pre} pre-training updates for DQfD-style presets)",
           ylabel=f"training episode return (mean of last {SMOOTH})",
           title=tb.figure_title("mean and 95% CI over seeds"))  # fmt: skip
    lo, hi = min(levels + [demo_mean, random]), max(levels + [demo_mean, random])
    pad = 0.15 * (hi - lo) if hi > lo else 1.0
    ax.set_ylim(lo - pad, hi + pad)  # bands of few seeds are wide; the means set the range
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(out, dpi=72)
    plt.close(fig)
    return curves


RatioRow = tuple[str, int, list[int], list[tuple[float, float]]]  # preset, seeds, steps, CIs


def plot_upsample(tb: Testbed, runs: dict[str, list[Run]], b: Budget, out: Path) -> list[RatioRow]:
    """Draw the demo up-sample ratio into `out`; return its table rows (at three steps)."""
    plt = _pyplot()
    grid, steps = b.grid, b.steps
    fig, ax = plt.subplots(figsize=(10, 3.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ratio_rows: list[RatioRow] = []
    for i, (p, rs) in enumerate(runs.items()):
        with_ratio = [r for r in rs if len(r.ratio)]
        if not with_ratio or not interacts(rs) or not rs[0].done.get("steps"):
            continue
        c = np.array([np.interp(grid, r.ratio_step, r.ratio, left=np.nan) for r in with_ratio])
        with np.errstate(all="ignore"):
            m = np.nanmean(c, axis=0)
        ax.plot(grid, m, color=colors[i % len(colors)], lw=1.4, label=p)
        at = [steps // 10, steps // 2, steps]
        vals = [mean_ci([np.interp(x, r.ratio_step, r.ratio) for r in with_ratio]) for x in at]
        ratio_rows.append((p, len(with_ratio), at, vals))
    ax.axhline(1.0, color="grey", ls="--", lw=0.8)
    ax.set(xlabel="environment step", ylabel="demo up-sample ratio", yscale="log",
           title=tb.figure_title("demo share of minibatches / demo share of buffer"))  # fmt: skip
    if ratio_rows:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(out, dpi=72)
    plt.close(fig)
    return ratio_rows


def tables(
    tb: Testbed,
    runs: dict[str, list[Run]],
    b: Budget,
    curves: dict[str, np.ndarray],
    ratio_rows: list[RatioRow],
    root: Path,
    apart: dict[str, int] | None = None,
) -> str:
    """The testbed's markdown: the setup, the returns table, the up-sample table, the figures."""
    steps, first = b.steps, b.first
    lines = [
        *_setup_lines(tb, runs, b, root),
        f"| preset | seeds | return, first {first} steps | return, last {100 * LAST_FRACTION:.0f}% "
        f"(steps {int(steps * (1 - LAST_FRACTION))}-{steps}) | final eval ({tb.eval_episodes} "
        f"ep., eps 0.001) | training episodes | step it catches up with DQfD |",
        "|---|---:|---:|---:|---:|---:|---:|",
        *_return_rows(runs, b, curves),
    ]
    if apart:
        names = ", ".join(f"{p} ({n:,} steps)" for p, n in apart.items())
        lines += [
            "",
            f"Left out of this page: {names}, variants that make the same updates over another "
            f"number of steps. `python -m experiments.cpu_hour {tb.name}` compares them with "
            f"DQfD at equal updates ([{tb.name}_cpu-hour.md]({tb.name}_cpu-hour.md)); the "
            "page against the demonstrator has their evaluations.",
        ]
    if ratio_rows:
        at = ratio_rows[0][2]
        lines += [
            "",
            "Demo up-sample ratio (demo share of minibatches / demo share of the buffer):",
            "",
            "| preset | seeds | " + " | ".join(f"step {x}" for x in at) + " |",
            "|---|---:|" + "---:|" * len(at),
        ]
        for p, n, _, vals in ratio_rows:
            lines.append(f"| {p} | {n} | " + " | ".join(fmt_ci(m, h, 2) for m, h in vals) + " |")
    lines += [
        "",
        f"![{tb.title} learning curves]({tb.name}_curves.png)",
        f"![{tb.title} demo up-sample ratio]({tb.name}_upsample.png)",
        "",
    ]
    return "\n".join(lines)


def _setup_lines(tb: Testbed, runs: dict[str, list[Run]], b: Budget, root: Path) -> list[str]:
    """The table's heading and its two paragraphs: the budget and demonstrations, the machine."""
    n_runs = sum(len(rs) for rs in runs.values())
    train_s = sum(r.done["train_seconds"] for rs in runs.values() for r in rs)
    shared = {k: v for k, v in tb.overrides.items() if k not in ("pretrain_updates", "steps")}
    return [
        f"### {tb.title}",
        "",
        f"Budget per run: {b.pre} pre-training updates (presets that pre-train), {b.steps} "
        f"environment steps with one update each; other settings shared by every preset: "
        f"`{json.dumps(shared)}` (the rest are the paper's defaults). "
        f"Demonstrations: {b.demo_n} episodes of {_policy(tb)} "
        f"(mean score {b.demo_mean:.1f}); random policy: {b.random:.1f}. "
        f"Mean ± 95% t-interval over seeds.",
        "",
        f"Machine: {_machine(root / tb.name)}; {n_runs} runs, {train_s / 60:.0f} min of training "
        f"in all ({train_s / n_runs:.0f} s per run, one torch thread, two runs at a time, "
        f"on cores shared with other work). Command: `python -m experiments.run {tb.name}` "
        f"then `python -m experiments.analyze {tb.name}`.",
        "",
    ]


def _return_rows(runs: dict[str, list[Run]], b: Budget, curves: dict[str, np.ndarray]) -> list[str]:
    """One table row a preset: returns early and late, final eval, episodes, catch-up step."""
    steps, last0 = b.steps, int(b.steps * (1 - LAST_FRACTION))
    base = curves.get("dqfd")
    rows = []
    for p, rs in runs.items():
        if interacts(rs):
            f_ = fmt_ci(*mean_ci([window_mean(r, 0, b.first) for r in rs]))
            l_ = fmt_ci(*mean_ci([window_mean(r, last0, steps) for r in rs]))
            neps = f"{np.mean([r.done['episodes'] for r in rs]):.0f}"
            if p == "dqfd" or base is None:
                cu = "—"
            else:
                cu = str(catch_up(base, curves[p], b.grid))
        else:
            f_ = l_ = "no interaction"
            neps, cu = "0", "—"
        ev = fmt_ci(*mean_ci([r.done["eval_mean"] for r in rs]))
        rows.append(f"| {p} | {len(rs)} | {f_} | {l_} | {ev} | {neps} | {cu} |")
    return rows


def write_index(results: Path) -> None:
    """results/README.md: every testbed table in `results`, in the order of configs/, so a
    testbed analyzed alone keeps the others' sections."""
    names = [p.stem for p in sorted(CONFIGS.glob("*.json")) if (results / f"{p.stem}.md").exists()]
    sections = [results / f"{n}{kind}.md" for n in names for kind in ("", "_vs_demo")]
    head = [results / "versus-demo.md"] if (results / "versus-demo.md").exists() else []
    (results / "README.md").write_text(
        "# Results of the small-scale comparisons\n\n"
        "Each section is written by `python -m experiments.analyze TESTBED` from the runs of "
        "`python -m experiments.run TESTBED`; see ../README.md for the setup and the findings.\n\n"
        + "\n".join(p.read_text() for p in head + sections if p.exists())
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("testbeds", nargs="+")
    ap.add_argument("--root", default=str(RUNS))
    ap.add_argument("--results", default=str(RESULTS))
    ap.add_argument("--together", metavar="NAME",
                    help="also draw the testbeds' evaluations against their demonstrators side "
                    "by side (presets, not variants) into RESULTS/NAME.png")  # fmt: skip
    args = ap.parse_args(argv)
    from experiments.versus_demo import analyze_versus, plot_together, write_versus_demo

    try:
        versus = False
        for name in args.testbeds:
            tb = load_testbed(name)
            print(analyze(tb, Path(args.root), Path(args.results)))
            versus |= analyze_versus(tb, Path(args.root), Path(args.results)) is not None
        if versus:
            print(write_versus_demo(Path(args.results)))
        if args.together:
            path = Path(args.results) / f"{args.together}.png"
            drawn = plot_together([load_testbed(n) for n in args.testbeds], Path(args.root), path)
            print(f"{path}: {', '.join(drawn)} against their demonstrators")
        write_index(Path(args.results))
    except (ValueError, OSError) as e:
        print(f"Error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
