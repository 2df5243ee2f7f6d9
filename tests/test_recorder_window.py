"""The recorder's window and file at the edges: a zoom too large for the screen, a first write
that fails (SDL dummy driver)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pygame
import pytest
from test_recorder import Script, recorder, tap

import datasets.writer
from datasets.reader import DemoFile
from recorder import display as display_module
from recorder.display import (
    BODY_MIN_PX,
    HUD_FONT_PX,
    HUD_HEIGHT,
    HUD_MIN_PX,
    MIN_WIDTH,
    SLOW_DRAW_EVERY,
    SLOW_SEND_MS,
    SLOW_ZOOM,
    Display,
    Hud,
    fit_zoom,
    remote_display,
    slow_display,
)  # fmt: skip

ATARI = (210, 160)


def test_a_zoom_larger_than_the_screen_is_brought_down_with_a_warning(monkeypatch):
    def x11() -> str:  # as on a real screen (the dummy driver's size)
        pygame.display.init()
        return "x11"

    monkeypatch.setattr(display_module, "open_video", x11)
    monkeypatch.delenv("DISPLAY", raising=False)  # no X server to ask about shared memory
    pygame.display.init()
    desktop = pygame.display.get_desktop_sizes()[0]
    fits = fit_zoom(ATARI, desktop)
    d = Display("t", ATARI, zoom=fits + 3)
    assert d.zoom == fits and d.screen.get_size() == (160 * fits, 210 * fits + HUD_HEIGHT)
    assert d.warning == (
        f"--zoom {fits + 3:g} does not fit the {desktop[0]}x{desktop[1]} screen (the window "
        f"would be {160 * (fits + 3):g}x{210 * (fits + 3) + HUD_HEIGHT:g}): zoom {fits:g}"
    )
    d.close()
    d = Display("t", ATARI, zoom=fits)  # one that fits: kept, nothing said
    assert d.zoom == fits and d.warning == ""
    d.close()


def test_the_dummy_driver_takes_any_zoom():
    d = Display("t", ATARI, zoom=9)
    assert d.zoom == 9 and d.warning == ""
    d.close()


def test_a_failed_first_write_leaves_no_file(tmp_path, monkeypatch):
    def full(self, episode):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(datasets.writer.DemoWriter, "write", full)
    out = tmp_path / "full.h5"
    with pytest.raises(OSError, match="No space left"):
        recorder(out, Script({(0, 3): tap("return"), (1, 2): tap("escape")})).run()
    assert not out.exists()


def test_the_starting_overlay_shows_the_new_episodes_lives(tmp_path):
    """Breakout served and left alone loses lives; the next episode's "starting" screen shows
    the new episode's 5 (not what the last one had left), and so does its play."""
    seen: list[tuple[str, int | None]] = []

    class Look(Script):
        def __call__(self, rec):
            if rec.phase == "play" and rec.attempt == 1 and rec.step == 1:
                seen.append(("playing", rec.hud.lives))
            super().__call__(rec)

    out = tmp_path / "lives.h5"
    script = Look({(0, 1): tap("space"), (0, 300): tap("return"), (1, 2): tap("escape")})
    rec = recorder(out, script)
    open_window = rec._open

    def opened() -> None:
        open_window()
        overlay = rec.display.overlay

        def looked(title, lines, hud):
            if title.startswith("Episode 1"):
                seen.append(("starting", hud.lives))
            overlay(title, lines, hud)

        rec.display.overlay = looked

    rec._open = opened
    rec.run()
    with DemoFile(out) as demos:
        assert demos.load(0).lives[-1] < 5  # the first episode lost some
    assert seen == [("starting", 5), ("playing", 5)]


