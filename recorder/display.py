"""The recorder's pygame window: the game scaled to fit the screen, a HUD bar, text screens.

`open_video()` starts pygame's video and refuses SDL's windowless fallbacks, so a missing
display is one clear error instead of an invisible window. Xlib's handlers are replaced: X
protocol errors (the window destroyed from outside) are collected for the recorder to act on,
and a lost connection to the X server calls `on_x_lost`'s callback before the exit Xlib forces.
`fit_zoom` picks the largest zoom whose window fits the screen. The window can be resized; the
game keeps its aspect ratio.

A slow X display (`slow_display`: a remote DISPLAY, a server without shared memory, or a
whole window that took over SLOW_SEND_MS to send when it opened) gets a default zoom of at most
SLOW_ZOOM and only one frame in SLOW_DRAW_EVERY drawn (`Display.draw_every`); the game's clock
and what is recorded do not change.

Each game frame sends only what changed to the screen (`pygame.display.update(rects)`): the
game's rectangle, and the HUD bar when its text changes; the whole window after a resize or a
text screen. Measured under Xvfb with SDL's x11 driver (benchmarks/bench_recorder.py), this
software path cost about what SDL's renderer (`pygame.SCALED`) did, and keeps the HUD's text
at the screen's resolution, so it is the one used.
"""

from __future__ import annotations

import ctypes
import functools
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
import pygame  # noqa: E402

HUD_ROW = 24  # one line of HUD text
HUD_HEIGHT = 2 * HUD_ROW  # status line and message line
HUD_FONT_PX, TITLE_FONT_PX, MIN_FONT_PX = 22, 36, 12
# The HUD's text is not smaller than this (the status line drops the game's name, which the
# window's title has, to keep it), unless the window is resized narrower than MIN_WIDTH.
HUD_MIN_PX = 16
# The window is at least this wide (a narrower game is centred in it): Atari's status line fits
# at HUD_MIN_PX, as at zoom 3.
MIN_WIDTH = 480
BODY_MIN_PX = 16  # a text screen's lines: wrapped rather than smaller than this
# Left free on the screen for a window's title bar and a desktop panel.
SCREEN_MARGIN = (20, 80)
NO_WINDOW_DRIVERS = ("offscreen", "dummy")
# On a slow X display every frame drawn is sent through the X connection (ssh -X: across the
# network, DISPLAY=localhost:10.0; a server without MIT-SHM: through its socket, as SDL then
# sends images with XPutImage): the default zoom is at most SLOW_ZOOM, and one emulator frame in
# SLOW_DRAW_EVERY is drawn (Atari: 30 of 60 a second).
SLOW_ZOOM, SLOW_DRAW_EVERY = 2, 2
# The window is sent whole SEND_PROBES times when it opens; a median over SLOW_SEND_MS (about 2
# frames at 60 Hz) marks the display slow. Measured under Xvfb on a loaded 2-core VM: 8 ms for
# a 480x678 window (zoom 3; max 11), 12 ms for 640x888 (zoom 4; max 21); over ssh -X the 1.3 MB
# of a 480x678 window take about 100 ms on a 100 Mbit/s link.
SEND_PROBES, SLOW_SEND_MS = 5, 30.0
BACKGROUND = (0, 0, 0)
TEXT = (230, 230, 230)
DIM = (150, 150, 150)
RED = (230, 30, 30)
AMBER = (240, 180, 40)
# The HUD's status line takes the font size that fits its text with this action in it, so the
# size does not change as the action does (the longest of ALE's 18 names).
WIDEST_ACTION = "DOWNRIGHTFIRE"


class NoDisplayError(RuntimeError):
    """There is no screen to open the game window on."""


# X errors of this process (text of each), caught instead of Xlib's default handler, which
# prints them and exits 1 (a window destroyed by another client: the episode played lost).
X_ERRORS: list[str] = []
# Exit status after the connection to the X server is lost (an X I/O error).
X_LOST_EXIT = 1
# Called with the X display's name when the connection to the X server is lost; see on_x_lost.
XLostCallback = Callable[[str], None]
_x_lost: XLostCallback | None = None
_x_handlers: tuple = ()  # the ctypes callbacks Xlib holds: kept alive here
_x_install: Callable[[], None] | None = None


