"""`dqfd watch`: a trained run plays live in the recorder's window (SDL dummy driver, events
posted as in test_recorder), its actions the argmax of the Q-values the HUD shows."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pygame
import pytest
import torch
from click.testing import CliRunner
from conftest import REPO, tiny_atari_run, tiny_cartpole_run
from test_recorder import tap

from cli import main
from datasets.env import make_env
from dqfd.evaluate import eval_seed, evaluate, load_games, load_network
from recorder.keys import action_label
from recorder.watch import Watcher, q_text, watch_summary


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_cartpole_run(tmp_path_factory.mktemp("watch"), steps=10)


@pytest.fixture(scope="module")
def atari_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_atari_run(tmp_path_factory.mktemp("watch-atari"))


class Looker:
    """Event hook: at each poll in play, what the HUD shows of the step before (its action and
    Q-values, decided before that step's frames were drawn); Esc posted at `stop_at`, (episode
    from 0, step)."""

    def __init__(self, stop_at: tuple[int, int] | None = None):
        self.stop_at = stop_at
        self.seen: list[tuple[int, int, str, np.ndarray, str]] = []  # (episode, step, ...)

    def __call__(self, rec: Watcher) -> None:
        if rec.phase != "play":
            return
        if rec.step > 0 and (not self.seen or self.seen[-1][:2] != (rec.attempt, rec.step)):
            self.seen.append(
                (rec.attempt, rec.step, rec.hud.action, rec.shown_q.copy(), rec.hud.detail)
            )
        if (rec.attempt, rec.step) == self.stop_at:
            for e in tap("escape"):
                pygame.event.post(e)


def watcher(run: Path, hook: Looker, eps: float = 0.0, seed: int = 3, **kw) -> Watcher:
    games, settings = load_games(run, eps, seed)
    return Watcher(settings, games, realtime=False, event_hook=hook, zoom=1,
                   echo=kw.pop("echo", lambda s: None), **kw)  # fmt: skip


def replayed_q(run: Path, seed: int, actions: list[int]) -> list[np.ndarray]:
    """The Q-values of each state of game `seed` played with `actions`, from the network
    loaded again and the states built here (the reset frame repeated, then a sliding stack)."""
    net, cfg, settings = load_network(run)
    env = make_env(settings)
    obs, _ = env.reset(seed=seed)
    stack = None if obs.ndim == 1 else np.repeat(obs[None], cfg.frame_stack, axis=0)
    out = []
    for a in actions:
        state = obs if stack is None else stack
        with torch.no_grad():
            out.append(net(torch.from_numpy(np.array(state)[None]))[0].float().numpy())
        obs, *_ = env.step(a)
        if stack is not None:
            stack = np.concatenate([stack[1:], obs[None]])
    return out


def check_greedy(run: Path, seen: list, seed: int, episode: int, n: int) -> None:
    """Episode `episode`'s first `n` steps as seen: each action the argmax of the Q-values
    shown, which are the network's for that state (game `eval_seed(seed, episode)`), and the
    HUD's line says them."""
    seen = [s for s in seen if s[0] == episode]
    assert [s[1] for s in seen] == list(range(1, n + 1))
    settings = load_games(run)[1]
    names = [action_label(settings, a) for a in range(len(seen[0][3]))]
    actions = [names.index(label) for _, _, label, _, _ in seen]
    game = eval_seed(seed, episode)
    for (_, _, _, shown, detail), q, a in zip(
        seen, replayed_q(run, game, actions), actions, strict=True
    ):
        np.testing.assert_allclose(shown, q, rtol=1e-5, atol=1e-6)
        assert a == int(np.argmax(q))
        assert detail.startswith("Q: ") and f"{names[a]} {q[a]:.2f}" in detail


def test_watch_plays_the_networks_greedy_actions_and_stops_on_esc(
    cartpole_run, tmp_path, monkeypatch
):
    """The tiny network loses CartPole in about 10 steps: episode 1 played out, episode 2
    stopped by Esc at its step 4 (of at most 3 asked for)."""
    before = sorted(p.name for p in cartpole_run.iterdir())
    monkeypatch.chdir(tmp_path)
    look = Looker(stop_at=(1, 4))
    w = watcher(cartpole_run, look, episodes=3)
    result = w.run()
    assert w.display.screen is not None and w.hud.recording is False  # no recording dot
    (n, why), stopped = result.saved[0], result.saved[1:]
    assert why in ("game_over", "time_limit") and stopped == [(4, "player_quit")]
    check_greedy(cartpole_run, look.seen, 3, 0, n - 1)  # the last step is not polled after
    check_greedy(cartpole_run, look.seen, 3, 1, 4)
    assert watch_summary(result) == (
        f"watched 1 episode, mean {result.scores[0]:.1f}, best {result.scores[0]:g}; "
        f"stopped in episode 2 at step 4 (score {result.scores[1]:g})"
    )
    assert sorted(p.name for p in cartpole_run.iterdir()) == before and not any(tmp_path.iterdir())