@pytest.mark.parametrize("zoom", [2, 3])
def test_the_status_line_keeps_one_font_size_whatever_the_action(zoom):
    d = Display("t", ATARI, zoom=zoom)
    width = d.screen.get_width() - 32
    heights = {
        action: d._status(Hud("Breakout", step=123, lives=5, action=action, rate=15), width)[0]
        .get_height()
        for action in ("NOOP", "FIRE", "UPRIGHTFIRE", "DOWNRIGHTFIRE")
    }
    assert len(set(heights.values())) == 1, heights
    d.close()


def test_a_text_screen_has_one_font_size_for_its_lines():
    """The largest size at which every line fits, or BODY_MIN_PX with the longer ones
    wrapped rather than all of them shrunk."""
    d = Display("t", ATARI, zoom=2)
    width = 320 - 32  # a window resized to zoom 2's game width
    lines = ["Keys:", "  arrows / WASD: move, space: fire", "Recording to demos.h5 (a new file).",
             "Press Enter or space to start, Esc to quit."]  # fmt: skip
    px = d._body_px(tuple(lines), width)
    assert BODY_MIN_PX <= px and all(d.fonts.get(px).size(x)[0] <= width for x in lines)
    assert d.fonts.get(px + 1).size(max(lines, key=len))[0] > width  # the largest that fits
    long = [*lines, "Recording to demos.h5 (episode 12 on), which the others record into too."]
    assert d._body_px(tuple(long), width) == BODY_MIN_PX
    wrapped = d._text(long[-1], width, (0, 0, 0), BODY_MIN_PX, least=BODY_MIN_PX)
    assert len(wrapped) > 1 and all(s.get_width() <= width for s in wrapped)
    d.close()


@pytest.mark.parametrize(
    "display, remote",
    [(":0", False), (":1.0", False), ("unix:0", False), ("/tmp/launch-x/org.x:0", False),
     ("localhost:10.0", True), ("workstation:0", True), (None, False)],
)  # fmt: skip
def test_remote_displays_are_told_apart(display, remote):
    assert remote_display(display) is remote


def test_a_remote_display_gets_a_smaller_default_zoom(monkeypatch):
    def x11() -> str:
        pygame.display.init()
        return "x11"

    monkeypatch.setattr(display_module, "open_video", x11)
    monkeypatch.setenv("DISPLAY", "localhost:10.0")
    pygame.display.init()
    fits = fit_zoom(ATARI, pygame.display.get_desktop_sizes()[0])
    d = Display("t", ATARI)
    assert d.zoom == min(fits, 2) and d.draw_every == SLOW_DRAW_EVERY
    if fits > 2:
        assert d.warning == (
            "slow display (remote display DISPLAY=localhost:10.0): zoom 2 and 1 frame in 2 "
            "drawn; the game and the recording keep real time (--zoom to choose)"
        )
    d.close()
    d = Display("t", ATARI, zoom=3)  # asked for: kept, when it fits
    assert d.zoom == min(3, fits) and d.draw_every == SLOW_DRAW_EVERY
    assert d.warning.startswith("slow display (remote display DISPLAY=localhost:10.0): 1 frame")
    d.close()


def test_what_makes_a_display_slow_before_it_is_opened(monkeypatch):
    monkeypatch.setattr(display_module, "shared_memory", lambda display: display != ":5")
    assert slow_display("x11", ":5") == "no shared memory (MIT-SHM) on DISPLAY=:5"
    assert slow_display("x11", ":0") == ""
    assert slow_display("x11", "localhost:10.0") == "remote display DISPLAY=localhost:10.0"
    assert slow_display("wayland", ":5") == slow_display("dummy", "localhost:10.0") == ""


