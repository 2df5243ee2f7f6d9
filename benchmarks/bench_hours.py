"""`dqfd train --hours H`: how close a planned run ends to its budget.

    python -m benchmarks.bench_hours                     # --minutes 3 on the sample demos
    python -m benchmarks.bench_hours --minutes 10 --demos experiments/demos/pong-human.h5

Runs `dqfd train --demos DEMOS --minutes M` in a subprocess, as a user would, and reports the
whole command's wall time (start-up, calibration, pre-training, interaction, evaluations, the
last checkpoint and curve) against the budget, with the plan's own figures from config.json.
The bar (issue 26): within 10% of the budget on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.machine import describe

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demos", default=str(REPO / "data" / "sample_demos.h5"))
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument("--threads", default="1")
    ap.add_argument("--extra", default="", help="more dqfd train flags, e.g. '--eval-every 500'")
    args = ap.parse_args(argv)
    print(f"# dqfd train --minutes {args.minutes:g}\n\n{describe()}\n", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, str(REPO / "cli.py"), "train", "--demos", args.demos, "--out",
               str(out), "--minutes", str(args.minutes), "--threads", args.threads, "--quiet",
               *args.extra.split()]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stdout + proc.stderr)
            return 1
        plan = json.loads((out / "config.json").read_text())["plan"]
    budget = args.minutes * 60
    ratio = wall / budget
    verdict = "PASS" if abs(ratio - 1) <= 0.10 else "FAIL"
    print(f"| budget | wall (whole command) | wall / budget | pre-training | interaction | bar |\n"
          f"|---:|---:|---:|---:|---:|---|\n"
          f"| {budget:.0f} s | {wall:.1f} s | {ratio:.3f} | {plan['pretrain_end']} updates | "
          f"{plan['steps']} steps | within 10%: {verdict} |\n")  # fmt: skip
    print(f"calibrated: {1 / plan['update_s']:.1f} updates/s, "
          f"{1 / (plan['update_s'] + plan['step_s']):.1f} interaction steps/s, agreement check "
          f"{plan['check_s']:.2f} s; {plan['why']}")
    print(f"headline: --minutes {args.minutes:g} ended after {wall:.1f} s = {ratio:.3f} x the "
          f"budget ({verdict} the 10% bar)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
