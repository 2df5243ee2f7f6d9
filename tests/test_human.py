"""Simulated human players (recorder/human.py): the model's numbers, and `record --policy human:`.

Breakout games of the model are short (300-900 steps, well under a second); one Freeway
game is 2,048 steps (about 3 s here), so Freeway is recorded for part of a game.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from click.testing import CliRunner

from cli import main
from datasets.env import make_env, settings_for
from datasets.episode import rollout
from datasets.reader import DemoFile
from datasets.validate import validate
from recorder.headless import resolve_policy
from recorder.human import (
    MIN_HOLD_STEPS,
    SKILLS,
    STEP_S,
    HumanPlayer,
    hold_steps,
    reaction_delays,
)
from recorder.scripted import _hold_plans


def record(tmp_path, game: str, *args: str, policy: str | None = None):
    out = tmp_path / f"{game}.h5"
    r = CliRunner().invoke(
        main,
        ["record", "--game", game, "--policy", policy or f"human:{game}", "--headless",
         "--seed", "0", "--out", str(out), *args],
    )  # fmt: skip
    return r, out


def runs(actions: np.ndarray) -> np.ndarray:
    """Lengths of the runs of equal actions."""
    edges = np.flatnonzero(np.diff(actions)) + 1
    return np.diff(np.concatenate([[0], edges, [len(actions)]]))


def test_reaction_delays_follow_the_stated_lognormal():
    skill = SKILLS["average"]
    d = reaction_delays(skill, np.random.default_rng(0), 20_000) * STEP_S
    # median 220 ms (a 4-step delay is 267 ms); whole steps, so within half a step
    assert abs(np.median(d) - skill.rt_median_s) <= STEP_S / 2, np.median(d)
    expected_mean = skill.rt_median_s * np.exp(skill.rt_sigma**2 / 2)
    assert abs(d.mean() - expected_mean) < 0.01, d.mean()
    # lognormal quantiles: median * exp(sigma * z), z = -1.2816 / +1.2816 for 10% / 90%
    for q, z in ((10, -1.2816), (90, 1.2816)):
        want = skill.rt_median_s * np.exp(skill.rt_sigma * z)
        assert abs(np.percentile(d, q) - want) <= STEP_S, (q, np.percentile(d, q), want)
    assert 3 <= np.mean(d / STEP_S) <= 5  # the 3-5 steps a person's reaction takes
    novice = reaction_delays(SKILLS["novice"], np.random.default_rng(0), 20_000)
    expert = reaction_delays(SKILLS["expert"], np.random.default_rng(0), 20_000)
    assert expert.mean() < d.mean() / STEP_S < novice.mean()


def test_holds_are_at_least_two_steps():
    h = hold_steps(SKILLS["average"], np.random.default_rng(0), 10_000)
    assert h.min() == MIN_HOLD_STEPS == 2 and np.mean(h == 2) > 0.5


def test_no_key_is_held_shorter_than_the_minimum_and_episodes_vary_by_seed():
    settings = settings_for("breakout")
    env = make_env(settings)
    player = HumanPlayer("breakout", "average", env, seed=0)
    a, b, a2 = (rollout(settings, player, s, "t", env=env) for s in (3, 4, 3))
    for ep in (a, b):
        r = runs(ep.actions)
        # only the last run can be cut short, by the episode's end
        assert r[:-1].min() >= MIN_HOLD_STEPS, np.flatnonzero(r[:-1] < MIN_HOLD_STEPS)
        assert len(r) > 50  # it does press keys
    assert np.array_equal(a.actions, a2.actions) and a.score == a2.score  # same seed, same game
    assert a.length != b.length or not np.array_equal(a.actions, b.actions)
    # the recorder's seed matters too
    other = HumanPlayer("breakout", "average", env, seed=1)
    c = rollout(settings, other, 3, "t", env=env)
    assert c.length != a.length or not np.array_equal(c.actions, a.actions)


def test_breakout_scores_like_a_person_and_skill_orders_the_scores():
    settings = settings_for("breakout")
    env = make_env(settings)

    def scores(skill: str, n: int) -> np.ndarray:
        player = HumanPlayer("breakout", skill, env, seed=0)
        return np.array([rollout(settings, player, k, "t", env=env).score for k in range(n)])

    average = scores("average", 6)
    # human tester 31.8 (Mnih et al. 2015); the scripted demonstrator 332-359, random ~2
    assert 10 <= average.mean() <= 60 and average.max() - average.min() >= 5, average
    assert scores("novice", 4).mean() < average.mean() < scores("expert", 4).mean()


def test_pong_through_the_cli_is_beatable(tmp_path):
    r, out = record(tmp_path, "pong", policy="human:pong:expert")
    assert r.exit_code == 0, r.output
    assert validate(out).ok
    with DemoFile(out) as demos:
        (info,) = demos.episodes
        ep = demos.load(0)
    assert info.source == "policy:human:pong:expert" and info.end_reason == "game_over"
    assert int((ep.rewards < 0).sum()) >= 5  # the scripted demonstrator loses no point
    assert int((ep.rewards > 0).sum()) >= 10  # and a random policy wins about one
    assert runs(ep.actions)[:-1].min() >= MIN_HOLD_STEPS


@pytest.mark.parametrize(
    "steps,key,forced,hold", [(6, 0, 0, 2), (7, 1, 2, 3), (5, -1, 5, 2), (8, 1, 0, 4)]
)
def test_pong_plans_are_every_sequence_a_key_holding_player_can_make(steps, key, forced, hold):
    """Brute force: key for `forced` steps, then at most two changes, the first one held."""
    want = set()
    for seq in itertools.product((-1, 0, 1), repeat=steps):
        r = runs(np.array(seq))
        if seq[:forced] != (key,) * forced:
            continue
        if seq[0] != key:  # no run of `key` first: only if nothing is forced
            r = np.concatenate([[0], r])
            if forced:
                continue
        if len(r) <= 2 or len(r) == 3 and r[1] >= hold:
            want.add(seq)
    got = {tuple(int(m) for m in p) for p in _hold_plans(steps, key, forced, hold)}
    assert got == want
    moves = np.abs(_hold_plans(steps, key, forced, hold)).sum(1)
    assert (np.diff(moves) >= 0).all()  # fewest moves first


def test_freeway_through_the_cli_crosses_but_not_perfectly(tmp_path):
    r, out = record(tmp_path, "freeway", "--max-minutes", "0.5")  # 450 steps
    assert r.exit_code == 0, r.output
    with DemoFile(out) as demos:
        (info,) = demos.episodes
    assert info.source == "policy:human:freeway:average"
    assert 3 <= info.score <= 8, info.score  # the scripted demonstrator: 7 in 450 steps


def test_play_minutes_records_whole_episodes_until_the_play_is_reached(tmp_path):
    # breakout games of the model last 0.3-1 emulator minutes: 1.5 minutes takes 2-5 games
    r, out = record(tmp_path, "breakout", "--play-minutes", "1.5")
    assert r.exit_code == 0, r.output
    with DemoFile(out) as demos:
        infos = demos.episodes
        lengths = np.array([demos.load(i).length for i in range(len(infos))])
    assert all(i.end_reason == "game_over" for i in infos)
    minutes = lengths * 4 / 60 / 60
    assert minutes.sum() >= 1.5 and minutes[:-1].sum() < 1.5  # stops at the first past M
    assert [i.seed for i in infos] == list(range(len(infos)))
    # --episodes caps it
    r, out = record(tmp_path / "cap", "breakout", "--play-minutes", "100", "--episodes", "2")
    assert r.exit_code == 0, r.output
    with DemoFile(out) as demos:
        assert len(demos.episodes) == 2


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--policy", "human:tetris"), "unknown human game 'tetris'; known: boxing, breakout"),
        (("--policy", "human:pong:wizard"), "unknown skill 'wizard'; known: average, novice"),
        (("--game", "breakout", "--policy", "human:pong"), "human:pong plays Pong, not Breakout"),
        (("--play-minutes", "0"), "Invalid value for '--play-minutes'"),
        (("--play-minutes", "nan"), "Invalid value for '--play-minutes'"),
    ],
)
def test_bad_human_policies_and_play_minutes_are_one_line_errors(tmp_path, args, message):
    base = ["record", "--game", "pong", "--policy", "human:pong", "--headless"]
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "x.h5"), *args])
    assert r.exit_code != 0 and message in r.output, r.output
    assert "Traceback" not in r.output and not (tmp_path / "x.h5").exists()


def test_play_minutes_needs_headless(tmp_path):
    r = CliRunner().invoke(
        main, ["record", "--game", "pong", "--play-minutes", "1", "--out", str(tmp_path / "x.h5")]
    )
    assert r.exit_code == 2 and "--play-minutes needs --headless" in r.output, r.output


def test_resolve_policy_defaults_to_average_and_plays_in_any_env_it_is_given():
    factory, source = resolve_policy("human:breakout", settings_for("breakout"), seed=5)
    assert source == "policy:human:breakout:average"
    env = make_env(settings_for("breakout"))
    policy = factory(env)  # the windowed recorder calls the factory with its own env
    obs, info = env.reset(seed=0)
    for _ in range(20):
        action = policy(obs, info)
        assert 0 <= action < env.action_space.n
        obs, _, _, _, info = env.step(action)


def test_boxing_player_is_seeded_holds_keys_and_trades_punches():
    settings = settings_for("boxing", max_episode_frames=1200)  # 300 of a game's 1,780 steps
    env = make_env(settings)
    player = HumanPlayer("boxing", "average", env, seed=0)
    a, b, a2 = (rollout(settings, player, s, "t", env=env) for s in (0, 1, 0))
    assert np.array_equal(a.actions, a2.actions) and a.score == a2.score  # same seed, same game
    assert not np.array_equal(a.actions, b.actions)
    other = rollout(settings, HumanPlayer("boxing", "average", env, seed=1), 0, "t", env=env)
    assert not np.array_equal(other.actions, a.actions)  # the recorder's seed matters too
    for ep in (a, b):
        r = runs(ep.actions)
        assert r[:-1].min() >= MIN_HOLD_STEPS and len(r) > 30
        fires = np.isin(ep.actions, [1, *range(10, 18)])  # FIRE alone or with a direction
        assert fires.mean() > 0.05  # it punches
    # it lands punches and takes them: the scripted demonstrator is 13-30 up by now, NOOP -6
    won, lost = a.rewards[a.rewards > 0].sum(), -a.rewards[a.rewards < 0].sum()
    assert won >= 4 and lost >= 3, (won, lost)  # measured 7 and 8
    assert -15 <= a.score < 13, a.score


def test_boxing_through_the_cli(tmp_path):
    r, out = record(tmp_path, "boxing", "--max-minutes", "0.5")  # 450 steps
    assert r.exit_code == 0, r.output
    assert validate(out).ok
    with DemoFile(out) as demos:
        (info,) = demos.episodes
        ep = demos.load(0)
    assert info.source == "policy:human:boxing:average" and ep.length > 400
    assert runs(ep.actions)[:-1].min() >= MIN_HOLD_STEPS
    factory, source = resolve_policy("human:boxing:expert", settings_for("boxing"), seed=0)
    assert source == "policy:human:boxing:expert"


def test_every_human_game_has_a_perception_model_and_a_reference_score():
    from recorder.games import PERCEPTIONS
    from recorder.human import GAMES, HUMAN_REFERENCE

    assert sorted(GAMES) == sorted(HUMAN_REFERENCE) == ["boxing", "breakout", "freeway", "pong"]
    for name, entry in GAMES.items():
        assert isinstance(entry.human.perception, PERCEPTIONS), name
        assert HUMAN_REFERENCE[name] == entry.human.reference > 0, name
        assert entry.ram and all(isinstance(a, (int, slice)) for a in entry.ram.values()), name


def test_a_human_game_without_a_perception_model_or_a_reference_is_refused():
    from recorder.games import Ball, GameEntry, Human, registry
    from recorder.scripted import breakout

    ball = Ball(99, 101, axis=0, walls=(57, 198))
    GameEntry("new", "Breakout", breakout, human=Human(ball, noise=0.3, reference=31.8))
    with pytest.raises(ValueError, match="'new' has no perception model"):
        GameEntry("new", "Breakout", breakout, human=Human(noise=0.3, reference=31.8))
    with pytest.raises(ValueError, match="'new' has no human reference score"):
        GameEntry("new", "Breakout", breakout, human=Human(ball, noise=0.3))
    GameEntry("new", "Breakout", breakout)  # no simulated people: nothing more is needed
    with pytest.raises(ValueError, match="registered twice"):
        registry(GameEntry("new", "Breakout", breakout), GameEntry("new", "Pong", breakout))
