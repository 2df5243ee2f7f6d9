"""Benchmark the recorder: per-frame work of the game loop, and bytes on disk per agent step.

    .venv/bin/python -m benchmarks.bench_recorder [--steps 2000] [--zoom 4] [--seconds 6]

Runs the real keyboard recorder (recorder.play.KeyboardRecorder) without its frame-rate cap,
pressing random keys every step, and times every emulator frame from the end of the previous
frame's pacing sleep to the end of its drawing: emulator, preprocessing, buffering, event
handling and drawing. The baseline, measured in the same run, is the bare emulator frame
(`ale.act` plus reading the RGB screen). Bars: 16.7 ms (one 60 Hz frame) and 8 ms (half).
Under SDL's dummy video driver (no screen) drawing costs nothing on screen; a real window adds
the copy to it. So the real-time section plays at speed 1 (the frame clock on) for a few
seconds at zoom 1-4 twice: with the dummy driver, and with SDL's x11 driver on a real X server
(Xvfb 1920x1080, started here when `Xvfb` is installed, else the DISPLAY there is), and reports
the agent steps per second actually played (15 is real time) and the frames drawn. Where there
is no X server it says so and reports the dummy driver only. Last, on the same X server, the
time from an episode's save to the next episode's first frame drawn, over STARTS starts, with
the ROM reloads done ahead (as `dqfd record` does) and in place (`--starts-only N`: that line
alone, this process's driver).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
import pygame  # noqa: E402

from benchmarks.machine import describe  # noqa: E402
from datasets.env import make_env, settings_for  # noqa: E402
from datasets.episode import rollout  # noqa: E402
from datasets.format import READABLE_VERSIONS, VERSION_ADDS, Episode  # noqa: E402
from datasets.frames import pool_and_resize  # noqa: E402
from datasets.writer import DemoWriter  # noqa: E402
from recorder.display import Display, Hud  # noqa: E402
from recorder.headless import random_policy  # noqa: E402
from recorder.play import KeyboardRecorder  # noqa: E402
from recorder.scripted import make_scripted  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
FRAME_60HZ_MS = 1000 / 60
BAR_MS = 8.0
GAME_KEYS = [pygame.K_LEFT, pygame.K_RIGHT, pygame.K_UP, pygame.K_DOWN, pygame.K_SPACE]
# Real-time play: no FIRE, so Breakout never serves and the episode never ends (no resets).
MOVE_KEYS = GAME_KEYS[:4]
REAL_TIME_ZOOMS = (1, 2, 3, 4)
X_SCREEN = (1920, 1080)  # zoom 4 (640 x 888) fits
SLOW_DISPLAY_MS = 25.0  # a display slower than one 60 Hz frame per send (as over ssh -X)
STARTS = 12  # episode starts timed


def machine() -> str:
    return describe(f"SDL video driver {os.environ.get('SDL_VIDEODRIVER')}")


def ms(x: np.ndarray) -> tuple[float, float, float]:
    x = np.asarray(x) * 1000
    return float(np.median(x)), float(np.percentile(x, 99)), float(x.max())


class Timer:
    """Wall-clock and this thread's CPU time of repeated calls, in seconds."""

    def __init__(self, n: int):
        self.wall, self.cpu, self.i = np.empty(n), np.empty(n), 0

    def __enter__(self) -> Timer:
        self.t, self.c = time.perf_counter(), time.thread_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall[self.i] = time.perf_counter() - self.t
        self.cpu[self.i] = time.thread_time() - self.c
        self.i += 1


def bare_emulator(game: str, frames: int) -> Timer:
    """Per-frame time of the emulator alone: `ale.act` and the RGB screen read."""
    env = make_env(settings_for(game))
    env.reset(seed=0)
    ale, rng = env.ale, np.random.default_rng(0)
    actions = env._action_set
    timer = Timer(frames)
    a = actions[0]
    for i in range(frames):
        if i % 4 == 0:  # a new action each agent step
            a = actions[int(rng.integers(len(actions)))]
        with timer:
            ale.act(a)
            ale.getScreenRGB()
        if ale.game_over():
            ale.reset_game()
    return timer


