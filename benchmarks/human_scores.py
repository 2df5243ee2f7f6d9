"""Scores of the simulated human players (recorder/human.py) against published human scores.

    .venv/bin/python -m benchmarks.human_scores [--games pong,breakout,freeway,boxing]
        [--skills average,novice,expert] [--episodes 12] [--set noise=1.2 ...]

Plays whole games headless at full speed (episode seeds 0..N-1, recorder seed 0, the
recorder's default 20-minute episode limit) and prints a markdown table: mean, worst and
best score per game and skill beside the human tester's score of Mnih et al. 2015,
Extended Data Table 2. `--set name=value` changes a Skill parameter (for calibration).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from datasets.env import FRAMES_PER_SECOND, make_env, settings_for
from datasets.episode import rollout
from recorder.human import GAMES, HUMAN_REFERENCE, HumanPlayer, with_skill


def play(game: str, skill: str, episodes: int, changes: dict[str, float]) -> list[float]:
    """Scores of `episodes` whole games (seeds 0..episodes-1)."""
    settings = settings_for(GAMES[game].ale_game, max_episode_frames=20 * 60 * FRAMES_PER_SECOND)
    env = make_env(settings)
    player = HumanPlayer(game, with_skill(skill, **changes), env, seed=0)
    return [rollout(settings, player, k, "bench", env=env).score for k in range(episodes)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--games", default="pong,breakout,freeway,boxing")
    p.add_argument("--skills", default="average,novice,expert")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    a = p.parse_args()
    changes = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    print("| game | skill | games | mean | worst | best | human tester (Mnih et al. 2015) |")
    print("|---|---|---|---|---|---|---|")
    for game in a.games.split(","):
        for skill in a.skills.split(","):
            t0 = time.perf_counter()
            scores = np.array(play(game, skill, a.episodes, changes))
            print(
                f"| {game} | {skill} | {len(scores)} | {scores.mean():.1f} | {scores.min():g} | "
                f"{scores.max():g} | {HUMAN_REFERENCE[game]} |",
                flush=True,
            )
            print(f"<!-- {game} {skill}: {' '.join(f'{s:g}' for s in scores)}; "
                  f"{time.perf_counter() - t0:.0f} s -->", file=sys.stderr, flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
