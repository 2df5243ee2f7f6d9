"""The keyboard recorder: a pygame game loop that records people (or a policy) playing.

Every emulator frame goes through the environment's `on_frame` callback, paced at 60 x speed
frames/s (gym environments: their render fps x speed) and drawn; when drawing falls behind
that clock, frames are emulated and recorded as always but not drawn (at most MAX_UNDRAWN in
a row), so the game keeps its time; on a display found slow when the window opened, only one frame
in `Display.draw_every` is drawn to begin with. Each episode stores the steps per second it actually
played, and the HUD says so when that stays below the target. Keys are read once per agent
step and the action is held for its `frame_skip` frames; keys already held when an episode
starts or play resumes count (the keyboard's state is read, not only key-down events). A key
tapped and released between two steps still counts for the next step. Games whose key map
has `start_keys` (classic control) wait on each episode's first frame for a press of one of
them. Losing the window's focus pauses the game until the player resumes it. Finished
episodes go to a background writer thread, so the window keeps drawing while they are
written.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
import pygame  # noqa: E402

from datasets.env import FRAMES_PER_SECOND, EnvSettings, make_env  # noqa: E402
from datasets.episode import EpisodeBuilder, Policy, end_reason_of  # noqa: E402
from datasets.format import Episode  # noqa: E402
from recorder.display import Display, Hud, on_x_lost, open_video  # noqa: E402
from recorder.keys import (  # noqa: E402
    CONTROL_KEYS,
    CONTROLS_LEGEND,
    GAME_KEYS,
    LEFT_KEYS,
    RIGHT_KEYS,
    SPEEDS,
    action_label,
    default_speed,
    joystick,
    key_map_for,
)
from recorder.resets import ResetsAhead  # noqa: E402
from recorder.saver import BackgroundWriter  # noqa: E402

HUMAN_SOURCE = "human-keyboard"
MESSAGE_SECONDS = 4.0
# What ends an episode from the keyboard, as stored in `end_reason`.
END_BY_COMMAND = {"save": "player_save", "quit": "player_quit"}
# Drawing behind the game's clock: at most this many emulator frames in a row go undrawn
# (Atari at speed 1 still draws 15 frames/s); behind by more than LAG_LIMIT frames' time (a
# stall: the OS, a display that froze, a draw slower than that), the time past it is let go
# rather than raced after.
MAX_UNDRAWN = 3
LAG_LIMIT = 6
# The HUD warns when the steps played over the last SLOW_WINDOW_S stay under SLOW_SHARE of
# the target, until they are back over CLEAR_SHARE.
SLOW_WINDOW_S, SLOW_SHARE, CLEAR_SHARE = 3.0, 0.9, 0.95


class Pace:
    """Steps per second actually played in an episode, pauses left out, and over the last
    SLOW_WINDOW_S (for the HUD's warning)."""

    def __init__(self) -> None:
        self.start(time.perf_counter())

    def start(self, now: float) -> None:
        """A new episode's clock, from `now`."""
        self.t0, self.steps, self.ideal_s, self.paused_s = now, 0, 0.0, 0.0
        self.window: deque[tuple[float, int]] = deque([(now, 0)])
        self.slow: float | None = None  # the window's rate while it is too slow

    def step(self, now: float, target: float) -> None:
        """One step played at `target` steps/s (its ideal duration 1 / target)."""
        self.steps += 1
        self.ideal_s += 1.0 / target
        self.window.append((now, self.steps))
        while len(self.window) > 2 and now - self.window[1][0] >= SLOW_WINDOW_S:
            self.window.popleft()
        t, n = self.window[0]
        if now - t >= SLOW_WINDOW_S:
            rate = (self.steps - n) / (now - t)
            limit = (CLEAR_SHARE if self.slow is not None else SLOW_SHARE) * target
            self.slow = rate if rate < limit else None

    def restart_window(self, now: float) -> None:
        """After a pause or a speed change: the window judges only what follows."""
        self.window = deque([(now, self.steps)])
        self.slow = None

    def played_s(self, now: float) -> float:
        return max(now - self.t0 - self.paused_s, 1e-9)

    def achieved(self, now: float) -> float:
        """Steps per second over the episode so far, pauses left out."""
        return self.steps / self.played_s(now)

    def share(self, now: float) -> float:
        """The share of real time (at the chosen speeds) the episode kept: 1 is on time."""
        return self.ideal_s / self.played_s(now)


def slow_text(rate: float, target: float, zoom: float) -> str:
    """The HUD's words for a display that cannot keep the game's rate."""
    hint = f"try --zoom {math.ceil(zoom) - 1}" if zoom > 1 else "try a local display"
    return f"display too slow: {rate:.0f} of {target:.3g} steps/s; {hint}"


@dataclass
class FrameStats:
    """Per-frame timings of the loop, in seconds (`work` and `cpu` for every emulator frame).

    `work`: time from the end of one frame's pacing sleep to the end of the next frame's
    drawing (emulator, preprocessing, buffering, events, drawing). `shown`: perf_counter
    time at which each frame was put on screen. `cpu`: this thread's CPU time over the same
    span as `work` (the same work without the time the OS gave to other processes).
    """

    work: list[float] = field(default_factory=list)
    shown: list[float] = field(default_factory=list)  # drawn frames only
    cpu: list[float] = field(default_factory=list)
    starts: list[int] = field(default_factory=list)  # index of each episode's first frame
    ends: list[float] = field(default_factory=list)  # perf_counter time of each episode's save
    undrawn: int = 0  # frames emulated but not drawn (drawing was behind the clock)
    thinned: int = 0  # frames not drawn as only one in `Display.draw_every` is (a slow display)


@dataclass
class RecordResult:
    """What a recording session did."""

    saved: list[tuple[int, str]] = field(default_factory=list)  # (length, end_reason)
    scores: list[float] = field(default_factory=list)
    discarded: int = 0
    appended_to: int | None = None  # episodes already in the file, when appending


# A test hook called before every event poll with the recorder; it may post pygame events.
EventHook = Callable[["KeyboardRecorder"], None]


class KeyboardRecorder:
    """Records episodes of `settings` into `out`, played from the keyboard or by a policy;
    `out` None writes nothing (watching an agent: recorder.watch).

    `policy`, when given, is a factory called with the recorder's environment (see
    recorder.headless.resolve_policy); the keys then only control pause, save and quit.

    `speed` None is the game's default (`recorder.keys.default_speed`; 1 for a policy), `zoom`
    None the largest that fits the screen. `phase` is "start", "wait" (for a start key),
    "play" or "paused"; `episode` counts saved episodes, `attempt` started ones (from 0);
    `step` is the current episode's step. `realtime=False` removes the frame-rate cap
    (tests, benchmarks). `resets_ahead` (None: in real time, for Atari) has each episode's
    ROM reload done ahead in a child process (recorder.resets), so episodes start at once.
    """

    TITLE = "dqfd record"  # the window's title, before the game's name
    PAUSE_LINES = ("P: resume", "Backspace: discard", "Enter: save", "Esc: quit")

    def __init__(
        self,
        settings: EnvSettings,
        out: str | os.PathLike | None,
        *,
        episodes: int | None = None,
        speed: float | None = None,
        zoom: float | None = None,
        keep_rgb: bool = False,
        seed: int = 0,
        policy: Callable[[Any], Policy] | None = None,
        source: str = HUMAN_SOURCE,
        realtime: bool = True,
        start_screen: bool = True,
        event_hook: EventHook | None = None,
        echo: Callable[[str], None] = print,
        resets_ahead: bool | None = None,
    ):
        if speed is None:
            speed = default_speed(settings) if policy is None else 1.0
        if speed <= 0:
            raise ValueError(f"speed must be positive, got {speed}")
        if episodes is not None and episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {episodes}")
        self.settings = settings
        self.key_map = key_map_for(settings) if policy is None else None
        self.out = Path(out) if out is not None else None
        self.max_episodes = episodes
        self.speed = float(speed)
        self.zoom = zoom
        self.keep_rgb = keep_rgb
        self.seed = int(seed)
        self.policy_factory = policy
        self.policy: Policy | None = None
        self.source = source
        self.realtime = realtime
        self.show_start = start_screen
        if resets_ahead is None:
            resets_ahead = realtime and settings.kind == "atari"
        self._use_ahead = resets_ahead
        self._ahead: ResetsAhead | None = None
        self.event_hook = event_hook
        # The writer thread logs "saved episode ..." while the game loop logs too: one line at a
        # time, or `print` (text, then newline) can glue two lines together.
        echo_lock = threading.Lock()

        def echo_line(text: str) -> None:
            with echo_lock:
                echo(text)

        self.echo = echo_line
        self.stats = FrameStats()
        self.result = RecordResult()
        self.phase = "start"
        self.step = 0
        self.episode = 0
        self.attempt = -1  # episodes started, discarded ones included, minus one
        self.done = False
        self._held: set[str] = set()
        self._tapped: set[str] = set()
        self._speed_log: list[list[float]] = []
        self._pauses: list[list[Any]] = []
        self._message = ("", 0.0)
        self._lives: int | None = None
        self._start_lives: int | None = None  # a game's lives at every reset (None: no lives)
        self._action = ""
        self.pace = Pace()
        self._undrawn = 0  # frames in a row not drawn
        self._frames = 0  # emulator frames seen by _on_frame
        self._episode_undrawn = 0
        self._notes: dict[int, str] = {}  # id(episode) -> what its "saved" line adds
        self._slow_note = ""  # for the episode being finished
        self._lost_said = False  # the window is gone, and that was said
        self.display: Display | None = None
        self._builder: EpisodeBuilder | None = None  # the episode being played
        self._start_speed = self.speed  # its speed when it started
        self._lost_episode: tuple[int, int | None] | None = None  # (id, index) when X was lost

    # --- entry point -----------------------------------------------------------------------
    def run(self) -> RecordResult:
        """Play until the episode count is reached or the player quits; returns the result."""
        s = self.settings
        open_video()  # NoDisplayError before any file is touched
        self.saver: BackgroundWriter | None = None
        self.first_index = 0
        if self.out is not None:
            self.saver = BackgroundWriter(self.out, s, on_written=self._written)
            self.first_index = self.saver.writer.next_index
            if self.saver.appending:
                self.result.appended_to = self.first_index
                self.echo(f"appending to {self.out} ({self.first_index} episodes)")
        self.display = None
        on_x_lost(self._x_lost)
        try:
            self._open()
            if self._use_ahead:
                self._ahead = ResetsAhead(s)
                self._ahead.ask(self._upcoming_seed())
            if not self.show_start or self._start_screen():
                self.phase = "play"
                self._t_ready, self._cpu_ready = time.perf_counter(), time.thread_time()
                self._next_t = self._t_ready
                while not self.done:
                    self._play_episode()
        finally:
            if self.display is not None:
                self.env.on_frame = None
                self.display.close()
            on_x_lost(None)
            if self._ahead is not None:
                self._ahead.close()
            if self.saver is not None:
                self._close_saver(self.saver)
        return self.result

    def _close_saver(self, saver: BackgroundWriter, say_wait: bool = True) -> None:
        def on_wait(n: int) -> None:
            self.echo(f"writing {n} episode(s) to {self.out} ...")

        try:
            saver.close(on_wait=on_wait if say_wait else None)
        finally:  # nothing saved (quit at once, or the first write failed): no new file
            if not saver.appending and saver.written == 0:
                self.out.unlink(missing_ok=True)

    def _x_lost(self, display: str) -> None:
        """The connection to the X server is lost (the process exits after this): the episode
        being played saved as player_quit, every episode still queued written, one line."""
        line = f"lost the connection to the X display {display}"
        builder, saver, self.saver = self._builder, self.saver, None
        if saver is None:
            if builder is not None:
                line += f"; stopped in {self._episode_name()} at step {len(builder)}"
            self.echo(line)
            return
        episode = None
        if builder is not None and len(builder):
            episode = builder.finish(END_BY_COMMAND["quit"], **self._finish_args(self._start_speed))
            self._lost_episode = (id(episode), None)
            saver.submit(episode)
        try:
            self._close_saver(saver, say_wait=False)
        except Exception as e:
            self.echo(f"{line}; could not save the episode being played ({e})")
            return
        if episode is None:
            self.echo(f"{line}; no episode was being played")
        else:
            index = self._lost_episode[1]
            self.echo(f"{line}; saved episode {index} ({episode.length} steps) to {self.out}")

    def _open(self) -> None:
        """Make the environment and the window (pygame.error when there is no display)."""
        s = self.settings
        # Gym environments only draw when they render rgb.
        self.env = make_env(s, keep_rgb=self.keep_rgb or s.kind == "gym")
        self.fps = (
            FRAMES_PER_SECOND
            if s.kind == "atari"
            else float(self.env.metadata.get("render_fps", 30) or 30)
        )
        _, info = self.env.reset(seed=self.seed)  # the first frame, to size the window
        self._start_lives = self._lives_in(info)
        first = info["rgb"] if "rgb" in info else self.env.render()
        self.display = Display(f"{self.TITLE}: {s.display_name}", first.shape[:2], self.zoom)
        if self.display.warning:
            self.echo(self.display.warning)
        self.steps_per_frame = s.frame_skip if s.kind == "atari" else 1
        self.hud = Hud(s.display_name, speed=self.speed, recording=self.out is not None)
        self._t_ready, self._cpu_ready = time.perf_counter(), time.thread_time()
        self._next_t = self._t_ready
        self.env.on_frame = self._on_frame
        if self.policy_factory is not None:
            self.policy = self.policy_factory(self.env)

    # --- frames ----------------------------------------------------------------------------
    def _on_frame(self, rgb: np.ndarray) -> None:
        self._frames += 1
        thinned = self._frames % self.display.draw_every != 0
        if self.realtime:
            frame_s = 1.0 / (self.fps * self.speed)
            now = time.perf_counter()
            if self._next_t is None:  # the clock starts again (after a reset's stall)
                self._next_t = now
            self._next_t += frame_s
            lag = now - self._next_t
            if lag > LAG_LIMIT * frame_s:
                self._next_t += lag - LAG_LIMIT * frame_s  # a stall: that time is lost
            if lag > 0 and not thinned and self._undrawn < MAX_UNDRAWN:
                self._undrawn += 1  # behind the clock: emulated and recorded, not drawn
                self._episode_undrawn += 1
                self.stats.undrawn += 1
                self._frame_done(shown=None)
                return
        if thinned and self._undrawn < MAX_UNDRAWN:
            self._undrawn += 1
            self.stats.thinned += 1
            self._frame_done(shown=None)
            return
        self._undrawn = 0
        self.display.draw(rgb, self.hud)
        now = time.perf_counter()
        self._frame_done(shown=now)
        if self.realtime and self._next_t > now:
            time.sleep(self._next_t - now)
        self._t_ready, self._cpu_ready = time.perf_counter(), time.thread_time()

    def _frame_done(self, shown: float | None) -> None:
        now, cpu = time.perf_counter(), time.thread_time()
        self.stats.work.append(now - self._t_ready)
        self.stats.cpu.append(cpu - self._cpu_ready)
        if shown is not None:
            self.stats.shown.append(shown)
        self._t_ready, self._cpu_ready = now, cpu

    def _say(self, text: str) -> None:
        self._message = (text, time.monotonic() + MESSAGE_SECONDS)

    def rate(self, speed: float | None = None) -> float:
        """Agent steps per second at `speed` (default: the current speed)."""
        return self.fps * (self.speed if speed is None else speed) / self.steps_per_frame

    def _update_hud(self, builder: EpisodeBuilder | None) -> None:
        self.hud.episode = self.first_index + self.episode
        self.hud.step = self.step
        self.hud.score = builder.score if builder is not None else 0.0
        self.hud.lives = self._lives
        self.hud.action = self._action
        self.hud.speed = self.speed
        self.hud.rate = self.rate()
        self.hud.recording = self.out is not None and self.phase == "play"
        text, until = self._message
        text = text if time.monotonic() < until else ""
        slow = self.pace.slow if self.realtime and self.phase == "play" else None
        if slow is not None:
            warning = slow_text(slow, self.rate(), self.display.zoom)
            text = f"{warning} | {text}" if text else warning
        self.hud.message = text

    # --- events ----------------------------------------------------------------------------
    def _events(self) -> list[str]:
        """Read pending events: track game keys, return control commands in order."""
        if self.event_hook is not None:
            self.event_hook(self)
        commands = []
        if self.display is not None and self.display.lost:
            if not self._lost_said:
                self._lost_said = True
                what = "saving the episode being played and quitting" if self.out else "stopping"
                self.echo(f"the game window is gone ({self.display.lost}): {what}")
            commands.append("quit")
        for event in pygame.event.get():
            if event.type == pygame.QUIT:
                commands.append("quit")
            elif event.type in (pygame.KEYDOWN, pygame.KEYUP):
                name = pygame.key.name(event.key)
                if event.type == pygame.KEYDOWN:
                    if name in GAME_KEYS:
                        self._held.add(name)
                        self._tapped.add(name)
                    elif name in CONTROL_KEYS:
                        commands.append(CONTROL_KEYS[name])
                else:
                    self._held.discard(name)
            elif event.type in (pygame.WINDOWFOCUSLOST, pygame.WINDOWMINIMIZED):
                self._held.clear()  # keys released outside the window never send KEYUP
                commands.append("unfocused")
        return commands

    def _change_speed(self, command: str) -> None:
        faster = command == "faster"
        options = [x for x in SPEEDS if (x > self.speed if faster else x < self.speed)]
        if options:
            self.speed = min(options) if faster else max(options)
            self._speed_log.append([self.step, self.speed])
            self.pace.restart_window(time.perf_counter())

    def _start_screen(self) -> bool:
        """Show the key map until Enter or space (True) or Esc / close (False)."""
        lines = ["Keys:", *(f"  {x}" for x in self.key_map.legend)] if self.key_map else []
        lines += ["Controls:", *(f"  {x}" for x in CONTROLS_LEGEND)]
        where = f"episode {self.first_index} on" if self.first_index else "a new file"
        lines += ["", *([f"{self.display.warning}.", ""] if self.display.warning else [])]
        lines += [
            f"Recording to {self.out} ({where}).",
            "Press Enter or space to start, Esc to quit.",
        ]
        while True:
            speed = f"Speed {self.speed:.3g}x, {self.rate():.3g} steps/s (- / = to change)."
            self.display.text_screen(
                f"dqfd record: {self.settings.display_name}", [*lines[:-1], speed, lines[-1]]
            )
            commands = self._events()
            if "quit" in commands:
                return False
            if "save" in commands or "space" in self._tapped:
                self._held = self._pressed()
                self._tapped.clear()
                self.phase = "play"
                return True
            if "faster" in commands or "slower" in commands:
                for c in commands:
                    self._change_speed(c)
            time.sleep(1 / 30)

    def _pause(self, builder: EpisodeBuilder, why: str) -> str | None:
        """Hold the game until P (never focus alone) resumes it; returns a control command
        given while paused. `why` is "player" (P) or "focus" (the window lost focus)."""
        self.phase = "paused"
        title = "PAUSED: the window lost focus" if why == "focus" else "PAUSED"
        lines = list(self.PAUSE_LINES)
        t0 = time.monotonic()
        try:
            while True:
                self._update_hud(builder)
                self.display.overlay(title, lines, self.hud)
                for c in self._events():
                    if c == "pause":
                        return None
                    if c in ("discard", "save", "quit"):
                        return c
                if self.realtime:
                    time.sleep(1 / 30)
        finally:
            seconds = time.monotonic() - t0
            self._pauses.append([self.step, round(seconds, 3), why])
            self.pace.paused_s += seconds
            self._resume()

    def _pressed(self) -> set[str]:
        """The game keys held down now, by the keyboard's state (keys pressed before a pause
        or an episode's start send no new key-down event)."""
        if self.key_map is None:
            return set()
        state = pygame.key.get_pressed()
        return {name for name in GAME_KEYS if state[pygame.key.key_code(name)]}

    def _resume(self) -> None:
        """Back to play after a pause or a wait: the keys held now, no race to catch up."""
        self.phase = "play"
        self._held = self._pressed()
        self._tapped.clear()
        self._next_t = self._t_ready = time.perf_counter()
        self._cpu_ready = time.thread_time()
        self.pace.restart_window(self._t_ready)

    def _wait_for_start_key(self) -> bool:
        """Hold the episode's first frame until a start key (True) or Esc / close (False).

        The start key stays pressed, so it gives the episode's first action."""
        self.phase = "wait"
        keys = self.key_map.start_keys
        what = "left or right" if keys == LEFT_KEYS | RIGHT_KEYS else "a game key"
        lines = ["Esc: quit", "- / =: slower / faster"]
        self._tapped.clear()
        while True:
            self._update_hud(None)
            self.display.overlay(f"Press {what} to start", lines, self.hud)
            commands = self._events()
            if "quit" in commands:
                return False
            for c in commands:
                if c in ("faster", "slower"):
                    self._change_speed(c)
            if self._tapped & keys:
                held, tapped = set(self._held), set(self._tapped)
                self._resume()
                self._held, self._tapped = held, tapped
                return True
            self._tapped.clear()
            if self.realtime:
                time.sleep(1 / 30)

    # --- episodes --------------------------------------------------------------------------
    def _next_seed(self) -> int:
        """The reset seed of the episode starting (number `self.attempt`)."""
        seed = self.seed
        self.seed += 1
        return seed

    def _upcoming_seed(self) -> int:
        """The reset seed of the next episode to start."""
        return self.seed

    def _reset(self, seed: int) -> tuple[Any, dict[str, Any]]:
        """`env.reset(seed=seed)`, from a ROM reload done ahead when there is one; then the
        next episode's reload is asked for."""
        if self._ahead is None:
            return self.env.reset(seed=seed)
        out = self._ahead.reset(self.env, seed)
        self._ahead.ask(self._upcoming_seed())
        return out

    def _play_episode(self) -> None:
        try:
            self._play()
        finally:
            self._builder = None  # saved, discarded, or not started

    def _play(self) -> None:
        self.attempt += 1
        self.step = 0
        self._speed_log, self._pauses, self._action = [], [], ""
        seed = self._next_seed()
        name = self._episode_name()
        self._lives = self._start_lives  # the new episode's, not what the last one had left
        self._update_hud(None)
        # A seeded reset reloads the ROM (0.1-0.25 s of CPU) unless that was done ahead: say so
        # rather than freeze.
        self.display.overlay(name.capitalize(), ["starting ..."], self.hud)
        self.stats.starts.append(len(self.stats.work))  # that frame's work includes the reset
        self._next_t = None  # the reset's stall (before its no-op frames) is not raced after
        obs, info = self._reset(seed)
        self._next_t = time.perf_counter()
        self._held = self._pressed()  # a key held through the reset counts from step 0
        self._lives = self._lives_in(info)
        if self.key_map is not None and self.key_map.start_keys and self.policy is None:
            if not self._wait_for_start_key():
                self.done = True
                return
            self._speed_log = []  # a speed chosen while waiting is the episode's own speed
        self.echo(f"{name}: playing (seed {seed})")
        builder = EpisodeBuilder(obs, seed, self.source, rgb=info["rgb"] if self.keep_rgb else None)
        self.pace.start(time.perf_counter())
        self._episode_undrawn = 0
        start_speed = self._start_speed = self.speed
        self._builder = builder
        action = 0
        while True:
            self._update_hud(builder)
            end = self._controls(builder)
            if end == "discard":
                self.result.discarded += 1
                self._say(f"discarded {len(builder)} steps")
                self.echo(f"discarded an episode of {len(builder)} steps")
                return
            if end in ("save", "quit"):
                if len(builder):
                    args = self._finish_args(start_speed)
                    self._save(builder.finish(END_BY_COMMAND[end], **args))
                if end == "quit":
                    self.done = True
                return
            if self.policy is not None:
                action = int(self.policy(obs, info))
            else:
                stick = joystick(self._held | self._tapped)
                action = self.key_map.action(stick, action)
            self._tapped.clear()
            self._acted(action)
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.pace.step(time.perf_counter(), self.rate())
            builder.add(
                action, reward, obs, terminated, truncated, info.get("lives", 0), info.get("rgb")
            )
            self.step = len(builder)
            if self._lives is not None:
                self._lives = int(info.get("lives", 0))
            if terminated or truncated:
                reason = end_reason_of(terminated, truncated, self.settings.game)
                self._save(builder.finish(reason, **self._finish_args(start_speed)))
                return

    @staticmethod
    def _lives_in(info: dict[str, Any]) -> int | None:
        """The lives a reset's `info` gives; None for games without lives."""
        lives = int(info.get("lives", 0))
        return lives if lives > 0 else None

    def _episode_name(self) -> str:
        """The episode being played, as the log and the starting screen name it."""
        return f"episode {self.first_index + self.episode}"

    def _acted(self, action: int) -> None:
        """The action chosen for the step about to be played: on the HUD during its frames."""
        self._action = self.hud.action = action_label(self.settings, action)

    def _controls(self, builder: EpisodeBuilder) -> str | None:
        """Act on the controls pressed since the last step (pause, speed); returns the one
        that ends the episode ("discard", "save" or "quit"), if any."""
        commands = self._events()
        if self.policy is not None:  # someone watching a policy may look elsewhere
            commands = [c for c in commands if c != "unfocused"]
        if "pause" in commands or "unfocused" in commands:
            why = "focus" if "unfocused" in commands else "player"
            commands = [c for c in commands if c not in ("pause", "unfocused")]
            got = self._pause(builder, why)
            commands += [got] if got else []
        for c in commands:
            if c in ("faster", "slower"):
                self._change_speed(c)
        return next((c for c in commands if c in ("discard", "save", "quit")), None)

    def _finish_args(self, start_speed: float) -> dict[str, Any]:
        now = time.perf_counter()
        args: dict[str, Any] = {
            "speed": start_speed,
            "steps_per_second": self.rate(start_speed),  # the target
            "achieved_steps_per_second": round(self.pace.achieved(now), 2),
            "frames_not_drawn": self._episode_undrawn,
        }
        share = self.pace.share(now)
        if self.realtime and share < SLOW_SHARE:
            target = args["achieved_steps_per_second"] / share
            self._slow_note = (
                f"; display too slow: played {args['achieved_steps_per_second']:.3g} of "
                f"{target:.3g} steps/s ({share:.0%} of real time)"
            )
        else:
            self._slow_note = ""
        if self._speed_log:
            args["speed_changes"] = list(self._speed_log)  # [step, new speed] pairs
        if self._pauses:
            args["pauses"] = list(self._pauses)  # [step, seconds, "player" or "focus"]
        return args

    def _save(self, episode: Episode) -> None:
        self.stats.ends.append(time.perf_counter())
        if self._slow_note:
            self._notes[id(episode)], self._slow_note = self._slow_note, ""
        if self.saver is None:  # nothing written: the episode is done with now
            self._written(self.first_index + self.episode, episode)
        else:
            self.saver.submit(episode)
        self.result.saved.append((episode.length, episode.end_reason))
        self.result.scores.append(episode.score)
        self.episode += 1
        if self.max_episodes is not None and self.episode >= self.max_episodes:
            self.done = True

    def _written(self, index: int, episode: Episode) -> None:
        if self._lost_episode is not None and self._lost_episode[0] == id(episode):
            self._lost_episode = (id(episode), index)  # the X-lost line tells of it
            return
        text = (
            f"saved episode {index}: {episode.length} steps, score {episode.score:g}, "
            f"{episode.end_reason}"
        )
        self._say(text)
        self.echo(f"{text}{self._notes.pop(id(episode), '')} -> {self.out}")
