"""The verdict against the demonstrator: the t interval and the words by hand, cut games kept
out, and the verdict that `dqfd train` and `dqfd eval` print, checked against the demo file's
scores and the games in evals.csv."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import SAMPLE, rows, write_demos

from cli import main
from datasets.env import settings_for
from datasets.reader import DemoFile
from dqfd.verdict import Verdict, cut_games, demo_scores, interval, t95

DEMO = [4.0, 7.0, 11.0]  # worst 4, mean 7.3, best 11


def test_t_quantiles_are_students():
    assert t95(1) == 12.706 and t95(2) == 4.303 and t95(30) == 2.042
    # beyond the table: the Cornish-Fisher expansion against the exact quantiles
    for df, exact in ((40, 2.0211), (60, 2.0003), (120, 1.9799), (1000, 1.9623)):
        assert t95(df) == pytest.approx(exact, abs=2e-3)
    with pytest.raises(ValueError):
        t95(0)


def test_the_interval_by_hand():
    m, lo, hi = interval([1.0, 2.0, 3.0])  # mean 2, sd 1, half = 4.303 / sqrt(3)
    assert (m, lo, hi) == pytest.approx((2.0, 2 - 4.303 / math.sqrt(3), 2 + 4.303 / math.sqrt(3)))
    assert interval([5.0]) == (5.0, 5.0, 5.0)


@pytest.mark.parametrize(
    "games, words",
    [
        ([14, 15, 16], "better than your mean (7.3) and your best (11)"),  # low end 12.5
        ([12, 13, 14], "better than your mean (7.3), not told apart from your best (11)"),
        ([9.9, 10, 10.1], "better than your mean (7.3), below your best (11)"),
        ([1, 2, 3], "below your mean (7.3)"),  # high end 4.5
        ([5, 8, 11], "not told apart from your mean (7.3)"),  # 8 +- 7.5
        ([30], "one game (30): too few to tell against your mean (7.3)"),
    ],
)
def test_the_words(games, words):
    assert Verdict(DEMO, games, [False] * len(games)).words() == words


def test_cut_games_are_shown_and_kept_out():
    v = Verdict(DEMO, [40.0, 12.0, 14.0, 13.0], [True, False, False, False])
    assert v.judged == [12.0, 14.0, 13.0]  # the cut 40 is not counted for the agent
    assert v.words() == "better than your mean (7.3), not told apart from your best (11)"
    assert "1 cut game kept out" in v.line() and "40(cut)" in v.text()
    every = Verdict(DEMO, [1.0, 2.0, 3.0], [True] * 3)
    assert every.words() == "below your mean (7.3); this rests on cut games"
    assert cut_games([100, 50, 100], 100) == [True, False, True]
    assert cut_games([100, 50], None) == cut_games([100, 50], 0) == [False, False]


def test_demo_scores_are_the_files_and_another_game_is_refused(tmp_path):
    with DemoFile(SAMPLE) as demos:
        want = [float(np.sum(demos.load(i).rewards)) for i in range(len(demos))]
    assert demo_scores(SAMPLE, settings_for("breakout")) == want
    with pytest.raises(ValueError, match="recorded on Breakout, but the agent plays Pong"):
        demo_scores(SAMPLE, settings_for("pong"))


@pytest.fixture(scope="module")
def verdict_run(tmp_path_factory) -> tuple[Path, str]:
    """A run on the sample demos through the CLI (quiet: the verdict is printed all the same),
    its end evaluation cut at 30 steps."""
    out = tmp_path_factory.mktemp("verdict") / "run"
    r = CliRunner().invoke(main, ["train", "--demos", str(SAMPLE), "--out", str(out), "--quiet",
                                  "--pretrain-updates", "20", "--steps", "0", "--eval-games", "2",
                                  "--eval-max-steps", "30", "--batch-size", "8"])  # fmt: skip
    assert r.exit_code == 0, r.output
    return out, r.output


def test_train_ends_with_the_verdict_of_its_last_games(verdict_run):
    out, output = verdict_run
    games = [float(r["return"]) for r in rows(out / "evals.csv") if r["update"] == "20"]
    assert len(games) == 2  # the end of the run, played although no schedule was given
    want = Verdict(demo_scores(SAMPLE, settings_for("breakout")), games, [True, True])
    assert want.text().splitlines()[0] in output  # the demonstrator: 3 episodes, ..., 427
    assert "the demonstrator: 3 episodes, worst 302, mean 351.7, best 427" in output
    assert f"verdict: {want.words()}" in output and "rests on cut games" in output
    assert (out / "model-best.pt").exists()
    assert "model-best.pt: the best of 1 scheduled evaluations" in output


def test_eval_prints_the_verdict_against_the_runs_demos_or_another_file(verdict_run, tmp_path):
    out, _ = verdict_run
    r = CliRunner().invoke(main, ["eval", str(out / "model-best.pt"), "--episodes", "2",
                                  "--max-steps", "25"])  # fmt: skip
    assert r.exit_code == 0, r.output
    scores = [float(x) for x in re.findall(r"episode \d/2: (\S+) points", r.output)]
    want = Verdict(demo_scores(SAMPLE, settings_for("breakout")), scores, [True, True])
    assert want.text() in r.output
    other = write_demos(tmp_path / "mine.h5", "breakout", 2, max_steps=30, seed=4)
    r = CliRunner().invoke(main, ["eval", str(out), "--episodes", "1", "--max-steps", "20",
                                  "--against", str(other)])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "the demonstrator: 2 episodes" in r.output
    pong = write_demos(tmp_path / "pong.h5", "pong", 1, max_steps=10)
    r = CliRunner().invoke(main, ["eval", str(out), "--episodes", "1", "--against", str(pong)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert r.output.strip().splitlines() == [
        f"Error: --against: {pong}: recorded on Pong, but the agent plays Breakout"
    ]  # refused before any game was played