def components(game: str, frames: int, zoom: int) -> dict[str, Timer]:
    """Each part of a frame's work on its own (per emulator frame: step costs / 4)."""
    env = make_env(settings_for(game))
    env.reset(seed=0)
    rgb = env.ale.getScreenRGB()
    grey = env.ale.getScreenGrayscale()
    display = Display("bench", rgb.shape[:2], zoom)
    hud = Hud("Bench")
    draw, pre = Timer(frames), Timer(frames // 4)
    for i in range(frames):
        hud.step = i // 4  # the HUD text changes every step, as in play
        with draw:
            display.draw(rgb, hud)
    for _ in range(frames // 4):
        with pre:
            pool_and_resize(grey, grey, 84, True)
    pre.wall /= 4  # once per agent step of 4 frames
    pre.cpu /= 4
    display.close()
    return {f"drawing (zoom {zoom})": draw, "preprocessing (per frame)": pre}


def loop(game: str, steps: int, zoom: int, keep_rgb: bool) -> tuple[KeyboardRecorder, float]:
    """The real recorder loop for `steps` agent steps with random key presses."""
    rng = np.random.default_rng(0)
    held: set[int] = set()

    def hook(rec: KeyboardRecorder) -> None:
        if rec.phase != "play":
            return
        if sum(n for n, _ in rec.result.saved) + rec.step >= steps:  # over all episodes
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_ESCAPE, mod=0))
            return
        key = GAME_KEYS[int(rng.integers(len(GAME_KEYS)))]
        kind = pygame.KEYUP if key in held else pygame.KEYDOWN
        (held.discard if key in held else held.add)(key)
        pygame.event.post(pygame.event.Event(kind, key=key, mod=0))

    with tempfile.TemporaryDirectory() as d:
        rec = KeyboardRecorder(
            settings_for(game), Path(d) / "bench.h5", zoom=zoom, keep_rgb=keep_rgb,
            realtime=False, start_screen=False, event_hook=hook, echo=lambda s: None,
        )  # fmt: skip
        t = time.perf_counter()
        rec.run()
        return rec, time.perf_counter() - t


def realtime_play(game: str, zoom: int, seconds: float) -> tuple[float, float, float]:
    """(agent steps/s, frames drawn/s, CPU share of one core) of the recorder at speed 1
    with its frame clock on, over `seconds` of play from the first step, random arrow keys
    held and released."""
    rng = np.random.default_rng(0)
    held: set[int] = set()
    marks: dict[str, float] = {}
    steps = 0

    def hook(rec: KeyboardRecorder) -> None:
        nonlocal steps
        if rec.phase != "play":
            return
        now = time.perf_counter()
        if "t0" not in marks:
            marks["t0"], marks["c0"] = now, time.process_time()
        if "t1" in marks:
            return
        if now - marks["t0"] >= seconds:
            marks["t1"], marks["c1"] = now, time.process_time()
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_ESCAPE, mod=0))
            return
        steps += 1
        if rng.random() < 0.25:
            key = MOVE_KEYS[int(rng.integers(len(MOVE_KEYS)))]
            kind = pygame.KEYUP if key in held else pygame.KEYDOWN
            (held.discard if key in held else held.add)(key)
            pygame.event.post(pygame.event.Event(kind, key=key, mod=0))

    with tempfile.TemporaryDirectory() as d:
        rec = KeyboardRecorder(
            settings_for(game), Path(d) / "rt.h5", zoom=zoom, speed=1.0, realtime=True,
            start_screen=False, event_hook=hook, echo=lambda s: None,
        )  # fmt: skip
        rec.run()
    span = marks["t1"] - marks["t0"]
    shown = np.asarray(rec.stats.shown)
    drawn = int(((shown >= marks["t0"]) & (shown <= marks["t1"])).sum())
    return steps / span, drawn / span, (marks["c1"] - marks["c0"]) / span


