"""The keyboard recorder's real event loop, driven by posted pygame events (SDL dummy driver)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pygame
import pytest
from synthetic import SETTINGS, synthetic_episode

import datasets.writer
from datasets.env import ATARI_ACTIONS, settings_for
from datasets.format import Episode
from datasets.reader import DemoFile
from datasets.replay_check import replay_check
from datasets.validate import validate
from recorder.display import HUD_HEIGHT, MIN_WIDTH, Display, Hud
from recorder.headless import resolve_policy
from recorder.play import HUMAN_SOURCE, KeyboardRecorder
from recorder.saver import BackgroundWriter

REPO = Path(__file__).resolve().parents[1]
KEYS = {
    "left": pygame.K_LEFT,
    "right": pygame.K_RIGHT,
    "up": pygame.K_UP,
    "down": pygame.K_DOWN,
    "a": pygame.K_a,
    "d": pygame.K_d,
    "w": pygame.K_w,
    "s": pygame.K_s,
    "space": pygame.K_SPACE,
    "p": pygame.K_p,
    "return": pygame.K_RETURN,
    "backspace": pygame.K_BACKSPACE,
    "escape": pygame.K_ESCAPE,
    "=": pygame.K_EQUALS,
    "-": pygame.K_MINUS,
}


def down(name: str) -> pygame.event.Event:
    return pygame.event.Event(pygame.KEYDOWN, key=KEYS[name], mod=0, unicode="", scancode=0)


def up(name: str) -> pygame.event.Event:
    return pygame.event.Event(pygame.KEYUP, key=KEYS[name], mod=0, unicode="", scancode=0)


def tap(name: str) -> list[pygame.event.Event]:
    return [down(name), up(name)]


class Script:
    """Posts events when the recorder reaches (attempt, step), once each, and while paused.

    `paused` lists events to post after that many polls in the pause screen.
    """

    def __init__(self, at: dict[tuple[int, int], list], paused: dict[int, list] | None = None):
        self.at = dict(at)
        self.paused = dict(paused or {})
        self.paused_polls = 0
        self.seen_while_paused: list[tuple[int, int]] = []  # (step, emulator frames)

    def __call__(self, rec: KeyboardRecorder) -> None:
        if rec.phase == "start":
            events = tap("return")
        elif rec.phase == "paused":
            self.paused_polls += 1
            self.seen_while_paused.append((rec.step, rec.env.ale.getEpisodeFrameNumber()))
            events = self.paused.pop(self.paused_polls, [])
        else:
            events = self.at.pop((rec.attempt, rec.step), [])
        for e in events:
            pygame.event.post(e)


def recorder(path: Path, script: Script, game: str = "breakout", **kw) -> KeyboardRecorder:
    kw.setdefault("zoom", 1)
    kw.setdefault("start_screen", False)
    kw.setdefault("echo", lambda s: None)
    settings = kw.pop("settings", None) or settings_for(game)
    return KeyboardRecorder(settings, path, realtime=False, event_hook=script, **kw)


def actions_of(names: list[str]) -> list[int]:
    return [ATARI_ACTIONS.index(n) for n in names]


def test_key_combinations_are_stored_as_the_right_actions(tmp_path):
    out = tmp_path / "keys.h5"
    # Events posted at step t decide the action of step t; keys stay held until released.
    script = Script(
        {
            (0, 1): [down("left")],
            (0, 2): [down("up")],
            (0, 3): [down("space")],
            (0, 4): [up("up"), up("space"), down("right")],  # left + right cancel
            (0, 5): [up("left"), down("space")],
            (0, 6): [up("right"), up("space"), down("s"), down("a")],
            (0, 7): [up("a"), down("d"), down("space"), down("w")],  # w + s cancel
            (0, 8): [up("d"), up("space"), up("w"), up("s"), *tap("space")],  # a tap counts
            (0, 9): [],
            (0, 10): tap("return"),
        }
    )
    result = recorder(out, script, episodes=1, start_screen=True).run()
    assert result.saved == [(10, "player_save")]
    expected = actions_of(
        ["NOOP", "LEFT", "UPLEFT", "UPLEFTFIRE", "NOOP", "RIGHTFIRE", "DOWNLEFT",
         "RIGHTFIRE", "FIRE", "NOOP"]
    )  # fmt: skip
    with DemoFile(out) as demos:
        ep = demos.load(0)
        assert ep.actions.tolist() == expected
        assert ep.source == HUMAN_SOURCE
        assert ep.end_reason == "player_save" and ep.truncations.tolist() == [False] * 9 + [True]
    assert validate(out, frames=True).ok
    assert all(r.ok for r in replay_check(out))  # the stored frames are what those actions give


def test_pause_stops_time(tmp_path):
    out = tmp_path / "pause.h5"
    script = Script({(0, 5): tap("p"), (0, 12): tap("return")}, paused={40: tap("p")})
    rec = recorder(out, script, episodes=1)
    frames_before = []
    original = rec._pause

    def pause(*args):
        frames_before.append(len(rec.stats.shown))
        got = original(*args)
        frames_before.append(len(rec.stats.shown))
        return got

    rec._pause = pause
    rec.run()
    assert script.paused_polls == 40
    # While paused: the step and the emulator's frame counter never moved, no frame was drawn.
    assert len(set(script.seen_while_paused)) == 1
    assert script.seen_while_paused[0][0] == 5
    assert frames_before[0] == frames_before[1]
    with DemoFile(out) as demos:
        assert demos.episodes[0].length == 12


def test_discard_drops_the_episode_and_restarts(tmp_path):
    out = tmp_path / "discard.h5"
    script = Script({(0, 8): tap("backspace"), (1, 5): tap("return")})
    result = recorder(out, script, episodes=1, seed=100).run()
    assert result.discarded == 1 and result.saved == [(5, "player_save")]
    with DemoFile(out) as demos:
        assert [(e.length, e.seed) for e in demos.episodes] == [(5, 101)]


def test_discard_while_paused(tmp_path):
    out = tmp_path / "discard.h5"
    script = Script({(0, 4): tap("p"), (1, 3): tap("return")}, paused={3: tap("backspace")})
    result = recorder(out, script, episodes=1).run()
    assert result.discarded == 1 and result.saved == [(3, "player_save")]


@pytest.mark.parametrize("how", ["escape", "close"])
def test_esc_or_closing_saves_the_current_episode_truncated(tmp_path, how):
    out = tmp_path / "esc.h5"
    quit_events = tap("escape") if how == "escape" else [pygame.event.Event(pygame.QUIT)]
    script = Script({(0, 6): tap("return"), (1, 7): quit_events})
    result = recorder(out, script).run()  # no episode limit: only quitting ends it
    assert result.saved == [(6, "player_save"), (7, "player_quit")]  # Enter, then Esc / close
    with DemoFile(out) as demos:
        ep = demos.load(1)
        assert ep.length == 7 and ep.end_reason == "player_quit"
        assert ep.truncations[-1] and not ep.terminations.any()
    assert validate(out).ok


def test_quitting_before_any_step_leaves_no_new_file(tmp_path):
    out = tmp_path / "none.h5"
    result = recorder(out, Script({(0, 0): tap("escape")})).run()
    assert result.saved == [] and not out.exists()


def test_time_limit_truncates_and_episodes_limit_stops(tmp_path):
    out = tmp_path / "limit.h5"
    settings = settings_for("breakout", max_episode_frames=200)
    result = recorder(out, Script({}), settings=settings, episodes=2).run()
    assert [r for _, r in result.saved] == ["time_limit", "time_limit"]
    with DemoFile(out) as demos:
        for i, e in enumerate(demos.episodes):
            ep = demos.load(i)
            assert ep.truncations[-1] and e.end_reason == "time_limit"
            assert e.length <= 50  # 200 frames / 4 per step, minus the no-op start frames
    assert all(r.ok for r in replay_check(out))


def test_speed_keys_are_logged_with_the_episode(tmp_path):
    out = tmp_path / "speed.h5"
    script = Script({(0, 2): tap("="), (0, 4): [*tap("-"), *tap("-")], (0, 6): tap("return")})
    rec = recorder(out, script, episodes=1, speed=1.0)
    rec.run()
    with DemoFile(out) as demos:
        info = demos.episodes[0]
        assert info.speed == 1.0  # the speed it started at
        assert info.meta["speed_changes"] == [[2, 1.5], [4, 1.0], [4, 0.75]]
    assert rec.speed == 0.75


def test_realtime_pacing_never_runs_faster_than_60_frames_per_second_times_speed(tmp_path):
    out = tmp_path / "paced.h5"
    settings = settings_for("breakout")
    rec = KeyboardRecorder(settings, out, zoom=1, speed=4.0, start_screen=False, echo=str,
                           event_hook=Script({(0, 40): tap("escape")}))  # fmt: skip
    rec.run()
    starts = rec.stats.starts[0]
    shown = np.asarray(rec.stats.shown)[starts + 1 :]  # after the reset's stall
    rate = (len(shown) - 1) / (shown[-1] - shown[0])
    assert rate <= 60 * 4.0 * 1.05, f"{rate:.0f} frames/s"
    # Every frame is emulated (some may go undrawn when drawing is behind the clock).
    emulated = len(rec.stats.work) - starts - 1
    assert emulated >= 150  # 40 steps of 4 frames, plus the no-op start frames
    assert (emulated - 1) / (shown[-1] - shown[0]) <= 60 * 4.0 * 1.1


def test_appending_says_so_and_refuses_other_settings(tmp_path):
    out = tmp_path / "append.h5"
    recorder(out, Script({(0, 3): tap("return")}), episodes=1).run()
    said = []
    recorder(out, Script({(0, 4): tap("return")}), episodes=1, echo=said.append).run()
    assert f"appending to {out} (1 episodes)" in said
    with DemoFile(out) as demos:
        assert [e.length for e in demos.episodes] == [3, 4]
    before = out.read_bytes()
    other = settings_for("breakout", max_episode_frames=1000)
    with pytest.raises(ValueError, match="max_episode_frames"):
        recorder(out, Script({}), settings=other).run()
    assert out.read_bytes() == before


def test_a_policy_can_play_in_the_window(tmp_path):
    out = tmp_path / "policy.h5"
    settings = settings_for("breakout")
    factory, source = resolve_policy("random", settings, seed=3)
    rec = recorder(out, Script({(0, 25): tap("return")}), episodes=1, policy=factory, source=source)
    rec.run()
    with DemoFile(out) as demos:
        ep = demos.load(0)
        assert ep.source == "policy:random" and ep.length == 25
        assert len(set(ep.actions.tolist())) > 5  # random actions, not the keyboard's NOOP


def test_gym_game_from_the_keyboard_stores_vectors(tmp_path):
    out = tmp_path / "cart.h5"
    script = Script({(0, 0): [down("right")], (0, 3): [up("right")], (0, 5): [down("left")],
                     (0, 6): [up("left")], (0, 8): tap("return")})  # fmt: skip
    rec = recorder(out, script, game="CartPole-v1", episodes=1)
    rec.run()
    with DemoFile(out) as demos:
        ep = demos.load(0)
        # right x3, no key keeps pushing right x2, left, then keeps pushing left.
        assert ep.actions.tolist() == [1, 1, 1, 1, 1, 0, 0, 0]
        assert ep.observations.dtype == np.float32 and ep.observations.shape == (9, 4)
    assert len(rec.stats.shown) == 9  # one frame drawn per gym step, plus the reset


def test_losing_focus_pauses_until_the_player_resumes(tmp_path):
    out = tmp_path / "focus.h5"
    focus_lost = pygame.event.Event(pygame.WINDOWFOCUSLOST)
    script = Script(
        {(0, 2): [down("right")], (0, 5): [focus_lost], (0, 9): tap("return")},
        # Focus coming back does not resume; only P does.
        paused={3: [pygame.event.Event(pygame.WINDOWFOCUSGAINED)], 30: tap("p")},
    )
    rec = recorder(out, script, episodes=1)
    rec.run()
    assert script.paused_polls == 30
    assert len(set(script.seen_while_paused)) == 1 and script.seen_while_paused[0][0] == 5
    with DemoFile(out) as demos:
        ep = demos.load(0)
        # Right was held when focus went; a key released elsewhere never sends KEYUP, so the
        # held keys are dropped and play resumes with no key.
        assert ep.actions.tolist() == actions_of(["NOOP"] * 2 + ["RIGHT"] * 3 + ["NOOP"] * 4)
        ((step, seconds, why),) = ep.meta["pauses"]
        assert (step, why) == (5, "focus") and seconds >= 0


def test_pressing_p_is_logged_as_a_player_pause(tmp_path):
    out = tmp_path / "pause.h5"
    script = Script({(0, 3): tap("p"), (0, 4): tap("return")}, paused={2: tap("p")})
    recorder(out, script, episodes=1).run()
    with DemoFile(out) as demos:
        assert [p[::2] for p in demos.load(0).meta["pauses"]] == [[3, "player"]]


class Waits(Script):
    """Counts each attempt's polls in the wait-for-a-start-key screen; posts
    `at_wait[(attempt, poll)]` there."""

    def __init__(self, at, at_wait):
        super().__init__(at)
        self.at_wait, self.wait_polls = dict(at_wait), {}

    def __call__(self, rec):
        if rec.phase == "wait":
            poll = self.wait_polls[rec.attempt] = self.wait_polls.get(rec.attempt, 0) + 1
            if poll > 1000:
                raise AssertionError("still waiting for a start key after 1000 polls")
            for e in self.at_wait.pop((rec.attempt, poll), []):
                pygame.event.post(e)
        else:
            super().__call__(rec)


def test_classic_control_waits_for_a_key_and_records_nothing_before_it(tmp_path):
    out = tmp_path / "cart.h5"
    # Episode 0 starts on the 20th poll of its wait screen with right, 1 after 50 with left;
    # up (not a start key for CartPole) on the 5th poll starts nothing; "=" speeds it up.
    script = Waits(
        {(0, 2): [up("right")], (0, 4): tap("return"), (1, 3): tap("return")},
        {(0, 5): tap("up"), (0, 10): tap("="), (0, 20): [down("right")], (1, 50): tap("left")},
    )
    rec = recorder(out, script, game="CartPole-v1", episodes=2)
    assert rec.speed == 0.2  # CartPole's default
    rec.run()
    assert script.wait_polls == {0: 20, 1: 50}
    with DemoFile(out) as demos:
        # No push before the first key (the old loop pushed left, action 0, from step 0).
        assert demos.load(0).actions.tolist() == [1, 1, 1, 1]  # right x2, then keep pushing
        assert demos.load(1).actions.tolist() == [0, 0, 0]
        # "=" while waiting chose the speed the episode starts at: not a change during it.
        info = demos.episodes[0]
        assert info.speed == 0.25 and info.meta["steps_per_second"] == 12.5
        assert "speed_changes" not in info.meta
        assert [e.end_reason for e in demos.episodes] == ["player_save"] * 2


def test_esc_on_the_start_key_screen_quits_without_saving(tmp_path):
    out = tmp_path / "cart.h5"
    script = Waits({(0, 3): tap("return")}, {(0, 2): tap("up"), (1, 3): tap("escape")})
    result = recorder(out, script, game="MountainCar-v0").run()
    assert result.saved == [(3, "player_save")]
    with DemoFile(out) as demos:
        assert demos.load(0).actions.tolist() == [1, 1, 1]  # up means coast, as no key does
    assert script.wait_polls == {0: 2, 1: 3}


def test_hud_shows_the_file_index_lives_action_and_speed_once(tmp_path):
    out = tmp_path / "hud.h5"
    recorder(out, Script({(0, 3): tap("return")}), episodes=1).run()
    seen = []

    class Look(Script):
        def __call__(self, rec):
            if rec.phase == "play" and rec.step in (4, 5):
                seen.append(rec.hud.text())
            super().__call__(rec)

    said = []
    script = Look({(0, 4): [down("right"), down("space")], (0, 6): tap("return")})
    recorder(out, script, episodes=1, echo=said.append).run()
    # This session's first episode is the file's second: "ep 1", not "ep 0".
    assert seen[0].startswith("Breakout  ep 1  score 0  lives 5  step 4  NOOP  speed 1x")
    assert "RIGHTFIRE" in seen[1] and seen[1].count("speed") == 1
    assert "(15 steps/s)" in seen[0]
    assert said[:2] == [f"appending to {out} (1 episodes)", "episode 1: playing (seed 0)"]
    assert said[-1].startswith("saved episode 1: 6 steps, score 0, player_save")
    assert said[2:-1] in ([], [f"writing 1 episode(s) to {out} ..."])  # if still writing


def test_the_writer_says_it_waits_before_it_says_what_it_saved(tmp_path, monkeypatch):
    """Quitting with episodes still queued logs "writing N" first, then their N saves."""
    gate = threading.Event()
    original = datasets.writer.DemoWriter.write

    def gated(self, episode):
        assert gate.wait(10)
        return original(self, episode)

    monkeypatch.setattr(datasets.writer.DemoWriter, "write", gated)
    log = []
    saver = BackgroundWriter(tmp_path / "w.h5", SETTINGS, lambda i, ep: log.append(f"saved {i}"))
    saver.submit(synthetic_episode(5, seed=0))
    saver.submit(synthetic_episode(6, seed=1))
    assert saver.pending == 2

    def waiting(n):
        log.append(f"writing {n}")
        gate.set()  # the writes can finish now, while close() still holds the log
        time.sleep(0.05)

    saver.close(on_wait=waiting)
    assert log == ["writing 2", "saved 0", "saved 1"] and saver.pending == 0
    saver = BackgroundWriter(tmp_path / "w.h5", SETTINGS)
    saver.close(on_wait=log.append)  # nothing queued: nothing said
    assert log[3:] == []


def test_window_keeps_drawing_while_an_episode_is_written(tmp_path, monkeypatch):
    """The longest gap between two drawn frames while the writer thread writes is < 100 ms.

    A large episode (full screens of noise, which compress slowly) is handed to the
    recorder's writer thread in the middle of play, so the write overlaps nothing but play.
    """
    out = tmp_path / "gap.h5"
    spans = []
    original = datasets.writer.DemoWriter.write

    def timed_write(self, episode):
        t0 = time.perf_counter()
        index = original(self, episode)
        spans.append((t0, time.perf_counter()))
        return index

    monkeypatch.setattr(datasets.writer.DemoWriter, "write", timed_write)
    rng = np.random.default_rng(0)
    n = 300
    big = Episode(
        observations=rng.integers(0, 256, (n + 1, 84, 84), dtype=np.uint8),
        actions=np.zeros(n, np.int32),
        rewards=np.zeros(n, np.float32),
        terminations=np.zeros(n, bool),
        truncations=np.r_[np.zeros(n - 1, bool), True],
        lives=np.zeros(n, np.int32),
        seed=0,
        source="policy:random",
        end_reason="player",
        rgb=rng.integers(0, 256, (n + 1, 210, 160, 3), dtype=np.uint8),
    )

    class Submit(Script):
        def __call__(self, rec):
            if rec.step == 20 and not spans and rec.saver.pending == 0:
                rec.saver.submit(big)
            super().__call__(rec)

    rec = recorder(out, Submit({(0, 500): tap("escape")}))
    rec.run()
    start, end = spans[0]
    shown = np.asarray(rec.stats.shown)
    during = np.nonzero((shown >= start) & (shown <= end))[0]
    assert len(during) >= 10, "the write did not overlap play"
    lo, hi = max(during[0] - 1, 0), min(during[-1] + 2, len(shown))
    longest = float(np.max(np.diff(shown[lo:hi])))
    assert longest < 0.1, f"frame gap {longest * 1000:.0f} ms during a {end - start:.2f} s write"
    with DemoFile(out) as demos:
        assert [e.length for e in demos.episodes] == [n, 500]


def test_display_keeps_the_aspect_ratio_when_resized():
    display = Display("test", (210, 160), zoom=2)
    assert display.screen.get_size() == (MIN_WIDTH, 420 + HUD_HEIGHT)
    pygame.display.set_mode((1000, 500 + HUD_HEIGHT), pygame.RESIZABLE)  # as a window resize does
    display.screen = pygame.display.get_surface()
    rect = display._game_rect()
    assert rect.height == 500 and abs(rect.width - 500 * 160 / 210) < 1
    assert rect.top == HUD_HEIGHT and rect.left == (1000 - rect.width) // 2
    frame = np.zeros((210, 160, 3), np.uint8)
    frame[:, :80] = 255  # left half white
    display.draw(frame, Hud("Test"))
    shot = pygame.surfarray.array3d(display.screen)  # (width, height, 3)
    assert shot[rect.left + 5, rect.top + 100].tolist() == [255, 255, 255]
    assert shot[rect.right - 5, rect.top + 100].tolist() == [0, 0, 0]
    display.close()


CHILD = """
import os, sys
os.environ["SDL_VIDEODRIVER"] = "dummy"; os.environ["SDL_AUDIODRIVER"] = "dummy"
import pygame
from datasets.env import settings_for
from recorder.play import KeyboardRecorder

