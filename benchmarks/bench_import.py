"""How fast the Atari-HEAD importer turns a trial into agent steps, against the environment.

Builds a trial of `--rows` real Breakout frames (PNGs in a folder and in a .tar.bz2), imports
both, and reports agent steps per second next to the baseline measured in the same run: the
environment factory producing the same number of steps. Also times `rgb_to_grey` against
OpenCV's RGB->grey on the same screens.

    .venv/bin/python -m benchmarks.bench_import --rows 2001
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from benchmarks.machine import describe
from datasets.env import make_env, settings_for
from datasets.frames import rgb_to_grey
from datasets.importers.atari_head import import_trial
from tests.importer_fixtures import atari_head_trial


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=2001, help="label rows (emulator frames)")
    args = ap.parse_args()
    print(f"machine: {describe()}")
    steps = (args.rows - 1) // 4
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 18, steps)

    # Baseline: the environment factory making the same steps (and the frames for the trial).
    env = make_env(settings_for("breakout", noop_max=0))
    env.reset(seed=0)
    rgb = [env.ale.getScreenRGB()]
    env.on_frame = lambda screen: rgb.append(screen.copy())
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset(seed=0)
    env_s = time.perf_counter() - t0
    env.on_frame = None
    rgb = rgb[: args.rows]
    rows = [
        (f"RZ_1_{i}", 0, 0, 50, 0, int(actions[min(i // 4, steps - 1)]), "null")
        for i in range(len(rgb))
    ]

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        times = {}
        for kind, archive in (("folder of PNGs", False), ("tar.bz2", True)):
            label = atari_head_trial(tmp / kind.replace(" ", "_"), "1_RZ_1_x", rows, rgb, archive)
            out = tmp / f"{archive}.h5"
            t0 = time.perf_counter()
            import_trial(label, "breakout", out)
            times[kind] = time.perf_counter() - t0
            size = out.stat().st_size

    screens = rgb[:500]
    t0 = time.perf_counter()
    for s in screens:
        rgb_to_grey(s)
    ours = (time.perf_counter() - t0) / len(screens)
    t0 = time.perf_counter()
    for s in screens:
        cv2.cvtColor(s, cv2.COLOR_RGB2GRAY)
    opencv = (time.perf_counter() - t0) / len(screens)

    print(f"{len(rgb)} rows -> {steps} agent steps; output file {size / 1e6:.2f} MB")
    print(f"baseline: environment factory {steps / env_s:,.0f} steps/s")
    for kind, s in times.items():
        print(
            f"import from {kind}: {steps / s:,.0f} steps/s "
            f"({(steps / s) / (steps / env_s):.2f}x the environment)"
        )
    print(
        f"rgb_to_grey {ours * 1e3:.3f} ms/screen, OpenCV RGB2GRAY {opencv * 1e3:.3f} ms/screen "
        f"({ours / opencv:.1f}x the time)"
    )


if __name__ == "__main__":
    main()
