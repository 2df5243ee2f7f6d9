"""A 20 s Atari episode played through `dqfd record` on a real X server (Xvfb, SDL's x11 driver)
at the default zoom of a 1024x768 and a 1920x1080 screen, Right held by XTEST the whole time:
the steps per second the file says it was played at, against real time (15).

    .venv/bin/python -m benchmarks.bench_episode_rate [--seconds 20]

The figure is the episode's steps over its stored duration (the file's own account), beside
the stored `achieved_steps_per_second`, the target and the emulator frames not drawn.
Needs Xvfb and xdotool (tests/xserver.py).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.machine import describe
from datasets.reader import DemoFile
from tests.xserver import Recorder, XServer, missing_tools

SCREENS = ((1024, 768), (1920, 1080))


def play(size: tuple[int, int], seconds: float) -> str:
    """One held-key episode at the default zoom of a `size` screen; its line."""
    with tempfile.TemporaryDirectory() as d:
        x = XServer(Path(d) / "fb", size=size)
        try:
            out = Path(d) / "breakout.h5"
            rec = Recorder(x, "--game", "breakout", "--out", str(out), "--seed", "0")
            window = x.find_window("dqfd record: Breakout")
            x.xdotool("windowfocus", "--sync", str(window))
            x.xdotool("key", "Return")
            rec.wait_for("episode 0: playing")
            _, _, w, h = x.geometry(window)
            x.xdotool("keydown", "Right")
            time.sleep(seconds)
            x.xdotool("keyup", "Right")
            x.xdotool("key", "Escape")
            rc = rec.finish()
            with DemoFile(out) as f:
                e = f.episodes[0]
        finally:
            x.stop()
    m = e.meta
    return (
        f"{size[0]}x{size[1]} (window {w}x{h}): {e.length} steps in {e.duration_s:.2f} s = "
        f"{e.length / e.duration_s:.2f} steps/s (real time 15); stored achieved "
        f"{m.get('achieved_steps_per_second')}, target {m.get('steps_per_second')}, emulator "
        f"frames not drawn {m.get('frames_not_drawn')}; exit {rc}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    missing = missing_tools()
    if missing:
        raise SystemExit(f"Error: needs {', '.join(missing)} (apt install xvfb xdotool)")
    print(describe("SDL video driver x11"))
    for size in SCREENS:
        print(play(size, args.seconds))


if __name__ == "__main__":
    main()
