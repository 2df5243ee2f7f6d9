"""Does the agent end up better than the person who recorded the demonstrations?

For a testbed whose runs evaluate on a schedule (`eval_every` in its overrides: the greedy
network plays `eval_games` games every so often, into each run's evals.csv), this writes into
experiments/results/:
    <testbed>_vs_demo.png   evaluation score against the run's position (pre-training updates,
                            then one update per environment step): mean over seeds and a 95%
                            t-interval band per preset, the demonstrator's worst-to-best band
                            and mean line, and the end of pre-training
    <testbed>_vs_demo.md    per preset: final evaluation, best evaluation game, the first
                            position at which the mean over seeds passes the demonstrator's
                            mean (and best), and the same per seed
and `versus_demo_table(...)` gives the one-row-per-game table the README leads with.
"""

from __future__ import annotations

import json
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dqfd.runlog import RunFiles, read_csv
from experiments.stats import fmt_ci, mean_ci, t975
from experiments.testbeds import CONFIGS, Testbed, done_file, run_dir


@dataclass
class EvalCurve:
    """One run's scheduled evaluations: the mean score at each position, and every game."""

    preset: str
    seed: int
    pretrain: int  # pre-training updates of the run
    position: np.ndarray  # (P,) sorted positions
    mean: np.ndarray  # (P,) mean score of the games at each position
    games: np.ndarray  # every evaluation game's score
    final: float  # done.json's final evaluation mean
    final_games: list[float]
    updates: np.ndarray  # (P,) the run's update count at each position (its CPU spent)


@dataclass
class Demonstrator:
    scores: list[float]

    @property
    def worst(self) -> float:
        return float(min(self.scores))

    @property
    def mean(self) -> float:
        return float(np.mean(self.scores))

    @property
    def best(self) -> float:
        return float(max(self.scores))


def demonstrator(tb: Testbed) -> Demonstrator:
    """The scores of the testbed's demonstration episodes."""
    from datasets.reader import DemoFile

    with DemoFile(tb.demo_path) as f:
        return Demonstrator([float(e.score) for e in f.episodes])


def load_curves(root: Path, tb: Testbed) -> dict[str, list[EvalCurve]]:
    """Finished runs (done.json) with evaluations, by preset in the testbed's order."""
    out: dict[str, list[EvalCurve]] = {}
    for p in tb.presets:
        for s in tb.seeds:
            d = RunFiles(run_dir(root, tb.name, p, s))
            rows = read_csv(d.evals_path)
            if not done_file(d.path).exists() or not rows:
                continue
            done = json.loads(done_file(d.path).read_text())
            pos = np.array([int(r["position"]) for r in rows])
            ret = np.array([float(r["return"]) for r in rows])
            upd = np.array([int(r["update"]) for r in rows])
            pretrain = int(upd[[int(r["step"]) == 0 for r in rows]].max())  # its last eval
            xs, first = np.unique(pos, return_index=True)
            means = np.array([ret[pos == x].mean() for x in xs])
            out.setdefault(p, []).append(EvalCurve(
                p, s, pretrain, xs, means, ret,
                float(done["eval_mean"]), [float(x) for x in done["eval_scores"]], upd[first],
            ))  # fmt: skip
    return out


def first_pass(position: np.ndarray, score: np.ndarray, level: float) -> int | None:
    """The first position whose score is above `level`, or None."""
    above = np.flatnonzero(score > level)
    return int(position[above[0]]) if above.size else None


