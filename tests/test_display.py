"""The recorder's window: the zoom that fits the screen, the HUD line, text that fits."""

from __future__ import annotations

import pygame
import pytest

from recorder.display import (
    HUD_FONT_PX,
    HUD_HEIGHT,
    MIN_FONT_PX,
    MIN_WIDTH,
    SCREEN_MARGIN,
    Display,
    Fonts,
    Hud,
    fit_zoom,
    open_video,
)

ATARI = (210, 160)  # (height, width) of an ALE screen
CARTPOLE = (400, 600)


@pytest.mark.parametrize(
    "frame, screen, zoom",
    [
        (ATARI, (1024, 768), 3),  # 480 x (630 + HUD) fits 1004 x 688; zoom 4 (868 high) not
        (ATARI, (1920, 1080), 4),  # 1000 - 48 = 952 rows: 4 x 210 = 840
        (ATARI, (2560, 1440), 6),  # 1312 rows: 6 x 210 = 1260
        (ATARI, (800, 600), 2),
        (ATARI, (320, 300), (300 - 80 - HUD_HEIGHT) / 210),  # too small for 1: the fraction
        (CARTPOLE, (1024, 768), 1),
        (CARTPOLE, (640, 480), (480 - 80 - HUD_HEIGHT) / 400),  # larger than the screen
    ],
)
def test_fit_zoom_by_hand(frame, screen, zoom):
    assert fit_zoom(frame, screen) == pytest.approx(zoom)


def test_the_largest_zoom_that_fits_is_chosen():
    """Brute force: the chosen zoom fits and one more does not."""
    for w in range(300, 3000, 97):
        for h in range(300, 2000, 89):
            z = fit_zoom(ATARI, (w, h))
            fits = [
                160 * k <= w - SCREEN_MARGIN[0] and 210 * k + HUD_HEIGHT <= h - SCREEN_MARGIN[1]
                for k in (z, z + 1)
            ]
            assert fits == [True, False], (w, h, z)


def test_display_opens_at_the_zoom_that_fits_and_keeps_an_explicit_one():
    assert open_video() == "dummy"  # asked for by SDL_VIDEODRIVER, so not refused
    (desktop,) = pygame.display.get_desktop_sizes()[:1]
    d = Display("t", ATARI)
    assert d.zoom == fit_zoom(ATARI, desktop)
    size = (max(MIN_WIDTH, 160 * d.zoom), 210 * d.zoom + HUD_HEIGHT)
    assert d.screen.get_size() == size == d.size
    d.close()
    d = Display("t", ATARI, zoom=2)  # the game 320 wide, centred in a window as wide as the HUD
    assert d.screen.get_size() == (MIN_WIDTH, 420 + HUD_HEIGHT)
    d.close()


def test_hud_status_line():
    hud = Hud("Hero", episode=7, score=150, lives=3, step=42, action="RIGHTFIRE", speed=0.5)
    hud.rate = 7.5
    assert hud.text() == (
        "Hero  ep 7  score 150  lives 3  step 42  RIGHTFIRE  speed 0.5x (7.5 steps/s)"
    )
    cart = Hud("CartPole-v1", speed=0.2, action="push left")
    assert cart.text() == "CartPole-v1  ep 0  score 0  step 0  push left  speed 0.2x"  # no lives


def test_text_shrinks_then_wraps_to_fit():
    pygame.font.init()
    fonts = Fonts()
    font, lines = fonts.fit("short", 400)
    assert lines == ["short"] and font is fonts.get(HUD_FONT_PX)
    text = "saved episode 12: 3456 steps, score 12345, player_save"
    full = fonts.get(HUD_FONT_PX).size(text)[0]
    font, lines = fonts.fit(text, int(full * 0.8))  # shrinks
    assert lines == [text] and font.size(text)[0] <= int(full * 0.8) and font is not fonts.get(
        HUD_FONT_PX
    )
    font, lines = fonts.fit(text, 150)  # too wide even at the smallest size: wraps
    assert font is fonts.get(MIN_FONT_PX) and len(lines) > 1
    assert " ".join(lines) == text and all(font.size(x)[0] <= 150 for x in lines)
