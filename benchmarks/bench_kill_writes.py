"""How often does a SIGKILL during back-to-back episode writes damage a demo file?

Runs the same random kill delays against the current two-flush `DemoWriter.write` and
against the single-flush version it replaced (the baseline), and counts, per writer, files
that no longer open or lost an episode whose `write()` had returned.

    .venv/bin/python -m benchmarks.bench_kill_writes --trials 150 --seed 5
"""

from __future__ import annotations

import argparse
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.machine import describe
from tests.synthetic import check_survivors

REPO = Path(__file__).resolve().parents[1]

# run as `python -c CHILD` with cwd=REPO, so `tests.synthetic` imports from the repository root
CHILD = r"""
import sys
import h5py
from tests.synthetic import SETTINGS, synthetic_episode
import datasets.writer as W
from datasets.format import episode_name

def single_flush(self, episode):
    W.check_episode(episode, self.settings)
    index = self.next_index
    with h5py.File(self.path, "a") as f:
        tmp = f"_writing_{index}"
        if tmp in f:
            del f[tmp]
        W._write_group(f.create_group(tmp), episode, self.settings, self.version)
        f.move(tmp, episode_name(index))
        f.flush()
    self.next_index = index + 1
    return index

if sys.argv[2] == "single-flush":
    W.DemoWriter.write = single_flush
writer = W.DemoWriter(sys.argv[1], SETTINGS)
i = 0
while True:
    writer.write(synthetic_episode(5 + (i * 7) % 60, seed=i))
    print(i, flush=True)
    i += 1
"""


def trial(path: Path, writer: str, delay: float) -> str:
    """Kill one writing child after `delay` s; 'ok', 'ok+temp' or 'damaged: ...'."""
    import h5py

    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), writer], cwd=REPO, stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    first = proc.stdout.readline()
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    lines = [first, *proc.stdout.read().split()]
    proc.stdout.close()
    durable = sum(1 for x in lines if x.strip().isdigit())
    try:
        check_survivors(path, "loop", durable)
        with h5py.File(path, "r") as f:
            temp = any(k.startswith("_writing_") for k in f.keys())
        return "ok+temp" if temp else "ok"
    except Exception as e:  # noqa: BLE001 - any failure to read back is the finding
        return f"damaged: {str(e).splitlines()[0][:120]}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--max-delay", type=float, default=1.5)
    args = ap.parse_args()
    print(describe())
    rng = random.Random(args.seed)
    delays = [rng.uniform(0.0, args.max_delay) for _ in range(args.trials)]
    results: dict[str, list[str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for writer in ("single-flush", "two-flush"):
            outcome = []
            for k, delay in enumerate(delays):
                path = Path(tmp) / f"{writer}{k}.h5"
                outcome.append(trial(path, writer, delay))
                path.unlink(missing_ok=True)
                print(f"\r{writer}: {k + 1}/{len(delays)}", end="", file=sys.stderr, flush=True)
            print(file=sys.stderr)
            results[writer] = outcome
    for writer, outcome in results.items():
        damaged = [o for o in outcome if o.startswith("damaged")]
        temps = outcome.count("ok+temp")
        print(
            f"{writer:13s}: {len(damaged)}/{len(outcome)} files damaged, {temps} left a "
            f"_writing_ group" + "".join(f"\n    {d}" for d in damaged[:3])
        )
    base = sum(o.startswith("damaged") for o in results["single-flush"])
    new = sum(o.startswith("damaged") for o in results["two-flush"])
    print(f"damaged files, two-flush / single-flush (baseline): {new}/{base}")


if __name__ == "__main__":
    main()