def mean_over_seeds(runs: list[EvalCurve]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions every run has, mean over seeds, 95% t half-width) of the evaluation means."""
    common = sorted(set.intersection(*(set(r.position.tolist()) for r in runs)))
    x = np.array(common, dtype=np.int64)
    m = np.array([[r.mean[np.searchsorted(r.position, v)] for v in common] for r in runs])
    n = len(runs)
    half = t975(n - 1) * m.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.full(len(x), np.nan)
    return x, m.mean(0), half


def describe_position(pos: int | None, pretrain: int, update: int | None = None) -> str:
    """'step 1,200 (update 6,200)', 'after pre-training', 'update 800 of pre-training'
    (`update`: the run's update count there, when it is not the position)."""
    if pos is None:
        return "not within the budget"
    if pos < pretrain:
        return f"update {pos:,} of pre-training"
    if pos == pretrain:
        return "after pre-training (step 0)"
    return f"step {pos - pretrain:,} (update {pos if update is None else update:,})"


def update_at(run: EvalCurve, pos: int | None) -> int | None:
    """The run's update count at position `pos` (None for None)."""
    return None if pos is None else int(run.updates[np.searchsorted(run.position, pos)])


def _ci(values: list[float]) -> str:
    return fmt_ci(*mean_ci(values))


def analyze_versus(tb: Testbed, root: Path, results: Path) -> dict[str, Any] | None:
    """Write the testbed's figure and table; the summary row (None without evaluations)."""
    curves = load_curves(root, tb)
    if not curves:
        return None
    demo = demonstrator(tb)
    results.mkdir(parents=True, exist_ok=True)
    _plot(tb, curves, demo, results / f"{tb.name}_vs_demo.png")
    lines = [
        f"### {tb.title}: against the demonstrator",
        "",
        f"Demonstrator: {len(demo.scores)} episodes, worst {demo.worst:g}, mean {demo.mean:.1f}, "
        f"best {demo.best:g} (`{' '.join(tb.record)}`). Evaluations: greedy network (epsilon "
        f"0.001), {tb.overrides.get('eval_games', 3)} games every "
        f"{tb.overrides.get('eval_every', '?')} updates or steps; final evaluation "
        f"{tb.eval_episodes} games. Mean ± 95% t-interval over seeds.",
        "",
        "| preset | seeds | final eval | best eval game | mean over seeds first above the "
        "demonstrator's mean | ... above its best | per seed, first above its mean |",
        "|---|---:|---:|---:|---|---|---|",
    ]
    summary: dict[str, Any] = {"testbed": tb.name, "title": tb.title, "demo": demo.scores,
                               "presets": {}}  # fmt: skip
    for p, runs in curves.items():
        pre = runs[0].pretrain
        x, m, _ = mean_over_seeds(runs)
        best_game = max(max(r.games.max(), max(r.final_games)) for r in runs)
        passes_mean = first_pass(x, m, demo.mean)
        passes_best = first_pass(x, m, demo.best)
        def said(r: EvalCurve, pos: int | None) -> str:
            return describe_position(pos, r.pretrain, update_at(r, pos))

        per_seed = ", ".join(
            f"s{r.seed}: {said(r, first_pass(r.position, r.mean, demo.mean))}" for r in runs
        )
        final = [r.final for r in runs]
        lines.append(
            f"| {p} | {len(runs)} | {_ci(final)} | {best_game:g} | "
            f"{said(runs[0], passes_mean)} | {said(runs[0], passes_best)} | {per_seed} |"
        )
        summary["presets"][p] = {"final": final, "best_game": best_game, "pretrain": pre,
                                 "passes_mean": passes_mean, "seeds": len(runs),
                                 "passes_mean_update": update_at(runs[0], passes_mean)}  # fmt: skip
    lines += ["", f"![{tb.title} against the demonstrator]({tb.name}_vs_demo.png)", ""]
    (results / f"{tb.name}_vs_demo.md").write_text("\n".join(lines))
    (results / f"{tb.name}_vs_demo.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def _draw(ax: Any, curves: dict[str, list[EvalCurve]], demo: Demonstrator, title: str,
          legend_outside: bool = True) -> None:
    """One testbed's evaluations on `ax`: a line and 95% band per preset over the
    demonstrator's worst-to-best band and mean, and the end of pre-training."""
    import matplotlib.pyplot as plt

    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ax.axhspan(demo.worst, demo.best, color="black", alpha=0.08,
               label=f"demonstrator, worst to best of {len(demo.scores)} episodes")  # fmt: skip
    ax.axhline(demo.mean, color="black", ls=":", lw=1.2, label="demonstrator mean")
    pre = max(r.pretrain for rs in curves.values() for r in rs)
    levels = [demo.worst, demo.best]  # the means and the band set the y range, not wide CIs
    for i, (p, runs) in enumerate(curves.items()):
        x, m, h = mean_over_seeds(runs)
        c = colors[i % len(colors)]
        n = len(runs)
        ax.plot(x, m, "-o", ms=3, color=c, lw=1.6, label=f"{p} ({n} seed{'s' if n > 1 else ''})")
        if np.isfinite(h).any():
            ax.fill_between(x, m - h, m + h, color=c, alpha=0.15, lw=0)
        levels += [float(m.min()), float(m.max())]
    lo, hi = min(levels), max(levels)
    pad = 0.15 * (hi - lo) if hi > lo else 1.0
    ax.set_ylim(lo - pad, hi + pad)
    if pre:
        ax.axvline(pre, color="grey", ls="--", lw=0.8)
        ax.text(pre, ax.get_ylim()[1], " interaction starts", va="top", fontsize=7, color="grey")
    ax.set(xlabel="updates (pre-training, then one per environment step)",
           ylabel="evaluation score (game points)", title=title)  # fmt: skip
    if legend_outside:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    else:
        ax.legend(fontsize=7, loc="lower right")


def _plot(tb: Testbed, curves: dict[str, list[EvalCurve]], demo: Demonstrator, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.6))
    _draw(ax, curves, demo, tb.figure_title("greedy evaluation against the demonstrator"))
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def plot_together(testbeds: list[Testbed], root: Path, path: Path) -> list[str]:
    """One figure with a panel per testbed that has finished evaluated runs: its named presets
    (variants left out) against its demonstrator. The testbeds drawn; ValueError if none."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = []
    for tb in testbeds:
        curves = {p: rs for p, rs in load_curves(root, tb).items() if p not in tb.variants}
        if curves:
            drawn.append((tb, curves))
    if not drawn:
        names = ", ".join(tb.name for tb in testbeds)
        raise ValueError(f"no finished runs with scheduled evaluations in {root} for {names}")
    fig, axes = plt.subplots(1, len(drawn), figsize=(5.2 * len(drawn), 4.4), squeeze=False)
    for ax, (tb, curves) in zip(axes[0], drawn, strict=True):
        title = textwrap.fill(tb.title.split(",")[0], 40)  # the game; the rest is shared
        _draw(ax, curves, demonstrator(tb), title, legend_outside=False)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return [tb.name for tb, _ in drawn]


_WORDS = {"above": "above", "below": "below", "within": "not told apart from"}


def _side(values: list[float], level: float) -> str:
    """"above" or "below" `level` when the 95% t-interval of `values`' mean is wholly on that
    side, else "within" (one value, no interval: its side)."""
    m, h = mean_ci(values)
    h = 0.0 if h != h else h
    return "above" if m - h > level else "below" if m + h < level else "within"


def versus_demo_table(summaries: list[dict[str, Any]]) -> str:
    """One row per game: demonstrator, imitation's final score, DQfD's, when DQfD passes."""
    lines = [
        "| game | demonstrator worst / mean / best | imitation, final | DQfD, final | DQfD first "
        "above the demonstrator's mean | DQfD's best game | verdict |",
        "|---|---|---:|---:|---|---:|---|",
    ]
    for s in summaries:
        title, demo, ps = s["title"], Demonstrator(s["demo"]), s["presets"]
        im, dq = ps.get("imitation"), ps.get("dqfd")
        im_s = _ci(im["final"]) if im else "-"
        if dq is None:
            lines.append(f"| {title} | {demo.worst:g} / {demo.mean:.1f} / {demo.best:g} | "
                         f"{im_s} | - | - | - | no DQfD runs yet |")  # fmt: skip
            continue
        if _side(dq["final"], demo.best) == "above":
            verdict = "DQfD above the demonstrator's best episode"
        else:
            verdict = f"DQfD {_WORDS[_side(dq['final'], demo.mean)]} the demonstrator's mean"
        if im:
            verdict += f"; imitation {_WORDS[_side(im['final'], demo.mean)]} it"
        passed = describe_position(dq["passes_mean"], dq["pretrain"], dq.get("passes_mean_update"))
        lines.append(
            f"| {title} | {demo.worst:g} / {demo.mean:.1f} / {demo.best:g} | {im_s} | "
            f"{_ci(dq['final'])} | {passed} | "
            f"{dq['best_game']:g} | {verdict} ({dq['seeds']} DQfD "
            f"seed{'s' if dq['seeds'] != 1 else ''}) |"
        )
    return "\n".join(lines)


def write_versus_demo(results: Path) -> str:
    """results/versus-demo.md: `versus_demo_table` of every testbed analyzed so far (their
    <testbed>_vs_demo.json), in the order of experiments/configs/."""
    names = [p.stem for p in sorted(CONFIGS.glob("*.json"))]
    found = {p.name[: -len("_vs_demo.json")]: p for p in results.glob("*_vs_demo.json")}
    order = [n for n in names if n in found] + sorted(set(found) - set(names))
    summaries = [json.loads(found[n].read_text()) for n in order]
    text = (
        "### Better than the demonstrator?\n\n"
        "Per game: the demonstration episodes' scores, the final greedy evaluation of imitation "
        "and of DQfD (mean ± 95% t-interval over seeds), the first point of DQfD's evaluation "
        "curve (mean over seeds) above the demonstrator's mean, and DQfD's best evaluation game."
        "\n\n" + versus_demo_table(summaries) + "\n"
    )
    (results / "versus-demo.md").write_text(text)
    return text
