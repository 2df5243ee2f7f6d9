"""What a CPU hour buys (issue 28): DQfD's variants at equal updates, game by game.

    python -m experiments.cpu_hour pong-human breakout-human

For each testbed, the variants named by `--presets` (by default dqfd and every variant of the
testbed) are compared at the same number of updates, so at about the same CPU time: per
variant, the seeds finished, the final evaluation (done.json, mean ± 95% t-interval over
seeds), the best scheduled evaluation (each seed's best mean of `eval_games` games, averaged),
the last scheduled evaluation, and the seconds a run took (with the CPU each ran on); then
each variant against DQfD: the difference of the final means with its 95% Welch interval, and
whether it is told apart. Writes experiments/results/cpu-hour.md and cpu-hour.png
(`<testbed>_cpu-hour` for one testbed; `--out` names another stem; the figure: the
evaluations against the updates, over the demonstrator's band, one panel per game).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dqfd.runlog import RunFiles
from experiments.stats import fmt_ci, mean_ci, t975
from experiments.testbeds import REPO, RUNS, Testbed, done_file, load_testbed, run_dir
from experiments.versus_demo import EvalCurve, demonstrator, load_curves, mean_over_seeds

RESULTS = REPO / "experiments" / "results"
BASELINE = "dqfd"


def welch(a: list[float], b: list[float]) -> tuple[float, float]:
    """mean(a) - mean(b) and the half-width of its 95% Welch t-interval (nan below 2 each)."""
    if len(a) < 2 or len(b) < 2:
        return float(np.mean(a) - np.mean(b)), math.nan
    va, vb = np.var(a, ddof=1) / len(a), np.var(b, ddof=1) / len(b)
    se2 = va + vb
    if se2 == 0:
        return float(np.mean(a) - np.mean(b)), 0.0
    df = se2**2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))  # Welch-Satterthwaite
    return float(np.mean(a) - np.mean(b)), t975(max(1, int(df))) * math.sqrt(se2)


def told_apart(diff: float, half: float) -> str:
    """'better' / 'worse' when the interval excludes 0, else 'not told apart'."""
    if half != half:
        return "one seed: not told apart"
    return "better" if diff - half > 0 else "worse" if diff + half < 0 else "not told apart"


def run_facts(root: Path, tb: Testbed, preset: str, seeds: list[int]) -> dict[str, Any]:
    """Seconds, updates, steps and CPUs of the finished runs of `preset`."""
    secs, cpus, updates, steps = [], set(), set(), set()
    for s in seeds:
        d = run_dir(root, tb.name, preset, s)
        if not done_file(d).exists():
            continue
        done = json.loads(done_file(d).read_text())
        secs.append(float(done["train_seconds"]))
        updates.add(int(done["updates"]))
        steps.add(int(done["steps"]))
        cpus.add(json.loads(RunFiles(d).config_path.read_text()).get("cpu", "CPU not recorded"))
    return {"seconds": secs, "cpus": sorted(cpus), "updates": sorted(updates),
            "steps": sorted(steps)}  # fmt: skip


def game_table(tb: Testbed, curves: dict[str, list[EvalCurve]], root: Path) -> list[str]:
    """The testbed's table and its verdicts, as markdown lines."""
    demo = demonstrator(tb)
    cap = tb.overrides.get("eval_max_steps", tb.eval_max_steps)
    cut = f"cut at {cap} steps" if cap else "whole games"  # 0 or None: ALE's own limit
    lines = [
        f"### {tb.title}",
        "",
        f"Demonstrator worst / mean / best: {demo.worst:g} / {demo.mean:.1f} / {demo.best:g}. "
        f"Scheduled evaluations: {tb.overrides.get('eval_games', 3)} games every "
        f"{tb.overrides.get('eval_every', '?')} steps ({cut}); final: {tb.eval_episodes} games.",
        "",
        "| variant | seeds | updates | steps | final eval | best scheduled eval | last "
        "scheduled eval | final - DQfD's (95% Welch) | s per run | CPU |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|---|",
    ]
    base = [r.final for r in curves.get(BASELINE, [])]
    for p, runs in curves.items():
        facts = run_facts(root, tb, p, [r.seed for r in runs])
        final = [r.final for r in runs]
        best = [float(r.mean.max()) for r in runs]
        last = [float(r.mean[-1]) for r in runs]
        if p == BASELINE or not base:
            versus = "-"
        else:
            d, h = welch(final, base)
            versus = f"{fmt_ci(d, h)}: {told_apart(d, h)}"
        lines.append(
            f"| {p} | {len(runs)} | {'/'.join(f'{u:,}' for u in facts['updates'])} | "
            f"{'/'.join(f'{s:,}' for s in facts['steps'])} | {fmt_ci(*mean_ci(final))} | "
            f"{fmt_ci(*mean_ci(best))} | {fmt_ci(*mean_ci(last))} | {versus} | "
            f"{np.mean(facts['seconds']):,.0f} | {', '.join(facts['cpus'])} |"
        )
    return lines