def on_x_lost(callback: XLostCallback | None) -> None:
    """Call `callback(display name)` when the connection to the X server is lost (the server
    ended, an ssh -X tunnel dropped), then exit with X_LOST_EXIT: Xlib's I/O error handler
    must not return. None: only a line on stderr before the exit (instead of Xlib's)."""
    global _x_lost
    _x_lost = callback


def _lost_x(name: str) -> None:
    """Xlib's I/O error, in the thread that met it: the callback, a flush, the exit."""
    try:
        if _x_lost is not None:
            _x_lost(name)
        else:
            print(f"lost the connection to the X display {name}", file=sys.stderr)
    except BaseException as e:  # one line, never a traceback out of a C callback
        print(f"lost the connection to the X display {name}; then {e!r}", file=sys.stderr)
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(X_LOST_EXIT)


@functools.cache
def _libx11() -> ctypes.CDLL | None:
    """libX11, the library SDL's x11 driver loads too; None where there is none."""
    try:
        return ctypes.CDLL("libX11.so.6")
    except OSError:
        return None


def catch_x_errors() -> bool:
    """Route Xlib's protocol errors (BadWindow, BadDrawable ...) into X_ERRORS and its I/O
    error (the connection lost) to `on_x_lost`'s callback (again, if something else was put in
    their place); True when done (libX11 is there: SDL's x11 driver loads the same library,
    and installs no I/O error handler of its own)."""
    global _x_handlers, _x_install
    if _x_install is not None:
        _x_install()
        return True
    x11 = _libx11()
    if x11 is None:
        return False

    class XErrorEvent(ctypes.Structure):
        _fields_ = [
            ("type", ctypes.c_int), ("display", ctypes.c_void_p),
            ("resourceid", ctypes.c_ulong), ("serial", ctypes.c_ulong),
            ("error_code", ctypes.c_ubyte), ("request_code", ctypes.c_ubyte),
            ("minor_code", ctypes.c_ubyte),
        ]  # fmt: skip

    handler_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(XErrorEvent))
    io_handler_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)
    x11.XGetErrorText.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    x11.XDisplayString.argtypes = [ctypes.c_void_p]
    x11.XDisplayString.restype = ctypes.c_char_p

    def handler(display: int, event: ctypes._Pointer) -> int:
        e = event.contents
        text = ctypes.create_string_buffer(160)
        x11.XGetErrorText(display, e.error_code, text, len(text))
        X_ERRORS.append(f"{text.value.decode(errors='replace')}, request {e.request_code}")
        return 0

    def io_handler(display: int) -> int:
        name = (x11.XDisplayString(display) or b"").decode(errors="replace")
        _lost_x(name or os.environ.get("DISPLAY", "?"))
        return 0  # not reached

    _x_handlers = (handler_type(handler), io_handler_type(io_handler))
    x11.XSetErrorHandler.argtypes = [handler_type]
    x11.XSetErrorHandler.restype = ctypes.c_void_p
    x11.XSetIOErrorHandler.argtypes = [io_handler_type]
    x11.XSetIOErrorHandler.restype = ctypes.c_void_p

    def install() -> None:
        x11.XSetErrorHandler(_x_handlers[0])
        x11.XSetIOErrorHandler(_x_handlers[1])

    _x_install = install
    install()
    return True


WINDOWLESS = "or record a policy without a window: --policy ... --headless"


def open_video(alternative: str = WINDOWLESS) -> str:
    """Start pygame's video and return its driver; NoDisplayError when it has no window
    (its message ends with `alternative`, what to do instead).

    Without a display SDL quietly falls back to its `offscreen` driver (and libwayland prints
    a line about XDG_RUNTIME_DIR while SDL looks for one): that output is held back and the
    fallback refused. A driver named in SDL_VIDEODRIVER is taken as asked for, so
    `SDL_VIDEODRIVER=dummy` still runs the loop without a window (the tests do).
    """
    # Before SDL's x11 driver starts: it keeps the handler it finds and puts it back on quit
    # (when closing a window that is already gone raises one more X error).
    catch_x_errors()
    with tempfile.TemporaryFile() as held:
        saved = os.dup(2)
        sys.stderr.flush()
        os.dup2(held.fileno(), 2)
        try:
            pygame.display.init()
            driver = pygame.display.get_driver()
        except pygame.error as e:
            driver, failed = "", str(e)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        asked = os.environ.get("SDL_VIDEODRIVER", "")
        if driver and (driver not in NO_WINDOW_DRIVERS or driver in asked.split(",")):
            held.seek(0)
            sys.stderr.write(held.read().decode(errors="replace"))  # a real window's warnings
            return driver
    if driver:
        pygame.display.quit()
        display = os.environ.get("DISPLAY")
        why = f"DISPLAY={display} cannot be opened" if display else "DISPLAY is not set"
        raise NoDisplayError(
            f"no display for the game window ({why}; SDL would fall back to its {driver} "
            "driver and show nothing): play where there is a screen (ssh -X or -Y -C from a "
            f"remote machine works, slower), {alternative}"
        )
    raise NoDisplayError(f"cannot open the game window ({failed})")