plan = {(0, 30): pygame.K_RETURN, (1, 20): pygame.K_RETURN}
told = set()

def hook(rec):
    key = plan.pop((rec.attempt, rec.step), None)
    if key is not None:
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key, mod=0))
    if rec.attempt == 2 and rec.step == 50 and 2 not in told:
        told.add(2)
        print("playing episode 2", flush=True)

KeyboardRecorder(settings_for("breakout"), sys.argv[1], zoom=1, realtime=False,
                 start_screen=False, event_hook=hook, echo=lambda s: print(s, flush=True)).run()
"""


def test_sigkill_mid_episode_keeps_every_earlier_episode(tmp_path):
    out = tmp_path / "killed.h5"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(out)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            lines.append(line.strip())
            if line.startswith("playing episode 2"):
                break
        assert "playing episode 2" in lines, lines
        assert sum(x.startswith("saved episode") for x in lines) == 2, lines
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    with DemoFile(out) as demos:
        assert [e.length for e in demos.episodes] == [30, 20]
    assert validate(out, frames=True).ok
    assert all(r.ok for r in replay_check(out))


def test_log_lines_from_the_writer_thread_and_the_game_loop_stay_whole(tmp_path):
    """`echo` is called from two threads; an echo that writes text, then the newline, as
    `print` does, must still give whole lines."""
    out: list[str] = []

    def slow_print(text: str) -> None:
        out.append(text)
        time.sleep(0.001)  # let the other thread in between text and newline
        out.append("\n")

    rec = KeyboardRecorder(settings_for("breakout"), tmp_path / "d.h5", echo=slow_print)
    threads = [
        threading.Thread(target=lambda n=n: [rec.echo(f"{n}{i}") for i in range(20)])
        for n in "ab"
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    lines = "".join(out).splitlines()
    assert sorted(lines) == sorted(f"{n}{i}" for n in "ab" for i in range(20))


def test_a_lost_x_connection_writes_the_queued_episodes_then_the_one_played(tmp_path, monkeypatch):
    """What Xlib's I/O error handler runs (`recorder.display._lost_x`) mid-episode, with the
    episode saved before still queued for the writer: both are written, the one played as
    player_quit with its steps, one line says so, and the process exits 1."""
    from recorder import display

    out = tmp_path / "lost.h5"
    gate = threading.Event()
    original = datasets.writer.DemoWriter.write

    def gated(self, episode):
        assert gate.wait(10)
        return original(self, episode)

    class Exited(BaseException):
        pass

    exits = []

    def exit_(code):
        exits.append(code)
        raise Exited

    monkeypatch.setattr(datasets.writer.DemoWriter, "write", gated)
    monkeypatch.setattr(os, "_exit", exit_)

    class Lose(Script):
        def __call__(self, rec):
            if (rec.attempt, rec.step) == (1, 7):
                assert rec.saver.pending == 1  # episode 0, still to be written
                threading.Timer(0.1, gate.set).start()
                display._lost_x(":99")
            super().__call__(rec)

    said = []
    rec = recorder(out, Lose({(0, 5): tap("return")}), echo=said.append)
    with pytest.raises(Exited):
        rec.run()
    assert exits == [1]
    lost = "lost the connection to the X display :99; saved episode 1 (7 steps)"
    assert said[-1] == f"{lost} to {out}"
    assert said[-2].startswith("saved episode 0: 5 steps, score 0, player_save")
    assert validate(out, frames=True).ok
    with DemoFile(out) as demos:
        assert [(e.length, e.end_reason) for e in demos.episodes] == [
            (5, "player_save"), (7, "player_quit")
        ]
