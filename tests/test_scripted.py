"""Scripted Atari demonstrators that read RAM: Pong, Freeway, Boxing, and Breakout's serve.

Pong and Freeway record headless through `dqfd record` and check the score: a whole game of
Pong (1-3 s), the first 450 steps of Freeway (a whole game takes 3-9 s on this machine).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from click.testing import CliRunner

from cli import main
from datasets.env import make_env, settings_for
from datasets.episode import rollout
from datasets.reader import DemoFile
from datasets.validate import validate
from recorder.scripted import (
    BOXING_ARM,
    BOXING_ENEMY_SCORE,
    BOXING_PLAYER_X,
    BOXING_PLAYER_Y,
    BOXING_SCORE,
    BREAKOUT_BALL_Y,
    FREEWAY_CHICKEN_Y,
    PONG_PADDLE,
    _action_ids,
    _pong_paddle,
    make_scripted,
)


def record(tmp_path, game: str, *args: str):
    out = tmp_path / f"{game}.h5"
    r = CliRunner().invoke(
        main,
        ["record", "--game", game, "--policy", f"scripted:{game}", "--headless", "--seed", "0",
         "--out", str(out), *args],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert validate(out).ok
    with DemoFile(out) as demos:
        (info,) = demos.episodes
        assert info.source == f"policy:scripted:{game}"
        return info, demos.load(0)


def watching(env: Any, policy, address: int, log: list):
    """`policy`, noting (RAM[address] before the step, action) at every step."""

    def act(obs, info):
        action = policy(obs, info)
        log.append((int(env.ale.getRAM()[address]), action))
        return action

    return act


def test_pong_wins_a_whole_game_through_the_cli(tmp_path):
    info, ep = record(tmp_path, "pong")
    # A game ends at 21 points; random play loses about -20.7, tracking the ball's y -13 to -21.
    assert info.end_reason == "game_over"
    assert info.score >= 15, info.score  # measured 21-0 on seeds 0-12
    assert int((ep.rewards < 0).sum()) <= 3


def test_pong_paddle_model_predicts_the_paddle_with_its_momentum():
    env = make_env(settings_for("pong"))
    env.reset(seed=0)
    noop, up, down = _action_ids(env, "NOOP", "RIGHT", "LEFT")
    rng = np.random.default_rng(0)
    errors, naive = [], []
    for _ in range(12):
        for _ in range(8):  # let the paddle come to rest: then the controller is where it is
            env.step(noop)
        y0 = float(env.ale.getRAM()[PONG_PADDLE])
        phase = (env.ale.getEpisodeFrameNumber() + 1) % 2
        moves = rng.integers(-1, 2, size=8).astype(float)
        for k, move in enumerate(moves, 1):
            env.step({-1: up, 0: noop, 1: down}[int(move)])
            actual = int(env.ale.getRAM()[PONG_PADDLE])
            predicted = _pong_paddle(y0, y0, y0, moves[None], 4 * k, phase)[0][0]
            errors.append(abs(predicted - actual))
            naive.append(abs(np.clip(y0 + 23 * moves[:k].sum(), 38, 203) - actual))
    assert np.mean(errors) < 1.5 and max(errors) <= 5, (np.mean(errors), max(errors))
    assert np.mean(naive) > 5 * np.mean(errors)  # a paddle without momentum is far off


def test_freeway_keeps_the_pace_of_32_a_game_through_the_cli(tmp_path):
    # 0.5 emulator minutes = 450 steps (a whole game, 2,043 steps, takes 3-9 s here).
    info, ep = record(tmp_path, "freeway", "--max-minutes", "0.5")
    assert info.end_reason == "time_limit" and 440 < ep.length <= 450  # less the no-op start
    assert info.score >= 6, info.score  # measured 7 (32 a whole game); always UP: 3


def test_freeway_chicken_waits_for_gaps_instead_of_being_hit():
    settings = settings_for("freeway", max_episode_frames=1800)
    env = make_env(settings)
    up, noop, down = _action_ids(env, "UP", "NOOP", "DOWN")

    def play(policy):
        log: list = []
        ep = rollout(settings, watching(env, policy, FREEWAY_CHICKEN_Y, log), 1, "t", env=env)
        ys = np.array([y for y, _ in log] + [int(env.ale.getRAM()[FREEWAY_CHICKEN_Y])])
        actions = np.array([a for _, a in log])
        # A hit pushes the chicken down for several steps; a point puts it back at y = 6.
        drop = (ys[1:] < ys[:-1]) & (ys[1:] != 6) & (actions != down)
        hits = int(np.sum(drop & ~np.concatenate([[False], drop[:-1]])))
        return ep, hits

    scripted, scripted_hits = play(make_scripted("freeway", env))
    always_up, up_hits = play(lambda obs, info: up)
    assert up_hits >= 3, up_hits  # the detector sees hits (measured 6 for seed 1)
    assert scripted_hits == 0
    assert scripted.score >= always_up.score
    assert np.mean(scripted.actions == noop) > 0.05  # it waits


def test_breakout_waits_with_fire_so_every_serve_follows_from_the_screen():
    settings = settings_for("breakout")
    env = make_env(settings)
    (fire,) = _action_ids(env, "FIRE")
    log: list = []
    ep = rollout(settings, watching(env, make_scripted("breakout", env), BREAKOUT_BALL_Y, log), 0,
                 "t", env=env)  # fmt: skip
    assert ep.end_reason == "game_over" and ep.score >= 300, ep.score  # measured 332
    no_ball = [a for ball_y, a in log if ball_y == 0]
    # With no ball in play it serves at once (often within the step that lost the ball).
    assert no_ball and all(a == fire for a in no_ball)
    # FIRE is the idle action: no NOOP, and FIRE the most common action (was 0.2%).
    assert np.mean(ep.actions == fire) > 0.4 and not np.any(ep.actions == 0)
    # No endless loop without points (one lasted 8,000 steps before the stall dead band).
    scoring = np.flatnonzero(ep.rewards)
    assert np.diff(np.concatenate([[0], scoring, [ep.length]])).max() < 1000


def test_boxing_ram_moves_with_the_keys_and_the_arm_with_fire():
    env = make_env(settings_for("boxing"))
    env.reset(seed=0)
    noop, fire, right, down = _action_ids(env, "NOOP", "FIRE", "RIGHT", "DOWN")

    def after(action: int, n: int) -> np.ndarray:
        for _ in range(n):
            env.step(action)
        return env.ale.getRAM().astype(int)

    ram = after(noop, 1)
    moved = after(right, 3)  # 4 units a step, unless the opponent is in the way
    assert moved[BOXING_PLAYER_X] - ram[BOXING_PLAYER_X] >= 8, (ram[32:36], moved[32:36])
    lowered = after(down, 3)
    assert lowered[BOXING_PLAYER_Y] - moved[BOXING_PLAYER_Y] >= 8
    assert after(noop, 12)[BOXING_ARM] == 0
    assert after(fire, 4)[BOXING_ARM] >= 64  # out within 3-4 steps of FIRE (frame phase)
    assert 0 < after(noop, 2)[BOXING_ARM] < 64  # and comes back once it is released
    assert after(noop, 10)[BOXING_ARM] == 0


def test_boxing_outpunches_the_computer_where_noop_and_random_do_not():
    # 300 steps (a game is 1,780, or less by knockout); measured 13-30 on seeds 0-3
    settings = settings_for("boxing", max_episode_frames=1200)
    env = make_env(settings)
    rng = np.random.default_rng(0)
    scripted = rollout(settings, make_scripted("boxing", env), 0, "t", env=env)
    ram = env.ale.getRAM()
    # the scores in RAM are BCD and agree with the rewards
    ours, theirs = (int(f"{ram[a]:x}") for a in (BOXING_SCORE, BOXING_ENEMY_SCORE))
    assert ours - theirs == scripted.score and ours > 2 * theirs, (ours, theirs)
    noop = rollout(settings, lambda obs, info: 0, 0, "t", env=env)
    random = rollout(settings, lambda obs, info: int(rng.integers(18)), 0, "t", env=env)
    assert scripted.score >= 15, scripted.score  # measured 28
    assert noop.score < 0 and random.score <= 3, (noop.score, random.score)  # -6, -1


def test_boxing_wins_by_knockout_through_the_cli(tmp_path):
    info, ep = record(tmp_path, "boxing")
    # knockout at 100 points, before the 2-minute clock (1,780 steps); measured 84 in 1,209
    assert info.end_reason == "game_over" and ep.length < 1500, ep.length
    assert info.score >= 60, info.score


def test_record_help_names_the_registrys_games():
    from recorder.human import GAMES as HUMAN_GAMES
    from recorder.scripted import GAMES

    text = " ".join(CliRunner().invoke(main, ["record", "--help"]).output.split())
    assert f"scripted:<name> ({', '.join(sorted(GAMES))})" in text, text
    assert f"games {', '.join(sorted(HUMAN_GAMES))};" in text, text