def slow_display(delay_ms: float) -> None:
    """Make every send to the screen (flip, update) take `delay_ms` longer: a slow display."""
    for name in ("flip", "update"):
        fn = getattr(pygame.display, name)

        def slowed(*a: object, _fn=fn) -> object:
            time.sleep(delay_ms / 1000)
            return _fn(*a)

        setattr(pygame.display, name, slowed)


def present_ms(path: str, zoom: int, frames: int = 240) -> float:
    """Median ms to scale one ALE-sized frame of noise and send it to the screen, by `path`:
    "flip" (the whole window, as the recorder did), "update" (the game's rectangle, as it
    does) or "scaled" (SDL's renderer scales a 160 x 210 window: pygame.SCALED)."""
    pygame.display.init()
    w, h, hud = 160, 210, 48
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(8)]
    if path == "scaled":
        screen = pygame.display.set_mode((w, h + hud // zoom), pygame.SCALED)
    else:
        screen = pygame.display.set_mode((w * zoom, h * zoom + hud))
    game = pygame.Rect(0, hud, w * zoom, h * zoom)
    scaled, timer = None, Timer(frames)
    for i in range(frames):
        pygame.event.pump()
        with timer:
            frame = pygame.image.frombuffer(noise[i % 8], (w, h), "RGB")
            if path == "scaled":
                screen.blit(frame, (0, hud // zoom))
                pygame.display.flip()
                continue
            scaled = scaled or pygame.Surface(game.size, 0, frame)
            pygame.transform.scale(frame, game.size, scaled)
            screen.blit(scaled, game.topleft)
            pygame.display.flip() if path == "flip" else pygame.display.update([game])
    pygame.display.quit()
    return ms(timer.wall[20:])[0]


def present_rows() -> list[str]:
    """Markdown rows of `present_ms` at each zoom, this process's video driver."""
    name = os.environ.get("SDL_VIDEODRIVER", "")
    what = {"flip": "whole window (flip)", "update": "game rectangle (update)",
            "scaled": "SDL renderer (SCALED)"}  # fmt: skip
    return [
        f"| {name}: scale + send one frame, ms median, {label} | "
        + " | ".join(f"{present_ms(path, z):.2f}" for z in REAL_TIME_ZOOMS)
        + " |"
        for path, label in what.items()
    ]


def realtime_rows(game: str, seconds: float, delay_ms: float = 0.0) -> list[str]:
    """Markdown rows: steps/s, frames drawn/s and CPU at each zoom, this process's video
    driver, each send to the screen `delay_ms` slower."""
    name = os.environ.get("SDL_VIDEODRIVER", "")
    if delay_ms:
        slow_display(delay_ms)
        name += f", each send to the screen +{delay_ms:g} ms"
    got = [realtime_play(game, z, seconds) for z in REAL_TIME_ZOOMS]
    return [
        f"| {name}: agent steps/s played (real time 15) | "
        + " | ".join(f"{r:.1f}" for r, _, _ in got)
        + " |",
        f"| {name}: frames drawn/s (emulated 60) | "
        + " | ".join(f"{f:.0f}" for _, f, _ in got)
        + " |",
        f"| {name}: CPU, % of one core | " + " | ".join(f"{c:.0%}" for _, _, c in got) + " |",
    ]


def x11_child(runs: list[list[str]], screen: tuple[int, int] = X_SCREEN) -> tuple[list[str], str]:
    """(lines, where): this benchmark run as a child with each of `runs`' arguments under SDL's
    x11 driver, on a fresh Xvfb of `screen` when one is installed, else on $DISPLAY; the lines
    of its output that start with "|" or "Episode", and where they ran. No lines (and why)
    without an X server or when a run fails."""
    from tests.xserver import XServer  # the tests' Xvfb helper

    server = None
    with tempfile.TemporaryDirectory() as d:
        try:
            if shutil.which("Xvfb"):
                server = XServer(Path(d) / "fb", screen)
                # The X server at this run's priority, as a desktop's runs beside its apps
                # (XServer undoes an inherited nice for the tests).
                os.setpriority(os.PRIO_PROCESS, server.proc.pid, os.getpriority(os.PRIO_PROCESS, 0))
                env, where = server.env, f"Xvfb {screen[0]}x{screen[1]}"
            elif os.environ.get("DISPLAY"):
                env, where = dict(os.environ), f"DISPLAY={os.environ['DISPLAY']}"
            else:
                return [], "no X server (Xvfb is not installed and DISPLAY is not set)"
            env = {**env, "SDL_VIDEODRIVER": "x11"}
            lines = []
            for args in runs:
                cmd = [sys.executable, "-m", "benchmarks.bench_recorder", *args]
                out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                                     timeout=600)  # fmt: skip
                if out.returncode != 0:
                    return [], f"the x11 run failed on {where}: {out.stderr.strip()[-300:]}"
                lines += [x for x in out.stdout.splitlines() if x.startswith(("|", "Episode"))]
            return lines, where
        finally:
            if server is not None:
                server.stop()


def x11_rows(game: str, seconds: float) -> tuple[list[str], str]:
    """(rows, where): `realtime_rows` under SDL's x11 driver (`x11_child`), undisturbed and
    with each send to the screen SLOW_DISPLAY_MS slower."""
    return x11_child([
        ["--realtime-only", "--game", game, "--seconds", str(seconds),
         "--draw-delay-ms", str(delay)]
        for delay in (0, SLOW_DISPLAY_MS)
    ])  # fmt: skip


def episode_start_ms(
    game: str, starts: int, ahead: bool, steps: int = 8, reading_s: float = 3.0
) -> np.ndarray:
    """Milliseconds from the save of one episode to the first frame drawn of the next, over
    `starts` episode starts: the real recorder at speed 1 with its frame clock on, its start
    screen read for `reading_s`, then each episode saved with Enter after `steps` steps; the
    ROM reloads done ahead in a child process (`ahead`, as `dqfd record` does) or in place."""
    ended: set[int] = set()
    shown: list[float] = []

    def enter() -> None:
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RETURN, mod=0))

    def hook(rec: KeyboardRecorder) -> None:
        if rec.phase == "start":
            shown.append(time.monotonic())
            if shown[-1] - shown[0] >= reading_s:
                enter()
        elif rec.phase == "play" and rec.step >= steps and rec.attempt not in ended:
            ended.add(rec.attempt)
            enter()

    with tempfile.TemporaryDirectory() as d:
        rec = KeyboardRecorder(
            settings_for(game), Path(d) / "starts.h5", episodes=starts + 1, speed=1.0,
            realtime=True, event_hook=hook, echo=lambda s: None, resets_ahead=ahead,
        )  # fmt: skip
        rec.run()
    shown = np.asarray(rec.stats.shown)
    return np.asarray(
        [(shown[shown > end][0] - end) * 1000 for end in rec.stats.ends[:-1]], dtype=float
    )


def starts_line(game: str, starts: int) -> str:
    """The line of `episode_start_ms` under this process's SDL driver, the reloads done ahead
    against in place (the baseline, the recorder before they were), and the machine."""
    t, before = episode_start_ms(game, starts, True), episode_start_ms(game, starts, False)
    return (
        f"Episode start ({os.environ.get('SDL_VIDEODRIVER')}; the save to the next episode's "
        f"first frame drawn, {game}, speed 1, seeded resets): {len(t)} starts, median "
        f"{np.median(t):.0f} ms, max {t.max():.0f} ms with the ROM reloads done ahead (bar 300 "
        f"ms: {'PASS' if t.max() < 300 else 'FAIL'}); in place: median {np.median(before):.0f} "
        f"ms, max {before.max():.0f} ms; {machine()}"
    )


def print_realtime(game: str, seconds: float) -> None:
    """The real-time table: the dummy driver here, x11 on a real X server beside it, and a
    closing line of the steps per second played."""
    dummy = realtime_rows(game, seconds)
    x11, where = x11_rows(game, seconds)
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    print(f"Real-time play at speed 1 (the frame clock on), {seconds:g} s per zoom, {game}, "
          f"random arrow keys, nice {nice}, load average {os.getloadavg()[0]:.1f}; x11: "
          f"{where}:")  # fmt: skip
    print("| real-time play | " + " | ".join(f"zoom {z}" for z in REAL_TIME_ZOOMS) + " |")
    print("|---|" + "---:|" * len(REAL_TIME_ZOOMS))
    for row in dummy + x11:
        print(row)
    played = [r for r in dummy + x11 if "steps/s played" in r]
    figures = "; ".join(
        r.split(":")[0].strip("| ") + " " + ", ".join(c.strip() for c in r.split("|")[2:-1])
        for r in played
    )
    print(f"Steps/s played at zoom {REAL_TIME_ZOOMS[0]}-{REAL_TIME_ZOOMS[-1]} (real time 15): "
          f"{figures}.")  # fmt: skip
    if not x11:
        print(f"x11 driver: not measured: {where}; the dummy driver draws nothing on a screen.")


def gap_during_write(game: str, zoom: int, rows: int = 600) -> tuple[float, int, float]:
    """(write seconds, frames drawn meanwhile, longest frame gap in s) for an episode of
    `rows` full screens of noise (slow to compress) handed to the writer thread mid-play."""
    rng = np.random.default_rng(0)
    big = Episode(
        observations=rng.integers(0, 256, (rows + 1, 84, 84), dtype=np.uint8),
        actions=np.zeros(rows, np.int32),
        rewards=np.zeros(rows, np.float32),
        terminations=np.zeros(rows, bool),
        truncations=np.r_[np.zeros(rows - 1, bool), True],
        lives=np.zeros(rows, np.int32),
        seed=0,
        source="policy:random",
        end_reason="player",
        rgb=rng.integers(0, 256, (rows + 1, 210, 160, 3), dtype=np.uint8),
    )
    span: list[float] = []

    def hook(rec: KeyboardRecorder) -> None:
        if rec.step == 10 and not span:
            write = rec.saver.writer.write

            def timed(ep: Episode) -> int:
                span.append(time.perf_counter())
                index = write(ep)
                span.append(time.perf_counter())
                return index

            rec.saver.writer.write = timed
            rec.saver.submit(big)
        if len(span) == 2 or rec.step >= 20_000:
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_ESCAPE, mod=0))

    with tempfile.TemporaryDirectory() as d:
        rec = KeyboardRecorder(
            settings_for(game), Path(d) / "gap.h5", zoom=zoom, realtime=False,
            start_screen=False, event_hook=hook, echo=lambda s: None,
        )  # fmt: skip
        rec.run()
    shown = np.asarray(rec.stats.shown)
    inside = np.nonzero((shown >= span[0]) & (shown <= span[1]))[0]
    lo, hi = max(inside[0] - 1, 0), min(inside[-1] + 2, len(shown))
    return span[1] - span[0], len(inside), float(np.diff(shown[lo:hi]).max())