def fit_zoom(frame_shape: tuple[int, int], screen_size: tuple[int, int]) -> float:
    """The largest zoom whose window (HUD included) fits `screen_size` less SCREEN_MARGIN.

    A whole number (sharp pixels) when at least 1 fits; frames larger than the screen get
    the fraction that fits.
    """
    h, w = frame_shape
    room_w = screen_size[0] - SCREEN_MARGIN[0]
    room_h = screen_size[1] - SCREEN_MARGIN[1] - HUD_HEIGHT
    best = min(room_w / w, room_h / h)
    return float(max(1, int(best))) if best >= 1 else max(best, 0.1)


def remote_display(display: str | None) -> bool:
    """Whether an X DISPLAY names another host ("localhost:10.0" as ssh -X sets, "host:0"),
    not this machine's own server (":0", "unix:0")."""
    host = (display or "").rpartition(":")[0]
    return host not in ("", "unix") and not host.startswith("/")


def shared_memory(display: str | None) -> bool | None:
    """Whether the X server of `display` offers MIT-SHM (SDL draws a window through shared
    memory then; without it every frame's pixels go through the X connection); None when it
    cannot be asked."""
    x11 = _libx11()
    if x11 is None or not display:
        return None
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    query = x11.XQueryExtension
    query.argtypes = [ctypes.c_void_p, ctypes.c_char_p, *[ctypes.POINTER(ctypes.c_int)] * 3]
    dpy = x11.XOpenDisplay(display.encode())
    if not dpy:
        return None
    try:
        codes = [ctypes.c_int() for _ in range(3)]
        return bool(query(dpy, b"MIT-SHM", *(ctypes.byref(c) for c in codes)))
    finally:
        x11.XCloseDisplay(dpy)


def slow_display(driver: str, display: str | None) -> str:
    """Why drawing on SDL's `driver` at X `display` will be slow, before any window is open
    ("" when nothing says so): a remote display, or a server without shared memory."""
    if driver != "x11":
        return ""
    if remote_display(display):
        return f"remote display DISPLAY={display}"
    if shared_memory(display) is False:
        return f"no shared memory (MIT-SHM) on DISPLAY={display}"
    return ""


@dataclass
class Hud:
    """What the HUD bar shows. `episode` is the episode's index in the file (or its number,
    of `episodes`, when watching). `detail` is a second line (the watched agent's Q-values),
    shown where no message is."""

    game: str
    episode: int = 0
    episodes: int | None = None
    score: float = 0.0
    step: int = 0
    speed: float = 1.0
    rate: float = 0.0  # steps per second at this speed (0: not shown)
    lives: int | None = None  # None for games without lives
    action: str = ""
    recording: bool = True
    message: str = ""
    detail: str = ""

    def text(self) -> str:
        """The status line (the message goes on the line below)."""
        of = f"/{self.episodes}" if self.episodes is not None else ""
        parts = [self.game, f"ep {self.episode}{of}", f"score {self.score:g}"]
        parts = parts if self.game else parts[1:]
        if self.lives is not None:
            parts.append(f"lives {self.lives}")
        parts.append(f"step {self.step}")
        if self.action:
            parts.append(self.action)
        rate = f" ({self.rate:.3g} steps/s)" if self.rate else ""
        parts.append(f"speed {self.speed:.3g}x{rate}")
        return "  ".join(parts)