def test_a_window_slow_to_send_gets_a_smaller_zoom_and_half_its_frames_drawn(tmp_path, monkeypatch):
    """Sending the whole window slower than SLOW_SEND_MS as it opens marks the display slow: the
    default zoom is at most SLOW_ZOOM and one emulator frame in SLOW_DRAW_EVERY is drawn; the
    episode recorded is the same, step for step. A zoom asked for is kept."""
    monkeypatch.delenv("DISPLAY", raising=False)
    keys = {(0, 3): [pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RIGHT, mod=0)],
            (0, 40): tap("escape")}  # fmt: skip
    fast = recorder(tmp_path / "fast.h5", Script(keys))
    fast.run()
    assert fast.display.draw_every == 1 and fast.stats.thinned == 0

    flip = pygame.display.flip

    def slow_flip():
        time.sleep(1.5 * SLOW_SEND_MS / 1000)
        flip()

    monkeypatch.setattr(pygame.display, "flip", slow_flip)
    d = Display("t", ATARI)
    fits = fit_zoom(ATARI, pygame.display.get_desktop_sizes()[0])
    assert d.zoom == min(fits, SLOW_ZOOM) and d.draw_every == SLOW_DRAW_EVERY
    assert d.warning.startswith("slow display (the whole window took ")
    d.close()
    d = Display("t", ATARI, zoom=4)
    assert d.zoom == 4 and d.draw_every == SLOW_DRAW_EVERY
    d.close()

    pages = []
    text_screen = Display.text_screen
    monkeypatch.setattr(Display, "text_screen", lambda d, *a: pages.append(a) or text_screen(d, *a))
    slow = recorder(tmp_path / "slow.h5", Script(keys), zoom=None, start_screen=True)
    slow.run()
    assert f"{slow.display.warning}." in pages[0][1]  # the start screen says it too
    stats = slow.stats
    assert slow.display.draw_every == SLOW_DRAW_EVERY and stats.undrawn == 0
    assert len(stats.shown) + stats.thinned == len(stats.work) == len(fast.stats.work)
    assert abs(stats.thinned - len(stats.work) / SLOW_DRAW_EVERY) <= 1
    with DemoFile(tmp_path / "fast.h5") as a, DemoFile(tmp_path / "slow.h5") as b:
        ea, eb = a.load(0), b.load(0)
    assert ea.length == eb.length == 40
    assert np.array_equal(ea.actions, eb.actions)
    assert np.array_equal(ea.observations, eb.observations)


@pytest.mark.parametrize("screen", [(800, 600), (1024, 768), (1366, 768), (1920, 1080)])
@pytest.mark.parametrize("game", ["Breakout", "MontezumaRevenge"])
def test_the_hud_text_is_never_under_16_px_at_the_default_zoom(screen, game):
    """At the zoom that fits each screen (2, 3, 3, 4 for Atari) the status line, with a long
    action, a 5-digit score and step, fits on one line at HUD_MIN_PX or more: the window is at
    least MIN_WIDTH wide, and the game's name is dropped (the title has it) only where keeping
    it would take the text under HUD_MIN_PX."""
    zoom = fit_zoom(ATARI, screen)
    d = Display("t", ATARI, zoom=zoom)
    width = d.screen.get_width() - 32
    assert d.screen.get_width() == max(MIN_WIDTH, 160 * zoom)
    hud = Hud(game, episode=12, score=12345, lives=4, step=12345, action="UPRIGHTFIRE", rate=15)
    (line,) = d._status(hud, width)
    assert line.get_height() >= d.fonts.get(HUD_MIN_PX).get_height() and line.get_width() <= width
    widest = replace(hud, action="DOWNRIGHTFIRE").text()
    named = d.fonts.get(HUD_MIN_PX).size(widest)[0] <= width  # kept where it fits at the least
    text = hud.text() if named else replace(hud, game="").text()
    widths = {d.fonts.get(px).size(text)[0] for px in range(HUD_MIN_PX, HUD_FONT_PX + 1)}
    assert line.get_width() in widths, (line.get_width(), text)
    message = d._text("display too slow: 12 of 15 steps/s; try --zoom 2", width, (0, 0, 0),
                      least=HUD_MIN_PX)  # fmt: skip
    assert all(s.get_height() >= d.fonts.get(HUD_MIN_PX).get_height() for s in message)
    d.close()