def episode_starts(rec: KeyboardRecorder) -> np.ndarray:
    """Indices of the first frame drawn in each episode (its work includes the reset)."""
    return np.asarray([i for i in rec.stats.starts if i < len(rec.stats.work)], dtype=np.int64)


def bytes_per_step(game: str, policy: str, steps: int, keep_rgb: bool) -> float:
    settings = settings_for(game)
    env = make_env(settings, keep_rgb=keep_rgb)
    fn = make_scripted("breakout", env) if policy == "scripted" else random_policy(18, 0)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "b.h5"
        ep = rollout(settings, fn, 0, "policy:x", keep_rgb=keep_rgb, max_steps=steps, env=env)
        DemoWriter(path, settings).write(ep)
        return path.stat().st_size / ep.length


def write_cost(game: str, steps: int, keep_rgb: bool, rounds: int = 7) -> dict[int, tuple]:
    """Per format version: (median seconds to write one episode, bytes on disk per step), the
    same scripted episode appended to fresh one-episode files, the versions alternating."""
    settings = settings_for(game)
    env = make_env(settings, keep_rgb=keep_rgb)
    ep = rollout(settings, make_scripted("breakout", env), 0, "policy:x", keep_rgb=keep_rgb,
                 max_steps=steps, env=env)  # fmt: skip
    times: dict[int, list[float]] = {v: [] for v in READABLE_VERSIONS}
    size: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as d:
        for r in range(rounds):
            for version in READABLE_VERSIONS[::-1]:
                path = Path(d) / f"v{version}-{r}.h5"
                with DemoWriter(path, settings, version=version) as writer:
                    writer.write(ep)  # the first: a file as a recording session has one
                    t = time.perf_counter()
                    writer.write(ep)
                    times[version].append(time.perf_counter() - t)
                size[version] = path.stat().st_size / (2 * ep.length)
    return {v: (float(np.median(times[v])), size[v]) for v in READABLE_VERSIONS}