class Fonts:
    """pygame fonts by pixel size, and text fitted to a width by shrinking, then wrapping."""

    def __init__(self) -> None:
        pygame.font.init()
        self._fonts: dict[int, pygame.font.Font] = {}

    def get(self, px: int) -> pygame.font.Font:
        if px not in self._fonts:
            self._fonts[px] = pygame.font.Font(None, px)
        return self._fonts[px]

    def fit(
        self, text: str, width: int, px: int = HUD_FONT_PX, least: int = MIN_FONT_PX
    ) -> tuple[pygame.font.Font, list]:
        """(font, lines): the largest size from `px` down to `least` at which `text` fits
        `width` on one line; below that, `text` wrapped into lines at `least`."""
        for size in range(px, least - 1, -1):
            if self.get(size).size(text)[0] <= width:
                return self.get(size), [text]
        font, lines, line = self.get(least), [], ""
        for word in text.split(" "):
            candidate = f"{line} {word}" if line else word
            if line and font.size(candidate)[0] > width:
                lines.append(line)
                line = word
            else:
                line = candidate
        return font, [*lines, line]


class Display:
    """A resizable window showing RGB frames scaled by `zoom` (None: fit the screen), a HUD
    bar on top. `size` is the window's size at start. A zoom too large for the screen is
    brought down to the one that fits; on a slow display (`slow` says why, "" otherwise) the
    default zoom is at most SLOW_ZOOM and `draw_every` is SLOW_DRAW_EVERY (1 otherwise: every
    frame is to be drawn); `warning` says what was changed and why ("" otherwise). Drivers
    without a screen (dummy) take any zoom."""

    def __init__(self, title: str, frame_shape: tuple[int, int], zoom: float | None = None):
        if zoom is not None and zoom <= 0:
            raise ValueError(f"zoom must be positive, got {zoom}")
        driver = open_video()
        self.fonts = Fonts()
        h, w = frame_shape
        desktop = pygame.display.get_desktop_sizes()[0]
        fits = fit_zoom(frame_shape, desktop)
        warnings = []
        chosen = zoom is None
        if zoom is None:
            zoom = fits
        elif zoom > fits and driver not in NO_WINDOW_DRIVERS:
            warnings.append(
                f"--zoom {zoom:g} does not fit the {desktop[0]}x{desktop[1]} screen (the window "
                f"would be {round(w * zoom)}x{round(h * zoom) + HUD_HEIGHT}): zoom {fits:g}"
            )
            zoom = fits
        self.slow = slow_display(driver, os.environ.get("DISPLAY"))
        smaller = chosen and zoom > SLOW_ZOOM
        if self.slow and smaller:
            zoom = SLOW_ZOOM
        self.frame_size = (w, h)
        self._x11 = driver == "x11"
        X_ERRORS.clear()
        if self._x11:
            catch_x_errors()
        self._open(zoom)
        pygame.display.set_caption(title)
        if not self.slow:
            ms = self._send_ms()
            if ms > SLOW_SEND_MS:
                self.slow = f"the whole window took {ms:.0f} ms to send"
                if smaller:
                    self._open(SLOW_ZOOM)
        self.draw_every = SLOW_DRAW_EVERY if self.slow else 1
        if self.slow:
            what = f"zoom {self.zoom:g} and " if smaller else ""
            warnings.append(
                f"slow display ({self.slow}): {what}1 frame in {SLOW_DRAW_EVERY} drawn; the game "
                "and the recording keep real time" + (" (--zoom to choose)" if smaller else "")
            )
        self.warning = "; ".join(warnings)
        self._last: np.ndarray | None = None
        self._rendered: dict[tuple, Any] = {}  # rendered lines, and text screens' sizes
        self._scaled: pygame.Surface | None = None
        self._whole = True  # the next draw sends the whole window (not only what changed)
        self._hud_key: tuple | None = None  # what the HUD bar on screen shows
        self._sized = (0, 0)  # the window's size when it was last sent whole

    def _open(self, zoom: float) -> None:
        """The window (again) at `zoom`."""
        w, h = self.frame_size
        self.zoom = zoom
        self.size = (max(MIN_WIDTH, round(w * zoom)), max(1, round(h * zoom)) + HUD_HEIGHT)
        self.screen = pygame.display.set_mode(self.size, pygame.RESIZABLE)

    def _send_ms(self) -> float:
        """The median milliseconds of sending the whole (black) window to the screen, over
        SEND_PROBES sends after a first one."""
        self.screen.fill(BACKGROUND)
        pygame.display.flip()
        times = []
        for _ in range(SEND_PROBES):
            t = time.perf_counter()
            pygame.display.flip()
            times.append(time.perf_counter() - t)
        return float(np.median(times)) * 1000

    @property
    def lost(self) -> str:
        """Why the window is gone ("" while it is there): the first X error since it opened
        (another client destroyed it, or the X server refused it). Nothing is drawn then."""
        return X_ERRORS[0] if X_ERRORS else ""

    def _surface(self) -> pygame.Surface:
        """The window's surface; a resize replaces it (and the next draw sends it all)."""
        screen = pygame.display.get_surface()
        if screen is not self.screen or self._scaled is None or screen.get_size() != self._sized:
            self.screen = screen
            self.screen.fill(BACKGROUND)
            self._whole = True
        return self.screen

    def _game_rect(self) -> pygame.Rect:
        """The largest area under the HUD with the frame's aspect ratio, centred."""
        sw, sh = self.screen.get_size()
        fw, fh = self.frame_size
        avail_h = max(1, sh - HUD_HEIGHT)
        scale = min(sw / fw, avail_h / fh)
        w, h = max(1, int(fw * scale)), max(1, int(fh * scale))
        return pygame.Rect((sw - w) // 2, HUD_HEIGHT + (avail_h - h) // 2, w, h)

    def _text(
        self,
        text: str,
        width: int,
        color: tuple[int, int, int],
        px: int = HUD_FONT_PX,
        least: int = MIN_FONT_PX,
    ) -> list[pygame.Surface]:
        """`text` rendered to fit `width` (`Fonts.fit`), one surface a line (cached: drawn
        every frame)."""
        key = (text, width, color, px, least)
        if key not in self._rendered:
            if len(self._rendered) > 64:
                self._rendered.clear()
            font, lines = self.fonts.fit(text, width, px, least)
            self._rendered[key] = [font.render(line, True, color) for line in lines]
        return self._rendered[key]

    def _status(self, hud: Hud, width: int) -> list[pygame.Surface]:
        """The status line at the size that fits it with WIDEST_ACTION as its action (one size
        whatever the action), from HUD_FONT_PX down to HUD_MIN_PX; without the game's name
        when only that keeps it there; shrunk or wrapped further only when even that does not
        fit."""
        for shown in (hud, replace(hud, game="")):
            text = shown.text()
            action = max(shown.action, WIDEST_ACTION, key=len) if shown.action else ""
            widest = replace(shown, action=action).text()
            key = ("status", text, widest, width)
            if key not in self._rendered:
                font, lines = self.fonts.fit(widest, width, least=HUD_MIN_PX)
                fits = len(lines) == 1 and font.size(text)[0] <= width
                if len(self._rendered) > 64:
                    self._rendered.clear()
                self._rendered[key] = [font.render(text, True, TEXT)] if fits else None
            if self._rendered[key] is not None:
                return self._rendered[key]
        return self._text(text, width, TEXT)

    def _hud(self, hud: Hud) -> pygame.Rect:
        """Draw the HUD bar; the area it covered (more than the bar when the message wraps)."""
        width = self.screen.get_width()
        status = self._status(hud, max(1, width - 32))
        pygame.draw.rect(self.screen, BACKGROUND, (0, 0, width, HUD_HEIGHT))
        if hud.recording:
            pygame.draw.circle(self.screen, RED, (14, HUD_ROW // 2), 7)
        y = 0
        for line in status:
            self.screen.blit(line, (28, y + (HUD_ROW - line.get_height()) // 2))
            y += line.get_height()
        second, color = (hud.message, AMBER) if hud.message else (hud.detail, TEXT)
        if second:
            lines = self._text(second, max(1, width - 16), color, least=HUD_MIN_PX)
            y = max(y, HUD_ROW)
            rows = sum(line.get_height() for line in lines)
            if y + rows > HUD_HEIGHT:  # wrapped past the bar: a dark strip over the game
                pygame.draw.rect(self.screen, BACKGROUND, (0, HUD_HEIGHT, width, y + rows))
            for line in lines:
                self.screen.blit(line, (8, y + (HUD_ROW - line.get_height()) // 2))
                y += line.get_height()
        # Past the bar, the strip drawn above reaches HUD_HEIGHT + y.
        return pygame.Rect(0, 0, width, HUD_HEIGHT + y if y > HUD_HEIGHT else HUD_HEIGHT)

    def draw(self, rgb: np.ndarray, hud: Hud) -> None:
        """Show one frame (H x W x 3 uint8) and the HUD: the game's rectangle is sent to the
        screen, the HUD's only when its text changed, the whole window after a resize."""
        if self.lost:
            return
        rect = self._frame(rgb)
        key = (hud.text(), hud.message, hud.detail, hud.recording)
        if self._whole:
            self._hud_key = None
        rects = [rect]
        if key != self._hud_key:
            covered = self._hud(hud)
            # A message wrapped over the game is drawn again over each new frame.
            self._hud_key = key if covered.height <= HUD_HEIGHT else None
            rects.append(covered)
        self._present(rects)

    def _present(self, rects: list[pygame.Rect]) -> None:
        """Send `rects` of the window to the screen (all of it when `_whole` is set)."""
        if self._whole:
            pygame.display.flip()
            self._whole = False
            self._sized = self.screen.get_size()
        else:
            pygame.display.update(rects)

    def _frame(self, rgb: np.ndarray) -> pygame.Rect:
        """Draw `rgb` scaled into the game's rectangle (not yet on screen); the rectangle."""
        self._surface()
        self._last = rgb
        rect = self._game_rect()
        frame = pygame.image.frombuffer(np.ascontiguousarray(rgb), self.frame_size, "RGB")
        if self._scaled is None or self._scaled.get_size() != rect.size:
            self._scaled = pygame.Surface(rect.size, 0, frame)
            self.screen.fill(BACKGROUND)
            self._whole = True
        pygame.transform.scale(frame, rect.size, self._scaled)
        self.screen.blit(self._scaled, rect.topleft)
        return rect

    def _lines(self, title: str, lines: list[str]) -> None:
        width = max(1, self.screen.get_width() - 32)
        y = HUD_HEIGHT + 12
        for surface in self._text(title, width, TEXT, TITLE_FONT_PX):
            self.screen.blit(surface, (16, y))
            y += surface.get_height()
        y += 8
        px = self._body_px(tuple(lines), width)
        for line in lines:
            color = DIM if line.startswith("  ") else TEXT
            for surface in self._text(line, width, color, px, least=px):
                self.screen.blit(surface, (16, y))
                y += surface.get_height()

    def _body_px(self, lines: tuple[str, ...], width: int) -> int:
        """One font size for all of a text screen's lines: the largest at which each fits
        `width`, but not under BODY_MIN_PX (lines longer than that are wrapped at it)."""
        key = ("px", lines, width)
        if key not in self._rendered:
            fits = [
                next((px for px in range(HUD_FONT_PX, BODY_MIN_PX, -1)
                      if self.fonts.get(px).size(line)[0] <= width), BODY_MIN_PX)
                for line in lines
            ]  # fmt: skip
            self._rendered[key] = min(fits, default=HUD_FONT_PX)
        return self._rendered[key]

    def text_screen(self, title: str, lines: list[str], hud: Hud | None = None) -> None:
        """A full-window page of text (the start screen)."""
        if self.lost:
            return
        self._surface().fill(BACKGROUND)
        self._lines(title, lines)
        if hud is not None:
            self._hud(hud)
        self._whole = True
        self._present([])
        self._whole = True  # the game's next frame replaces all of this page

    def overlay(self, title: str, lines: list[str], hud: Hud) -> None:
        """The last frame, darkened, with text over it (pause and press-a-key screens).

        Drawn afresh each call, so calling it again (after a resize) changes nothing else."""
        if self.lost:
            return
        if self._last is not None:
            self._frame(self._last)
        else:
            self._surface().fill(BACKGROUND)
        shade = pygame.Surface(self.screen.get_size(), pygame.SRCALPHA)
        shade.fill((0, 0, 0, 170))
        self.screen.blit(shade, (0, 0))
        self._lines(title, lines)
        self._hud(hud)
        self._whole = True
        self._present([])
        self._whole = True  # the game's next frame replaces all of this page

    def close(self) -> None:
        pygame.display.quit()
