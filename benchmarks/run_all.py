"""Run every benchmark script and write benchmarks/RESULTS.md.

    .venv/bin/python -m benchmarks.run_all                  # full sizes (bench_replay: ~14 GB)
    .venv/bin/python -m benchmarks.run_all --quick          # small sizes, a minute or two
    .venv/bin/python -m benchmarks.run_all --only env,load  # a subset, by name

Each script (benchmarks/bench_*.py) runs in its own process, as `python -m benchmarks.NAME`
from the repository root, one after another, and measures its figures against a baseline in
the same run. RESULTS.md gets a summary table (each benchmark's headline lines, the command,
exit status and wall time), the machine, and every script's full output (its markdown tables)
under its command. A script that fails or times out is reported as such; the others still run.
"""

from __future__ import annotations

import argparse
import datetime
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from benchmarks.machine import describe

HERE = Path(__file__).resolve().parent
REPO = HERE.parent

# name -> (module in benchmarks/, full-size arguments, quick arguments)
BENCHMARKS: dict[str, tuple[str, list[str], list[str]]] = {
    "env": ("bench_env", [], ["--steps", "300", "--rounds", "2"]),
    "replay": ("bench_replay", [], ["--capacity", "100000", "--iters", "300", "--warmup", "50"]),
    "learner": ("bench_learner", [], ["--iters", "5", "--warmup", "1"]),
    "augment": ("bench_augment", [], ["--iters", "5", "--warmup", "1"]),
    "train": ("bench_train", [], ["--rounds", "1", "--updates", "20", "60", "--steps", "20",
                                  "60", "--parts-iters", "10"]),
    "load": ("bench_load", [], ["--transitions", "20000", "--rounds", "1"]),
    "checkpoint": ("bench_checkpoint", [], ["--transitions", "20000"]),
    "recorder": ("bench_recorder", [], ["--steps", "300"]),
    "episode_rate": ("bench_episode_rate", [], ["--seconds", "3"]),
    "import": ("bench_import", [], ["--rows", "401"]),
    "ray_grid": ("bench_ray_grid", ["--seeds", "4"], ["--seeds", "1", "--rounds", "1"]),
}


@dataclass
class Outcome:
    name: str
    command: str
    status: str  # "ok", "exit N", "timed out after S s"
    seconds: float
    stdout: str
    stderr: str

    def headline(self, limit: int = 3) -> str:
        """The script's closing summary lines: the non-table lines after its first table."""
        lines = self.stdout.splitlines()
        first = next((i for i, s in enumerate(lines) if s.startswith("|")), len(lines))
        notes = [s.strip() for s in lines[first:] if s.strip() and not s.startswith("|")]
        if not notes:
            notes = [s.strip() for s in lines if s.strip()][-1:]
        return "; ".join(notes[-limit:]) if notes else "(no output)"


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                             capture_output=True, text=True, check=True)  # fmt: skip
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_one(name: str, quick: bool, timeout: float) -> Outcome:
    stem, full, small = BENCHMARKS[name]
    module = f"benchmarks.{stem}"
    args = small if quick else full
    cmd = [sys.executable, "-m", module, *args]
    shown = " ".join([".venv/bin/python", "-m", module, *map(shlex.quote, args)])
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    print(f"running {shown}", flush=True)
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout,
                           env=env)  # fmt: skip
        status = "ok" if p.returncode == 0 else f"exit {p.returncode}"
        out, err = p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        status = f"timed out after {timeout:.0f} s"
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        err = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
    dt = time.monotonic() - t0
    o = Outcome(name, shown, status, dt, out, err)
    print(f"  {status} in {dt:.0f} s: {o.headline()}", flush=True)
    return o


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render(outcomes: list[Outcome], quick: bool, machine_line: str) -> str:
    """RESULTS.md: summary table, machine, then each script's output under its command."""
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Benchmark results",
        "",
        f"Written by `.venv/bin/python -m benchmarks.run_all{' --quick' if quick else ''}` on "
        f"{now}, commit {git_commit()}.",
        "",
        f"Machine: {machine_line}.",
        "",
        "Every figure is measured against a baseline in the same run (the ratio columns); "
        "a shared machine slows both alike, but absolute numbers move with the load.",
        "",
        "| benchmark | headline (figure and its baseline ratio) | command | status | s |",
        "|---|---|---|---|---:|",
    ]
    for o in outcomes:
        lines.append(f"| {o.name} | {_cell(o.headline())} | `{o.command}` | {o.status} | "
                     f"{o.seconds:.0f} |")  # fmt: skip
    for o in outcomes:
        lines += ["", f"## {o.name}", "", f"`{o.command}` ({o.status}, {o.seconds:.0f} s)", ""]
        lines += [o.stdout.rstrip() or "(no output)"]
        if o.status != "ok":
            tail = "\n".join(o.stderr.strip().splitlines()[-15:])
            lines += ["", "stderr (last lines):", "", "```", tail, "```"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument(
        "--only", default=None, help=f"comma-separated subset of {','.join(BENCHMARKS)}"
    )
    ap.add_argument("--out", default=str(HERE / "RESULTS.md"), help="markdown file to write")
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per script")
    args = ap.parse_args(argv)
    names = list(BENCHMARKS) if args.only is None else args.only.split(",")
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        print(f"Error: unknown benchmark(s) {', '.join(unknown)}; known: {', '.join(BENCHMARKS)}",
              file=sys.stderr)  # fmt: skip
        return 1
    out = Path(args.out)
    if not out.parent.is_dir():
        print(f"Error: {out.parent}: no such directory for --out", file=sys.stderr)
        return 1
    machine_line = describe()
    print(f"machine: {machine_line}", flush=True)
    outcomes: list[Outcome] = []
    for n in names:  # RESULTS.md is rewritten after each script: a cut-short run keeps its part
        outcomes.append(run_one(n, args.quick, args.timeout))
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(render(outcomes, args.quick, machine_line))
        os.replace(tmp, out)
    print(f"wrote {out}")
    return 0 if all(o.status == "ok" for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