def plot(panels: list[tuple[Testbed, dict[str, list[EvalCurve]]]], path: Path) -> None:
    """The evaluations (mean over seeds) against the updates, one panel per testbed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.2), squeeze=False)
    for ax, (tb, curves) in zip(axes[0], panels, strict=True):
        demo = demonstrator(tb)
        ax.axhspan(demo.worst, demo.best, color="black", alpha=0.08, label="demonstrator band")
        ax.axhline(demo.mean, color="black", ls=":", lw=1.2, label="demonstrator mean")
        for p, runs in curves.items():
            x, m, h = mean_over_seeds(runs)
            u = runs[0].updates[np.searchsorted(runs[0].position, x)]
            ax.plot(u, m, "-o", ms=3, lw=1.5, label=f"{p} ({len(runs)} seeds)")
            if np.isfinite(h).any():
                ax.fill_between(u, m - h, m + h, alpha=0.12, lw=0)
        ax.set(xlabel="updates (the CPU time spent)", ylabel="evaluation score",
               title=tb.figure_title())  # fmt: skip
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def default_out(names: list[str]) -> str:
    """The file stem: `<testbed>_cpu-hour` for one testbed, `cpu-hour` for several."""
    return f"{names[0]}_cpu-hour" if len(names) == 1 else "cpu-hour"


def cpu_hour(
    names: list[str], presets: list[str] | None, root: Path, results: Path, out: str | None = None
) -> str:
    """Write results/<out>.md and .png for testbeds `names` (`out`: `default_out`); the
    markdown."""
    out = out or default_out(names)
    panels = []
    lines = [
        "## What a CPU hour buys: DQfD's variants at equal updates",
        "",
        "Every variant of a game makes the same number of updates (so about the same CPU "
        "time); means ± 95% t-intervals over seeds. `python -m experiments.cpu_hour "
        f"{' '.join(names)}{'' if out == default_out(names) else f' --out {out}'}`.",
        "",
    ]
    for name in names:
        tb = load_testbed(name)
        keep = presets or [BASELINE, *tb.variants]
        curves = {p: rs for p, rs in load_curves(root, tb).items() if p in keep}
        if not curves:
            lines += [f"### {tb.title}", "", "No finished runs yet.", ""]
            continue
        panels.append((tb, curves))
        lines += [*game_table(tb, curves, root), ""]
    results.mkdir(parents=True, exist_ok=True)
    if panels:
        plot(panels, results / f"{out}.png")
        lines += [f"![Evaluations against updates, per game]({out}.png)", ""]
    text = "\n".join(lines)
    (results / f"{out}.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("testbeds", nargs="+")
    ap.add_argument("--presets", help="comma-separated (default: dqfd and the variants)")
    ap.add_argument("--root", type=Path, default=RUNS)
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--out", help="file stem under --results (default: see default_out)")
    args = ap.parse_args(argv)
    try:
        keep = args.presets.split(",") if args.presets else None
        print(cpu_hour(args.testbeds, keep, args.root, args.results, args.out))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
