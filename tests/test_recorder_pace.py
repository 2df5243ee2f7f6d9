"""The recorder keeps the game's clock when drawing is slow, stores the rate it played at and
says when it could not keep it; keys held at a start or a resume count (SDL dummy driver)."""

from __future__ import annotations

import re
import time

import numpy as np
import pygame
import pytest
from test_recorder import KEYS, Script, down, recorder, tap, up

from datasets.env import ATARI_ACTIONS, settings_for
from datasets.reader import DemoFile
from datasets.replay_check import replay_check
from recorder import play
from recorder.display import HUD_HEIGHT, MIN_WIDTH, SEND_PROBES, Display, Hud
from recorder.play import KeyboardRecorder, Pace, slow_text


class Timed:
    """Plays (no keys) for `seconds` of wall time from the first step, then presses Esc;
    records the HUD's message line at each step."""

    def __init__(self, seconds: float):
        self.seconds, self.t0, self.messages = seconds, None, []

    def __call__(self, rec: KeyboardRecorder) -> None:
        if rec.phase != "play":
            return
        now = time.perf_counter()
        self.t0 = self.t0 or now
        self.messages.append(rec.hud.message)
        if now - self.t0 >= self.seconds:
            pygame.event.post(tap("escape")[0])


def slow_drawing(monkeypatch, seconds: float) -> None:
    """Every frame drawn takes `seconds` longer, as on a slow display."""
    draw = Display.draw

    def slow(self, rgb, hud):
        time.sleep(seconds)
        draw(self, rgb, hud)

    monkeypatch.setattr(Display, "draw", slow)


def play_realtime(tmp_path, script, **kw) -> tuple[KeyboardRecorder, list[str]]:
    said: list[str] = []
    rec = KeyboardRecorder(
        settings_for("breakout"), tmp_path / "rt.h5", zoom=2, speed=1.0, start_screen=False,
        event_hook=script, echo=said.append, **kw,
    )  # fmt: skip
    rec.run()
    return rec, said


def test_slow_drawing_skips_frames_on_screen_not_in_the_game(tmp_path, monkeypatch):
    """Each draw 25 ms (more than a 60 Hz frame): the game still plays 15 steps/s, some frames
    are emulated and recorded but not drawn, and the recording replays exactly."""
    slow_drawing(monkeypatch, 0.025)
    rec, said = play_realtime(tmp_path, Timed(2.0))
    with DemoFile(tmp_path / "rt.h5") as demos:
        info = demos.episodes[0]
    meta = info.meta
    assert meta["steps_per_second"] == 15.0  # the target, as before
    assert 13.5 <= meta["achieved_steps_per_second"] <= 15.5, meta
    # (the session's count also has the reset's no-op frames)
    assert rec.stats.undrawn >= meta["frames_not_drawn"] > 0.2 * info.length * 4
    assert len(rec.stats.shown) + rec.stats.undrawn == len(rec.stats.work)
    assert all(r.ok for r in replay_check(tmp_path / "rt.h5"))  # recorded as always
    assert "display too slow" not in " ".join(said)


def test_too_slow_a_display_is_said_on_the_hud_in_the_file_and_at_save(tmp_path, monkeypatch):
    """Each draw 120 ms: even drawing one frame in four cannot keep 15 steps/s; after the
    warning window (shortened here) the HUD says so in words, and so do the file and log."""
    monkeypatch.setattr(play, "SLOW_WINDOW_S", 1.0)
    slow_drawing(monkeypatch, 0.12)
    script = Timed(2.5)
    _, said = play_realtime(tmp_path, script)
    warned = [m for m in script.messages if m.startswith("display too slow")]
    assert warned, script.messages
    assert re.fullmatch(r"display too slow: \d+ of 15 steps/s; try --zoom 1", warned[-1])
    assert not script.messages[0]  # not before the window has been measured
    with DemoFile(tmp_path / "rt.h5") as demos:
        meta = demos.episodes[0].meta
    assert meta["steps_per_second"] == 15.0 and meta["achieved_steps_per_second"] < 13.5
    (line,) = [x for x in said if x.startswith("saved episode 0:")]
    assert re.search(r"player_quit; display too slow: played [\d.]+ of 15 steps/s \(\d+% of "
                     r"real time\) -> ", line), line  # fmt: skip


