"""`dqfd record` in a real window on a real X server (Xvfb), played with XTEST key events.

These start Xvfb and `xdotool` (Debian packages `xvfb` and `xdotool`; `.ci/run` installs them)
and are marked `xvfb`: `pytest -m "not xvfb"` leaves them out. Without the programs they are
skipped, except under CI, where that is a failure.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from xserver import REPO, SCREEN, Recorder, XServer, missing_tools

from datasets.env import ATARI_ACTIONS
from datasets.reader import DemoFile
from datasets.validate import validate
from recorder.display import HUD_HEIGHT, MIN_WIDTH

pytestmark = pytest.mark.xvfb
STEPS_PER_SECOND = 15  # Atari at speed 1: 60 frames/s, 4 frames a step
TITLE = "dqfd record: Hero"


def needs_x() -> None:
    """Skip without Xvfb and xdotool (fail under CI)."""
    missing = missing_tools()
    if missing:
        message = f"needs {' and '.join(missing)} (apt-get install xvfb xdotool)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)


@pytest.fixture(scope="module")
def x(tmp_path_factory):
    needs_x()
    server = XServer(tmp_path_factory.mktemp("xvfb"))
    yield server
    server.stop()


def start(x: XServer, out: Path, *args: str) -> tuple[Recorder, int]:
    """A recorder on Hero, its window found and focused, past the start screen."""
    rec = Recorder(x, "--game", "hero", "--out", str(out), *args)
    window = x.find_window(TITLE)
    x.xdotool("windowfocus", "--sync", str(window))
    x.xdotool("key", "Return")
    return rec, window


def hold(x: XServer, keys: list[str], seconds: float, then=None) -> float:
    """Hold `keys` down for about `seconds` (calling `then()` meanwhile); the measured hold."""
    x.xdotool("keydown", *keys)
    t0 = time.monotonic()
    if then is not None:
        time.sleep(seconds / 2)
        then()
    time.sleep(max(0.0, t0 + seconds - time.monotonic()))
    t1 = time.monotonic()
    x.xdotool("keyup", *keys)
    return t1 - t0


def window_shot(x: XServer, window: int) -> np.ndarray:
    left, top, w, h = x.geometry(window)
    return x.screenshot()[top : top + h, left : left + w]


def save_shot(image: np.ndarray, path: Path) -> None:
    """Write a PNG; DQFD_SCREENSHOTS=DIR keeps a copy there (how docs/ got its picture)."""
    import cv2

    cv2.imwrite(str(path), image[:, :, ::-1])
    if os.environ.get("DQFD_SCREENSHOTS"):
        shutil.copy(path, Path(os.environ["DQFD_SCREENSHOTS"]) / path.name)


def test_keys_save_discard_quit_and_focus_in_a_real_window(x, tmp_path):
    out = tmp_path / "hero.h5"
    rec, window = start(x, out, "--seed", "0")
    try:
        left, top, w, h = x.geometry(window)
        # The zoom that fits 1024x768 is 3 (zoom 4 would be 868 rows high), and it all shows.
        assert (w, h) == (160 * 3, 210 * 3 + HUD_HEIGHT)
        assert left >= 0 and top >= 0 and left + w <= SCREEN[0] and top + h <= SCREEN[1]
        rec.wait_for("episode 0: playing (seed 0)")
        assert rec.lines == ["episode 0: playing (seed 0)"]  # nothing said of a slow display
        holds = [
            (["Right"], 1.0, "RIGHT"),
            (["Left"], 0.6, "LEFT"),
            (["space"], 0.6, "FIRE"),
            (["Up", "Right", "space"], 0.8, "UPRIGHTFIRE"),
            (["w", "a"], 0.6, "UPLEFT"),
        ]
        measured = {}
        for keys, seconds, name in holds:
            measured[name] = hold(x, keys, seconds)
            time.sleep(0.3)
        x.xdotool("key", "Return")
        assert "player_save" in rec.wait_for("saved episode 0:")

        # Episode 1: discarded with Backspace, then played again (seed 2) and paused by
        # focus loss, which only P ends; Esc saves it as quit and stops the recorder.
        rec.wait_for("episode 1: playing (seed 1)")
        shot = []  # the HUD still shows the save message
        hold(x, ["Up", "Right", "space"], 0.6, lambda: shot.append(window_shot(x, window)))
        x.xdotool("key", "BackSpace")
        rec.wait_for("discarded an episode")
        rec.wait_for("episode 1: playing (seed 2)")
        t_start = time.monotonic()
        time.sleep(0.5)
        x.xdotool("windowfocus", "--sync", str(x.root()))
        t_lost = time.monotonic()
        time.sleep(0.8)
        paused = window_shot(x, window)
        x.xdotool("windowfocus", "--sync", str(window))
        time.sleep(0.5)  # focus is back, the game stays paused
        x.xdotool("key", "p")
        t_resumed = time.monotonic()
        time.sleep(0.5)
        t_end = time.monotonic()
        x.xdotool("key", "Escape")
        assert "player_quit" in rec.wait_for("saved episode 1:")
        assert rec.finish() == 0
    finally:
        rec.kill()
    assert rec.lines[-1] == f"2 episode(s) saved to {out}, 1 discarded"
    assert validate(out, frames=True).ok

    with DemoFile(out) as demos:
        ep0, ep1 = demos.load(0), demos.load(1)
    counts = Counter(ATARI_ACTIONS[a] for a in ep0.actions)
    for name, seconds in measured.items():
        expected = seconds * STEPS_PER_SECOND
        assert abs(counts[name] - expected) <= 2, (name, counts[name], expected, counts)
    assert ep0.end_reason == "player_save" and ep0.truncations[-1]
    assert (ep1.end_reason, ep1.seed) == ("player_quit", 2)
    played = (t_lost - t_start) + (t_end - t_resumed)
    assert abs(ep1.length - played * STEPS_PER_SECOND) <= 3, (ep1.length, played)
    ((step, seconds, why),) = ep1.meta["pauses"]
    assert why == "focus" and seconds >= 1.2 and abs(step - (t_lost - t_start) * 15) <= 3

    # What the player saw: the HUD above the game, recording; the pause screen darker.
    (image,) = shot
    save_shot(image, tmp_path / "recorder.png")
    assert image.shape == (h, w, 3)
    assert image[HUD_HEIGHT // 4, 14].tolist() == [230, 30, 30]  # the red recording dot
    assert (image[:HUD_HEIGHT // 2, 30:].max(axis=2) > 200).sum() > 300  # the status line
    assert (image[HUD_HEIGHT // 2 : HUD_HEIGHT].max(axis=2) > 200).sum() > 300  # the message
    assert paused[HUD_HEIGHT:].mean() < 0.6 * image[HUD_HEIGHT:].mean()


def test_resizing_keeps_the_aspect_ratio_and_closing_saves(x, tmp_path):
    out = tmp_path / "hero.h5"
    rec, window = start(x, out, "--seed", "5")
    try:
        rec.wait_for("episode 0: playing (seed 5)")
        time.sleep(0.3)
        before = window_shot(x, window)
        x.xdotool("windowsize", "--sync", str(window), "700", "400")
        time.sleep(0.3)
        after = window_shot(x, window)
        x.close_window(window)  # what a window manager's close button sends
        assert "player_quit" in rec.wait_for("saved episode 0:")
        assert rec.finish() == 0
    finally:
        rec.kill()
    assert after.shape == (400, 700, 3)

    def extent(image):  # width and height of what is not black under the HUD
        rows, cols = np.nonzero(image[HUD_HEIGHT:].max(axis=2) > 40)
        return cols.max() - cols.min(), rows.max() - rows.min(), (cols.min() + cols.max()) / 2

    (w0, h0, _), (w1, h1, centre) = extent(before), extent(after)
    scale = (400 - HUD_HEIGHT) / 210 / 3  # the game fills the height now
    assert w1 / w0 == pytest.approx(scale, rel=0.03) and h1 / h0 == pytest.approx(scale, rel=0.03)
    assert abs(centre - 350) < 20  # letterboxed in the middle, not stretched to 700
    with DemoFile(out) as demos:
        assert [e.end_reason for e in demos.episodes] == ["player_quit"]


def test_kill_9_right_after_enter_never_loses_an_earlier_episode(x, tmp_path):
    """Each run appends one episode, saves it with Enter and is killed at once, a few ms
    later (the episode may be in the middle of its write), or as soon as it says it saved."""
    out = tmp_path / "killed.h5"
    kept: list[bytes] = []  # every episode the file has held, as actions and frames
    for run, when in enumerate((0.0, "saved", 0.03, 0.08)):
        rec, _ = start(x, out, "--seed", str(10 * run))
        try:
            rec.wait_for(f"episode {len(kept)}: playing")
            time.sleep(0.4)
            x.xdotool("key", "Return")
            if when == "saved":
                rec.wait_for(f"saved episode {len(kept)}:")
            else:
                time.sleep(when)
            rec.proc.send_signal(signal.SIGKILL)
            assert rec.proc.wait(10) == -signal.SIGKILL
        finally:
            rec.kill()
        report = validate(out, frames=True)
        assert report.ok, [str(p) for p in report.problems]
        with DemoFile(out) as demos:
            now = [
                demos.load(i).actions.tobytes() + demos.load(i).observations.tobytes()
                for i in range(len(demos.episodes))
            ]
        assert now[: len(kept)] == kept, f"run {run}: an earlier episode changed or was lost"
        assert len(now) == len(kept) + 1 if when == "saved" else len(now) - len(kept) in (0, 1)
        kept = now


def test_a_held_key_counts_through_enter_and_a_pause_in_real_time(x, tmp_path):
    """Right held down before Enter on the start screen, 2 s into play, through P, P, and 1 s
    after: every step of it is RIGHT, 2 s of it about 30 steps (15 steps/s at zoom 3)."""
    out = tmp_path / "held.h5"
    rec = Recorder(x, "--game", "hero", "--out", str(out), "--seed", "3", "--episodes", "1")
    try:
        window = x.find_window(TITLE)
        x.xdotool("windowfocus", "--sync", str(window))
        x.xdotool("keydown", "Right")
        x.xdotool("key", "Return")
        rec.wait_for("episode 0: playing")
        time.sleep(2.0)
        x.xdotool("key", "p")
        time.sleep(0.5)
        x.xdotool("key", "p")
        time.sleep(1.0)
        x.xdotool("keyup", "Right")
        time.sleep(0.4)
        x.xdotool("key", "Return")
        rec.wait_for("saved episode 0:")
        assert rec.finish() == 0
    finally:
        x.xdotool("keyup", "Right")
        rec.kill()
    with DemoFile(out) as demos:
        ep = demos.load(0)
    names = [ATARI_ACTIONS[a] for a in ep.actions]
    ((paused_at, _, why),) = ep.meta["pauses"]
    assert why == "player" and 27 <= paused_at <= 33, paused_at  # 2 s of RIGHT before P
    assert names[:paused_at] == ["RIGHT"] * paused_at  # held through Enter: from step 0
    after = names[paused_at:]
    resumed = after.index("NOOP")
    assert 12 <= resumed <= 18, after  # ~1 s held after the resume counts
    assert set(after[resumed:]) == {"NOOP"}
    assert ep.meta["achieved_steps_per_second"] >= 14.0, ep.meta


def test_a_display_too_slow_for_the_game_is_said_on_the_hud_and_at_save(x, tmp_path):
    """The X server stopped 250 ms of every 270 (SIGSTOP / SIGCONT) for 5 s: drawing cannot
    keep 15 steps/s even with frames left undrawn, and the HUD, the log and the file say so."""
    out = tmp_path / "slow.h5"
    rec, window = start(x, out, "--seed", "4")
    stop = threading.Event()

    def stutter() -> None:
        while not stop.is_set():
            os.kill(x.proc.pid, signal.SIGSTOP)
            time.sleep(0.25)
            os.kill(x.proc.pid, signal.SIGCONT)
            time.sleep(0.02)

    try:
        rec.wait_for("episode 0: playing")
        time.sleep(0.5)
        stutterer = threading.Thread(target=stutter)
        stutterer.start()
        time.sleep(5.0)
        stop.set()
        stutterer.join()
        os.kill(x.proc.pid, signal.SIGCONT)
        time.sleep(0.3)
        shot = window_shot(x, window)
        x.xdotool("key", "Escape")
        line = rec.wait_for("saved episode 0:")
        assert rec.finish() == 0
    finally:
        stop.set()
        os.kill(x.proc.pid, signal.SIGCONT)
        rec.kill()
    assert re.search(r"player_quit; display too slow: played [\d.]+ of 15 steps/s", line), line
    with DemoFile(out) as demos:
        meta = demos.episodes[0].meta
    assert meta["achieved_steps_per_second"] < 13.5 and meta["frames_not_drawn"] > 0, meta
    save_shot(shot, tmp_path / "recorder-slow.png")
    message = shot[HUD_HEIGHT // 2 : HUD_HEIGHT].astype(int)  # the warning, in amber
    amber = (message[..., 0] > 180) & (message[..., 1] > 120) & (message[..., 2] < 110)
    assert amber.sum() > 200, amber.sum()


@pytest.mark.parametrize("when", ["playing", "start screen"])
def test_a_window_destroyed_from_outside_saves_the_episode_and_exits(x, tmp_path, when):
    """XDestroyWindow from another client: Xlib's default handler would exit 1 on the X
    error, losing the episode; the recorder saves it as player_quit and says so in one line.
    On the start screen nothing was played: no file is left. (That run also asks for a zoom
    larger than the screen: it gets the one that fits, and a line that says so.)"""
    out = tmp_path / "gone.h5"
    if when == "playing":
        rec, window = start(x, out, "--seed", "6")
    else:
        rec = Recorder(x, "--game", "hero", "--out", str(out), "--zoom", "6")
        window = x.find_window(TITLE)
        assert rec.wait_for("--zoom 6") == (
            "--zoom 6 does not fit the 1024x768 screen (the window would be 960x1308): zoom 3"
        )
        assert x.geometry(window)[2:] == (160 * 3, 210 * 3 + HUD_HEIGHT)
    try:
        if when == "playing":
            rec.wait_for("episode 0: playing")
            time.sleep(1.0)
        x.destroy_window(window)
        gone = rec.wait_for("the game window is gone")
        assert rec.finish() == 0
    finally:
        rec.kill()
    assert re.fullmatch(r"the game window is gone \(Bad\w+ .*\): saving the episode being "
                        r"played and quitting", gone), gone  # fmt: skip
    if when == "start screen":
        assert not out.exists() and rec.lines[-1] == f"0 episode(s) saved to {out}"
        return
    assert rec.lines[-2].startswith("saved episode 0:") and "player_quit" in rec.lines[-2]
    assert validate(out, frames=True).ok
    with DemoFile(out) as demos:
        assert demos.episodes[0].end_reason == "player_quit" and demos.episodes[0].length >= 10


def test_dqfd_watch_plays_a_trained_run_in_real_time_pauses_and_stops_on_esc(x, tmp_path):
    """`dqfd watch` on a (barely trained) Breakout run: its window opens, the agent plays at
    15 steps/s, P stops the game for 1 s and P resumes it, Esc stops with one line, exit 0;
    the HUD shows the Q-values and no recording dot, and the run folder is left as it was."""
    from conftest import tiny_atari_run

    run = tiny_atari_run(tmp_path)
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    rec = Recorder(x, str(run), "--seed", "4", command="watch")
    try:
        window = x.find_window("dqfd watch: Breakout")
        rec.wait_for("episode 1: playing (seed ")
        t0 = time.monotonic()
        time.sleep(1.0)
        x.xdotool("key", "p")
        t_paused = time.monotonic()
        time.sleep(1.0)
        x.xdotool("key", "p")
        t_resumed = time.monotonic()
        time.sleep(0.7)
        shot = window_shot(x, window)
        x.xdotool("key", "Escape")
        t1 = time.monotonic()
        assert rec.finish() == 0
    finally:
        rec.kill()
    played = (t_paused - t0) + (t1 - t_resumed)
    (last,) = rec.lines[1:]  # the line the episode started with, then one
    found = re.fullmatch(
        rf"{re.escape(str(run))}: watched 0 episodes; stopped in episode 1 at step (\d+) "
        r"\(score \d+\) \(eps 0\.001\)",
        last,
    )
    assert found, last
    steps = int(found[1])
    assert abs(steps - played * STEPS_PER_SECOND) <= 4, (steps, played)
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before
    save_shot(shot, tmp_path / "watch.png")
    assert shot.shape == (210 * 3 + HUD_HEIGHT, 160 * 3, 3)
    assert shot[HUD_HEIGHT // 4, 14].tolist() != [230, 30, 30]  # watching records nothing
    q_line = shot[HUD_HEIGHT // 2 : HUD_HEIGHT].max(axis=2) > 200
    assert q_line.sum() > 300 and q_line[:, 300:].sum() > 0  # "Q: greedy ..., spread ..."


def test_a_lost_x_connection_saves_the_episode_being_played_and_exits(tmp_path):
    """The X server killed mid-episode (as when an ssh -X tunnel drops): Xlib's I/O error
    handler would print and exit, losing the episode; the recorder saves it as player_quit
    with every step played, keeps the one saved before, says so in one line and exits 1."""
    needs_x()
    server = XServer(tmp_path / "fb")  # its own server: this one is killed
    out = tmp_path / "lost.h5"
    rec = None
    try:
        rec, _ = start(server, out, "--seed", "7")
        rec.wait_for("episode 0: playing (seed 7)")
        hold(server, ["Right"], 0.6)
        server.xdotool("key", "Return")
        rec.wait_for("episode 1: playing (seed 8)")
        server.xdotool("keydown", "Left")  # held when the server goes
        time.sleep(1.0)
        server.proc.kill()
        server.proc.wait(10)
        code = rec.finish()
        err = rec.proc.stderr.read()
    finally:
        if rec is not None:
            rec.kill()
        server.stop()
    assert code == 1, (code, rec.lines, err)
    lost = re.fullmatch(
        rf"lost the connection to the X display {re.escape(server.display)}; saved episode 1 "
        rf"\((\d+) steps\) to {re.escape(str(out))}",
        rec.lines[-1],
    )
    assert lost, rec.lines
    assert any(x.startswith("saved episode 0:") and "player_save" in x for x in rec.lines)
    assert "Traceback" not in err and "XIO" not in err, err
    with DemoFile(out) as demos:
        ep0, ep1 = demos.load(0), demos.load(1)
    assert (ep1.end_reason, ep1.seed, ep1.length) == ("player_quit", 8, int(lost[1]))
    names = [ATARI_ACTIONS[a] for a in ep1.actions]
    assert abs(names.count("LEFT") - STEPS_PER_SECOND) <= 4 and set(names) <= {"NOOP", "LEFT"}
    assert ep0.end_reason == "player_save" and ATARI_ACTIONS.index("RIGHT") in ep0.actions
    inspect = subprocess.run(
        [sys.executable, "-m", "cli", "inspect", "--replay", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert inspect.returncode == 0, inspect.stderr


def test_an_x_server_without_shared_memory_gets_a_smaller_zoom_and_says_so(tmp_path):
    """Xvfb without MIT-SHM (as a server across a network is): SDL then sends every frame's
    pixels through the X connection, so the default zoom is 2, not the 3 that fits 1024x768,
    with one frame in 2 drawn; a line says so, so does the start screen, and the game keeps
    its 15 steps/s. (The other tests' server has MIT-SHM: zoom 3, nothing said.)"""
    needs_x()
    server = XServer(tmp_path / "fb", args=("-extension", "MIT-SHM"))
    out = tmp_path / "noshm.h5"
    rec = None
    try:
        rec = Recorder(server, "--game", "hero", "--out", str(out), "--seed", "1")
        said = rec.wait_for("slow display")
        window = server.find_window(TITLE)
        time.sleep(0.5)
        start_screen = window_shot(server, window)
        server.xdotool("windowfocus", "--sync", str(window))
        server.xdotool("key", "Return")
        rec.wait_for("episode 0: playing")
        time.sleep(2.0)
        server.xdotool("key", "Escape")
        rec.wait_for("saved episode 0:")
        assert rec.finish() == 0
    finally:
        if rec is not None:
            rec.kill()
        server.stop()
    assert said == (
        f"slow display (no shared memory (MIT-SHM) on DISPLAY={server.display}): zoom 2 and 1 "
        "frame in 2 drawn; the game and the recording keep real time (--zoom to choose)"
    )
    assert start_screen.shape == (210 * 2 + HUD_HEIGHT, MIN_WIDTH, 3)
    save_shot(start_screen, tmp_path / "recorder-slow-start.png")
    with DemoFile(out) as demos:
        meta = demos.episodes[0].meta
    assert meta["achieved_steps_per_second"] >= 14.0, meta
