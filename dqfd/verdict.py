"""The verdict: a run's greedy games against the demonstrator's episodes in its demo file.

The demonstrator's worst / mean / best episode scores are taken as they are (a fixed bar); the
agent's mean gets a 95% Student-t interval over its evaluation games. In words:

- the interval's low end above the demonstrator's best: "better than your mean and your best";
- above their mean: "better than your mean", and whether the best is told apart;
- the interval's high end below their mean: "below your mean";
- otherwise: "not told apart from your mean".

A game cut by a step cap (`eval_max_steps`, `dqfd eval --max-steps`) before the game's own end
is counted and shown but kept out of the verdict; when every game was cut, the verdict uses
them and says that it rests on cut games. One game gives no interval: the verdict says so.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from datasets.env import EnvSettings

# Two-sided 95% quantiles of Student's t, df 1..30 (beyond: the Cornish-Fisher expansion).
_T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
        2.060, 2.056, 2.052, 2.048, 2.045, 2.042)  # fmt: skip


def t95(df: int) -> float:
    """The 97.5% quantile of Student's t with `df` degrees of freedom."""
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}")
    if df <= len(_T95):
        return _T95[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def interval(scores: list[float]) -> tuple[float, float, float]:
    """(mean, low, high): the mean and its 95% t interval (low = high = mean for one score)."""
    x = np.asarray(scores, np.float64)
    m = float(x.mean())
    if len(x) < 2:
        return m, m, m
    half = t95(len(x) - 1) * float(x.std(ddof=1)) / math.sqrt(len(x))
    return m, m - half, m + half


def cut_games(lengths: list[int], max_steps: int | None) -> list[bool]:
    """Which games a step cap of `max_steps` (0 or None: none) cut before their end."""
    return [bool(max_steps) and n >= int(max_steps) for n in lengths]


def demo_band(scores: list[float]) -> tuple[float, float, float]:
    """(worst, mean, best) of the demonstrator's episodes."""
    return float(min(scores)), float(np.mean(scores)), float(max(scores))


def _g(x: float) -> str:
    return f"{x:.1f}" if x != int(x) else f"{x:g}"


@dataclass
class Verdict:
    """The agent's evaluation games (scores, and which were cut) against the demonstrator's."""

    demo: list[float]
    games: list[float]
    cut: list[bool]

    def __post_init__(self) -> None:
        if not self.demo or not self.games or len(self.cut) != len(self.games):
            raise ValueError("a verdict needs the demonstrator's scores and the agent's games")

    @property
    def judged(self) -> list[float]:
        """The games the verdict rests on: the whole ones, or all when every one was cut."""
        whole = [g for g, c in zip(self.games, self.cut, strict=True) if not c]
        return whole or list(self.games)

    def words(self) -> str:
        """The verdict in words."""
        worst, mean, best = demo_band(self.demo)
        games = self.judged
        m, lo, hi = interval(games)
        if len(games) < 2:
            text = f"one game ({_g(m)}): too few to tell against your mean ({_g(mean)})"
        elif lo > best:
            text = f"better than your mean ({_g(mean)}) and your best ({_g(best)})"
        elif lo > mean:
            than_best = "below" if hi < best else "not told apart from"
            text = f"better than your mean ({_g(mean)}), {than_best} your best ({_g(best)})"
        elif hi < mean:
            text = f"below your mean ({_g(mean)})"
        else:
            text = f"not told apart from your mean ({_g(mean)})"
        if all(self.cut):
            text += "; this rests on cut games"
        return text

    def line(self) -> str:
        """One line: the agent's mean and interval, then the words."""
        m, lo, hi = interval(self.judged)
        n = len(self.judged)
        ci = f" (95% interval {lo:.1f} to {hi:.1f})" if n > 1 else ""
        cut = sum(self.cut)
        kept = f", {cut} cut game{'s' * (cut != 1)} kept out" if cut and not all(self.cut) else ""
        return f"verdict: agent {m:.1f}{ci} over {n} game{'s' * (n != 1)}{kept}: {self.words()}"

    def text(self, when: str = "", best: dict[str, Any] | None = None) -> str:
        """The verdict block: the demonstrator, the agent's games, the words; `best` (the best
        scheduled evaluation) is said as what it is."""
        worst, mean, best_demo = demo_band(self.demo)
        m, lo, hi = interval(self.judged)
        games = ", ".join(_g(g) + ("(cut)" if c else "") for g, c in
                          zip(self.games, self.cut, strict=True))  # fmt: skip
        lines = [
            f"the demonstrator: {len(self.demo)} episodes, worst {_g(worst)}, mean {mean:.1f}, "
            f"best {_g(best_demo)}",
            f"the agent{' ' + when if when else ''}: games {games}; mean {m:.1f}"
            + (f" (95% interval {lo:.1f} to {hi:.1f})" if len(self.judged) > 1 else "")
            + f", best game {_g(max(self.games))}",
        ]
        if best is not None:
            lines.append(
                f"model-best.pt: the best of {best['of']} scheduled evaluations, mean "
                f"{best['mean']:.1f} at update {best['update']}, step {best['step']} (a best of "
                f"{best['of']}, not a final score)"
            )
        lines.append(f"verdict: {self.words()}")
        return "\n".join(lines)


def demo_scores(path: str | os.PathLike, settings: EnvSettings) -> list[float]:
    """The episode scores of the demo file at `path` (from its index, no frames read); a
    ValueError naming the file when it was recorded on another game than `settings`'."""
    from datasets.reader import DemoFile

    with DemoFile(path) as demos:
        if demos.settings.game != settings.game or demos.settings.kind != settings.kind:
            raise ValueError(
                f"{path}: recorded on {demos.settings.display_name}, but the agent plays "
                f"{settings.display_name}"
            )
        scores = [float(info.score) for info in demos.episodes]
    if not scores:
        raise ValueError(f"{path}: no episodes to judge against")
    return scores