def test_pace_window_warns_and_clears_with_hysteresis():
    pace = Pace()
    pace.start(0.0)
    for i in range(1, 40):  # 12 steps/s against 15
        pace.step(i / 12, 15.0)
    assert pace.slow == pytest.approx(12.0)
    for i in range(1, 60):  # 14 steps/s: over 90% but under 95%: still slow
        pace.step(39 / 12 + i / 14, 15.0)
    assert pace.slow == pytest.approx(14.0)
    for i in range(1, 60):  # 15 steps/s: clear
        pace.step(39 / 12 + 59 / 14 + i / 15, 15.0)
    assert pace.slow is None
    pace.paused_s = 10.0
    now = 39 / 12 + 59 / 14 + 59 / 15
    assert pace.achieved(now + 10.0) == pytest.approx(pace.steps / now)
    assert slow_text(12.4, 15, 3) == "display too slow: 12 of 15 steps/s; try --zoom 2"
    assert slow_text(7, 15, 1) == "display too slow: 7 of 15 steps/s; try a local display"


def test_only_what_changed_is_sent_to_the_screen(monkeypatch):
    """The game's rectangle every frame, the HUD's when its text changes, the whole window
    after a resize or a text screen."""
    sent = []
    monkeypatch.setattr(pygame.display, "flip", lambda: sent.append("all"))
    monkeypatch.setattr(pygame.display, "update", lambda rects: sent.append(list(rects)))
    display = Display("test", (210, 160), zoom=2)
    assert sent == ["all"] * (SEND_PROBES + 1)  # timed as the window opens (a slow display?)
    sent.clear()
    frame, hud = np.zeros((210, 160, 3), np.uint8), Hud("Test")
    game = pygame.Rect((MIN_WIDTH - 320) // 2, HUD_HEIGHT, 320, 420)
    bar = pygame.Rect(0, 0, MIN_WIDTH, HUD_HEIGHT)
    display.draw(frame, hud)
    display.draw(frame, hud)
    hud.step = 1
    display.draw(frame, hud)
    display.draw(frame, hud)
    display.overlay("PAUSED", ["P: resume"], hud)
    display.draw(frame, hud)
    display.draw(frame, hud)
    pygame.display.set_mode((500, 400), pygame.RESIZABLE)  # as a window resize does
    display.draw(frame, hud)
    assert sent == ["all", [game], [game, bar], [game], "all", "all", [game], "all"]
    display.close()


class FakeKeys:
    """pygame.key.get_pressed as a real keyboard's state: the dummy driver never sees posted
    events, so the test says which keys are down."""

    def __init__(self):
        self.down: set[int] = set()

    def __call__(self):
        down = self.down
        return type("State", (), {"__getitem__": lambda self, code: code in down})()


class Keyboard(Script):
    """A Script whose entries may be functions returning events (called when reached), and
    which taps Enter on the start screen after `on_start`."""

    def __init__(self, at, paused=None, on_start=()):
        super().__init__(at, paused)
        self.on_start = on_start

    def __call__(self, rec):
        if rec.phase == "start":
            events = [*self.on_start(), *tap("return")]
        elif rec.phase == "paused":
            self.paused_polls += 1
            events = self.paused.pop(self.paused_polls, [])
        else:
            events = self.at.pop((rec.attempt, rec.step), [])
        for e in events() if callable(events) else events:
            pygame.event.post(e)


def test_keys_held_through_the_start_screen_and_a_pause_count(tmp_path, monkeypatch):
    keys = FakeKeys()
    monkeypatch.setattr(pygame.key, "get_pressed", keys)

    def press(name):
        keys.down.add(KEYS[name])
        return [down(name)]

    def release(name):
        keys.down.discard(KEYS[name])
        return [up(name)]

    # Right goes down on the start screen and stays down through Enter, a pause at step 3
    # (P, P) and up to step 6; Left, pressed while paused at step 8, counts from the resume.
    script = Keyboard(
        {(0, 3): tap("p"), (0, 6): lambda: release("right"), (0, 8): tap("p"),
         (0, 11): tap("return")},
        paused={2: tap("p"), 4: lambda: press("left"), 5: tap("p")},
        on_start=lambda: press("right"),
    )  # fmt: skip
    out = tmp_path / "held.h5"
    recorder(out, script, episodes=1, start_screen=True).run()
    with DemoFile(out) as demos:
        got = [ATARI_ACTIONS[a] for a in demos.load(0).actions]
    assert got == ["RIGHT"] * 6 + ["NOOP"] * 2 + ["LEFT"] * 3


def test_without_held_keys_a_resume_starts_with_none(tmp_path, monkeypatch):
    """After a resume the keyboard's state decides, not the key-down events before the
    pause: Right, down before P and (says the state) up by the resume, is not held."""
    monkeypatch.setattr(pygame.key, "get_pressed", FakeKeys())
    script = Script({(0, 1): [down("right")], (0, 3): tap("p"), (0, 6): tap("return")},
                    paused={2: tap("p")})  # fmt: skip
    out = tmp_path / "none.h5"
    recorder(out, script, episodes=1).run()
    with DemoFile(out) as demos:
        got = [ATARI_ACTIONS[a] for a in demos.load(0).actions]
    assert got == ["NOOP"] + ["RIGHT"] * 2 + ["NOOP"] * 3