def print_write_cost() -> None:
    """The table of `write_cost` for grey frames and with rgb, and its headline ratios."""
    vs = READABLE_VERSIONS
    print("| writing one episode (scripted Breakout) | "
          + " | ".join(f"version {v} ms" for v in vs) + " | "
          + " | ".join(f"{v} / {v - 1}" for v in vs[1:]) + " | "
          + " | ".join(f"bytes/step, {v}" for v in vs) + " |")  # fmt: skip
    print("|---|" + "---:|" * (3 * len(vs) - 1))
    ratios: dict[int, list[float]] = {v: [] for v in vs[1:]}
    for keep_rgb, steps in ((False, 1000), (True, 500)):
        cost = write_cost("breakout", steps, keep_rgb)
        for v in vs[1:]:
            ratios[v].append(cost[v][0] / cost[v - 1][0])
        name = f"{steps} steps{', with rgb' if keep_rgb else ''}"
        print(f"| {name} | " + " | ".join(f"{cost[v][0] * 1000:.1f}" for v in vs) + " | "
              + " | ".join(f"{cost[v][0] / cost[v - 1][0]:.3f}x" for v in vs[1:]) + " | "
              + " | ".join(f"{cost[v][1]:,.0f}" for v in vs) + " |")  # fmt: skip
    for v in vs[1:]:
        print(f"{VERSION_ADDS[v][0].upper()}{VERSION_ADDS[v][1:]} (format version {v}) cost "
              f"{min(ratios[v]) - 1:+.1%} to {max(ratios[v]) - 1:+.1%} on writing an episode, "
              f"against version {v - 1} in the same run (the writer thread's time; the game "
              "loop does not wait for it).")  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000, help="agent steps of the timed loop")
    p.add_argument("--zoom", type=int, default=4)
    p.add_argument("--game", default="breakout")
    p.add_argument("--seconds", type=float, default=6.0, help="real-time play per zoom")
    p.add_argument(
        "--realtime-only",
        action="store_true",
        help="only the real-time rows, this process's SDL driver (the x11 child)",
    )
    p.add_argument(
        "--starts-only",
        type=int,
        metavar="N",
        help="only the episode-start line over N starts, this process's SDL driver",
    )
    p.add_argument(
        "--draw-delay-ms",
        type=float,
        default=0.0,
        help="with --realtime-only: each send to the screen this much slower",
    )
    args = p.parse_args()
    if args.starts_only:
        print(starts_line(args.game, args.starts_only))
        return
    if args.realtime_only:
        rows = realtime_rows(args.game, args.seconds, args.draw_delay_ms)
        for row in rows + ([] if args.draw_delay_ms else present_rows()):
            print(row)
        return
    frames = args.steps * 4

    print(f"Machine: {machine()}")
    print(
        f"Game: {args.game}, {args.steps} agent steps ({frames} emulator frames), zoom {args.zoom}"
    )
    base = bare_emulator(args.game, frames)
    parts = components(args.game, min(frames, 4000), args.zoom)
    rec, _ = loop(args.game, args.steps, args.zoom, keep_rgb=False)
    rec_rgb, _ = loop(args.game, args.steps // 2, args.zoom, keep_rgb=True)
    # The first frame of an episode also carries its reset (ALE reloads the ROM for a seed):
    # reported on its own line, left out of the per-frame rows.
    starts = episode_starts(rec)
    keep = np.setdiff1d(np.arange(len(rec.stats.work)), starts)
    work, cpu = np.asarray(rec.stats.work), np.asarray(rec.stats.cpu)
    rgb_keep = np.setdiff1d(np.arange(len(rec_rgb.stats.work)), episode_starts(rec_rgb))
    rows = [("bare emulator frame (baseline)", base.wall, base.cpu)]
    rows += [(name, t.wall, t.cpu) for name, t in parts.items()]
    rows += [
        ("recording loop, whole frame", work[keep], cpu[keep]),
        (
            "recording loop with --rgb",
            np.asarray(rec_rgb.stats.work)[rgb_keep],
            np.asarray(rec_rgb.stats.cpu)[rgb_keep],
        ),
    ]
    b_med = ms(base.wall)[0]
    print()
    print(
        "| per emulator frame | median ms | p99 ms | max ms | p99 ms CPU time | median / baseline |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for name, wall, cpu_t in rows:
        med, p99, mx = ms(wall)
        print(
            f"| {name} | {med:.3f} | {p99:.3f} | {mx:.2f} | {ms(cpu_t)[1]:.3f} | "
            f"{med / b_med:.1f}x |"
        )
    med, p99, _ = ms(work[keep])
    cpu99 = ms(cpu[keep])[1]
    print()
    verdict = "PASS" if p99 < BAR_MS else ("PASS on CPU time only" if cpu99 < BAR_MS else "FAIL")
    print(
        f"Loop p99 {p99:.2f} ms wall ({cpu99:.2f} ms CPU time) = {p99 / FRAME_60HZ_MS:.0%} of a "
        f"60 Hz frame ({FRAME_60HZ_MS:.1f} ms); bar p99 < {BAR_MS:.0f} ms: {verdict}. "
        f"Uncapped: {len(keep) / work[keep].sum():.0f} frames/s "
        f"({len(keep) / work[keep].sum() / 60:.1f}x real time)."
    )
    resets, resets_cpu = work[starts] * 1000, cpu[starts] * 1000
    print(
        f"Episode starts with the ROM reload in place (seeded reset; uncapped, no reloads done "
        f"ahead: see the episode-start line) stall the window: "
        f"{len(resets)} starts, median {np.median(resets):.0f} ms wall "
        f"({np.median(resets_cpu):.0f} ms CPU time), max {resets.max():.0f} ms."
    )
    secs, drawn, gap = gap_during_write(args.game, args.zoom)
    print(
        f"While the writer thread wrote a {secs:.2f} s episode (600 noise screens), the loop "
        f"drew {drawn} frames; longest gap between two frames {gap * 1000:.1f} ms "
        f"(bar 100 ms: {'PASS' if gap < 0.1 else 'FAIL'})."
    )

    print()
    print("| bytes on disk per agent step | grey 84x84 only | with rgb 210x160 | rgb / grey |")
    print("|---|---:|---:|---:|")
    for game, policy in (("breakout", "scripted"), ("breakout", "random"), ("hero", "random")):
        if policy == "scripted" and game != "breakout":
            continue
        n = 1000
        grey = bytes_per_step(game, policy, n, False)
        rgb = bytes_per_step(game, policy, n, True)
        name = f"{game}, {policy} play, <= {n} steps"
        print(f"| {name} | {grey:,.0f} | {rgb:,.0f} | {rgb / grey:.1f}x |")
    raw = 84 * 84
    print(f"(uncompressed: {raw:,} bytes grey, {raw + 210 * 160 * 3:,} with rgb, per step)")

    print()
    print_write_cost()

    print()
    print_realtime(args.game, args.seconds)

    print()
    lines, where = x11_child([["--starts-only", str(STARTS), "--game", args.game]])
    if lines:
        print(*lines, f"(x11: {where})", sep="\n")
    else:
        print(f"Episode start: not measured: {where}")


if __name__ == "__main__":
    main()