def test_watched_games_are_dqfd_evals_games(cartpole_run):
    """With exploration (eps 0.5, seed 5), episode k is the game `dqfd eval` plays as its
    episode k: same score and length; exploring steps are marked on the HUD."""
    lines: list[str] = []
    look = Looker()
    result = watcher(cartpole_run, look, eps=0.5, seed=5, episodes=2, echo=lines.append).run()
    r = evaluate(cartpole_run, 2, eps=0.5, seed=5)
    assert result.scores == r.scores and [n for n, _ in result.saved] == r.lengths
    assert all(why in ("game_over", "time_limit") for _, why in result.saved)
    marked = [s[4].startswith("random step; Q: ") for s in look.seen]
    greedy = [action_label_of_argmax(cartpole_run, s[3]) for s in look.seen]
    assert marked == [s[2] != g for s, g in zip(look.seen, greedy, strict=True)] and any(marked)
    assert lines[0] == f"episode 1/2: playing (seed {eval_seed(5, 0)})"
    assert lines[1] == f"episode 1/2: {r.scores[0]:g} points, {r.lengths[0]} steps " \
        f"({result.saved[0][1]})"  # fmt: skip
    assert watch_summary(result) == (
        f"watched 2 episodes, mean {np.mean(r.scores):.1f}, best {max(r.scores):g}"
    )


def action_label_of_argmax(run: Path, q: np.ndarray) -> str:
    return action_label(load_games(run)[1], int(np.argmax(q)))


def test_an_atari_agent_is_watched_with_its_frame_stack(atari_run):
    look = Looker(stop_at=(0, 12))
    result = watcher(atari_run, look, seed=1, episodes=1).run()
    assert result.saved == [(12, "player_quit")]
    check_greedy(atari_run, look.seen, 1, 0, 12)
    assert len(look.seen[0][3]) == 18
    assert look.seen[0][4].startswith("Q: greedy ") and ", spread " in look.seen[0][4]


def test_q_text_names_every_action_or_the_best_two_and_the_spread():
    names = ["left", "right", "up", "down", "fire"]
    assert q_text([1.0, 2.5], names.__getitem__) == "Q: left 1.00  right 2.50  (greedy: right)"
    assert q_text([0.1, -3.0, 4.25, 4.0, 1.0], names.__getitem__) == (
        "Q: greedy up 4.25, next down 4.00, spread 7.25"
    )


def test_the_cli_watches_an_episode_and_says_one_line(cartpole_run):
    r = CliRunner().invoke(
        main, ["watch", str(cartpole_run), "--episodes", "1", "--speed", "100", "--seed", "2"]
    )
    assert r.exit_code == 0, r.output
    e = evaluate(cartpole_run, 1, seed=2)
    assert r.output.splitlines()[-1] == (
        f"{cartpole_run}: watched 1 episode, mean {e.mean:.1f}, best {e.best:g} (eps {e.eps:g})"
    )


@pytest.mark.parametrize("what", ["missing", "not a run"])
def test_a_folder_that_is_not_a_run_is_one_line(tmp_path, what):
    path = tmp_path / ("nothing" if what == "missing" else "")
    (tmp_path / "notes.txt").write_text("hello")
    r = CliRunner().invoke(main, ["watch", str(path)])
    assert r.exit_code == 1
    (line,) = r.output.splitlines()
    named = path if what == "missing" else path / "model.pt"
    assert line == f"Error: {named}: no such model or checkpoint", line


def test_a_run_of_another_game_than_its_model_is_refused(cartpole_run, tmp_path):
    import shutil

    other = tmp_path / "run"
    shutil.copytree(cartpole_run, other)
    config = other / "config.json"
    config.write_text(config.read_text().replace("CartPole-v1", "Acrobot-v1"))
    r = CliRunner().invoke(main, ["watch", str(other)])
    assert r.exit_code == 1 and "does not belong to this run" in r.output
    assert len(r.output.splitlines()) == 1


def test_no_display_is_one_line_naming_eval_instead(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("SDL_VIDEODRIVER", None)  # let SDL choose: it finds no display
    r = subprocess.run(
        [sys.executable, "-m", "cli", "watch", str(tmp_path)], cwd=REPO, capture_output=True,
        text=True, env={**env, "PYTHONPATH": str(REPO)}, timeout=60,
    )  # fmt: skip
    assert r.returncode == 1
    (line,) = r.stderr.splitlines()
    assert line.startswith("Error: no display for the game window (DISPLAY is not set;")
    assert line.endswith(f"or play it without a window: dqfd eval {tmp_path} --video FILE")



@pytest.mark.parametrize("failure", ["window", "ctrl-c"])
def test_a_window_that_fails_or_ctrl_c_is_one_line(cartpole_run, monkeypatch, failure):
    import recorder.play

    def broken(*args, **kwargs):
        if failure == "ctrl-c":
            raise KeyboardInterrupt
        raise pygame.error("Could not create window")

    monkeypatch.setattr(recorder.play, "Display", broken)
    r = CliRunner().invoke(main, ["watch", str(cartpole_run)])
    (line,) = r.output.splitlines()
    expected = {
        "ctrl-c": (130, "interrupted: nothing was written"),
        "window": (1, "Error: cannot open the game window (Could not create window)"),
    }
    assert (r.exit_code, line) == expected[failure]
