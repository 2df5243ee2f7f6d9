"""The grid on Ray: every (testbed, preset, seed) run is a Ray task, on a cluster or locally.

    python -m experiments.run mountaincar cartpole --ray                # a local Ray instance
    python -m experiments.run mountaincar cartpole --ray HEAD_IP:6379   # a cluster
    python -m experiments.run mountaincar cartpole --ray auto           # the one in RAY_ADDRESS

Imported by `experiments.run` only under `--ray`. What reaches the workers goes through Ray:
the code as a `runtime_env` working_dir (this repository without run outputs or demo files),
each testbed's demo file put once in the object store and cached on each node under its
SHA-256, and each run's spec as the task's argument. A task runs `experiments.job.run_job` in
a fresh worker process (`max_calls=1`) with one torch thread, like the local runner's
subprocess, at Ray's worker niceness (15 above the raylet), in a scratch directory on its node
(`<tmp>/dqfd-ray/runs/`, where its checkpoint and tb/ stay), or in
`--storage DIR/<testbed>/<preset>-s<seed>` when given. It returns the run's small outputs
(OUTPUTS), which the driver writes into the local runner's tree, done.json last.

Faults: Ray retries a task whose worker or node dies (`max_retries`); with `--storage` the
retry continues from the run's last checkpoint there. An exception raised by the run itself
(a bad config) is not retried (`retry_exceptions=False`) and is reported once. Ctrl-C cancels
every unfinished task (with `--storage` each running one first writes its checkpoint) and keeps
every finished run.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import shutil
import socket
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dqfd.runlog import RunFiles
from experiments.testbeds import DONE_NAME, REPO, Job, done_file, job_env

RAY_VERSION = "2.61.0"  # the version tested here; pyproject's `ray` extra pins it
INSTALL_HINT = f'--ray needs Ray: pip install "dqfd[ray]" (ray[default]=={RAY_VERSION})'
# what a finished run ships back to the driver; checkpoint.pt and tb/ stay where they were made
OUTPUTS = (RunFiles.CONFIG, RunFiles.METRICS, RunFiles.EPISODES, RunFiles.EVALS, RunFiles.CURVE,
           RunFiles.MODEL, DONE_NAME)
# not shipped to the workers as code, beside what .gitignore lists (demo files go through the
# object store)
CODE_EXCLUDES = [".git/", ".venv/", "venv/", "**/__pycache__/", "experiments/results/", "*.h5",
                 "*.pt", "*.mp4", "*.png"]  # fmt: skip
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "SDL_VIDEODRIVER", "SDL_AUDIODRIVER")
CANCEL_WAIT_S = 120.0  # how long Ctrl-C waits for running tasks to write their checkpoints


class RayMissing(ValueError):
    """Ray cannot be imported."""


def import_ray(local: bool) -> Any:
    """The `ray` module, or RayMissing with the install hint.

    `local`: a local instance will be started; it then listens on 127.0.0.1 only (this must be
    set before Ray is first imported).
    """
    if local:
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise RayMissing(INSTALL_HINT) from None
    return ray


@dataclass(frozen=True)
class RayOptions:
    """How the grid runs on Ray (the `--ray ...` flags of experiments.run)."""

    address: str | None = None  # None: a local instance; "auto": RAY_ADDRESS
    parallel: int = 2  # runs at once on a local instance (its CPUs = parallel * cpus_per_run)
    cpus_per_run: float = 1.0
    gpus_per_run: float = 1.0  # requested only when the runs' device is cuda
    retries: int = 3  # Ray's max_retries: attempts after a worker or node died
    storage: Path | None = None  # a directory every node can write: checkpoints, resumes


def options(args: argparse.Namespace) -> RayOptions:
    """experiments.run's `--ray` flags checked, and Ray imported (RayMissing if it is not there)."""
    address = None if args.ray == "local" else args.ray
    if address is not None and address != "auto" and ":" not in address:
        raise ValueError(f"--ray {address}: expected HOST:PORT or auto (put --ray after the "
                         "testbeds when it has no ADDRESS)")  # fmt: skip
    if args.retries < 0 or args.cpus_per_run <= 0 or args.gpus_per_run < 0:
        raise ValueError("--retries must be >= 0, --cpus-per-run > 0, --gpus-per-run >= 0")
    import_ray(local=address is None)
    storage = None if args.storage is None else Path(args.storage).resolve()
    return RayOptions(address, args.jobs, args.cpus_per_run, args.gpus_per_run, args.retries,
                      storage)  # fmt: skip


def scratch_dir() -> Path:
    """Where a worker node keeps demo files and (without --storage) run directories."""
    return Path(tempfile.gettempdir()) / "dqfd-ray"


class Events:
    """The tasks' "started" messages to the driver, kept by an actor until the driver takes them.

    Tasks call it without waiting: a task blocked in `ray.get` lends its CPU to the next task.
    """

    def __init__(self) -> None:
        self.items: list[tuple[str, str, int]] = []

    def put(self, item: tuple[str, str, int]) -> None:
        self.items.append(item)

    def take(self) -> list[tuple[str, str, int]]:
        items, self.items = self.items, []
        return items


# --- on a worker ----------------------------------------------------------------------------
def _local_demos(digest: str, name: str, data: bytes) -> Path:
    """The testbed's demo file on this node: one copy per node, named by its SHA-256."""
    path = scratch_dir() / "demos" / digest / name
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return path


def run_task(
    spec: dict[str, Any], where: str, demo: tuple[str, str], data: bytes, storage: str | None,
    events: Any,
) -> dict[str, Any]:
    """One run in this worker: train (or resume from --storage), evaluate, return OUTPUTS.

    `where`: the run directory below the storage or scratch root; `demo`: the demo file's
    digest and name; `data`: its bytes, from the object store (an argument, fetched before the
    task starts).
    """
    import ray

    from experiments.job import holds_run_of, run_job

    node = f"{ray.util.get_node_ip_address()} ({socket.gethostname()}, node "
    node += f"{ray.get_runtime_context().get_node_id()[:8]})"
    # waited for: a worker killed right after an unsent put would lose this attempt's start,
    # and the driver would not report the retry that follows (seen on a loaded machine)
    ray.get(events.put.remote((where, node, os.getpid())))
    spec = {**spec, "demos": str(_local_demos(*demo, data))}
    out = (Path(storage) if storage else scratch_dir() / "runs") / where
    t0 = time.monotonic()
    how = "trained"
    if storage and done_file(out).exists() and holds_run_of(out, spec):
        how = "found finished in --storage"
    else:
        checkpoint = RunFiles(out).checkpoint_path
        resumable = bool(storage) and checkpoint.exists() and holds_run_of(out, spec)
        if resumable:
            how = "resumed from its checkpoint in --storage"
        elif out.exists():  # an earlier attempt's partial run, or another config's
            shutil.rmtree(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        run_job(out, spec, resume=resumable)
    files = {n: (out / n).read_bytes() for n in OUTPUTS if (out / n).exists()}
    return {"files": files, "node": node, "dir": str(out), "how": how,
            "seconds": time.monotonic() - t0}  # fmt: skip


# --- on the driver --------------------------------------------------------------------------
def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_outputs(out: Path, files: dict[str, bytes]) -> None:
    """Place a finished run's files at `out`, all at once (a directory rename)."""
    incoming = out.with_name(out.name + ".incoming")
    if incoming.exists():
        shutil.rmtree(incoming)
    incoming.mkdir(parents=True)
    for name, data in files.items():
        if name != DONE_NAME:
            (incoming / name).write_bytes(data)
    done_file(incoming).write_bytes(files[DONE_NAME])  # last: it marks the run done
    if out.exists():  # an interrupted local run's leftovers
        shutil.rmtree(out)
    os.replace(incoming, out)


class _Tally:
    """Runs done / total and failures: a bar on a terminal, a count on every result line."""

    def __init__(self, total: int):
        self.total, self.started, self.done, self.failed, self.running = total, 0, 0, 0, 0
        self._progress: Any = None
        if sys.stdout.isatty():  # the bar stays below the lines printed meanwhile
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("grid"), BarColumn(), TextColumn("{task.description}"),
                TimeElapsedColumn(), transient=True,
            )  # fmt: skip
            self._task = self._progress.add_task(self.text(), total=total)
            self._progress.start()

    def text(self) -> str:
        return f"{self.done}/{self.total} done, {self.failed} failed, {self.running} running"

    def update(self) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=self.done + self.failed,
                                  description=self.text())  # fmt: skip

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


def _label(job: Job) -> str:
    return f"{job.testbed.name} {job.preset} seed {job.seed}"


def _log_path(job: Job) -> Path:
    return job.out.parent / f"{job.out.name}.log"


def _init(ray: Any, opts: RayOptions, demo_bytes: int) -> None:
    env_vars = {k: v for k, v in job_env().items() if k in THREAD_ENV}
    runtime_env = {"working_dir": str(REPO), "excludes": CODE_EXCLUDES, "env_vars": env_vars}
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}  # the grid prints its own
    # Ray's own default excludes (.git, .venv) warn on every start: CODE_EXCLUDES has them
    os.environ.setdefault("RAY_OVERRIDE_RUNTIME_ENV_DEFAULT_EXCLUDES", "")
    if opts.address is None:
        # the demo files once, plus the outputs of the runs in flight (model.pt is 13 MB on Atari)
        store = max(100 << 20, 2 * demo_bytes + (32 << 20) * opts.parallel)
        ray.init(num_cpus=opts.parallel * opts.cpus_per_run, include_dashboard=False,
                 object_store_memory=store, runtime_env=runtime_env, **quiet)  # fmt: skip
    else:
        ray.init(address=opts.address, runtime_env=runtime_env, **quiet)


def execute(jobs: list[Job], opts: RayOptions) -> int:
    """Run `jobs` as Ray tasks, writing each finished run as the local runner does; failures.

    Ctrl-C cancels what is left, keeps what finished, and raises KeyboardInterrupt.
    """
    if not jobs:
        return 0
    ray = import_ray(local=opts.address is None)
    demo_files = sorted({j.testbed.demo_path for j in jobs})
    _init(ray, opts, sum(p.stat().st_size for p in demo_files))
    try:
        gpus = any(j.device == "cuda" for j in jobs)
        return _Grid(ray, opts, gpus).run(jobs, demo_files)
    finally:
        ray.shutdown()


class _Grid:
    """The driver's side of one grid: submit every task, then report starts and results."""

    def __init__(self, ray: Any, opts: RayOptions, gpus: bool):
        self.ray, self.opts = ray, opts
        self.events = ray.remote(num_cpus=0)(Events).remote()
        self.task = ray.remote(
            num_cpus=opts.cpus_per_run,
            num_gpus=opts.gpus_per_run if gpus else 0,
            max_retries=opts.retries,  # a dead worker or node: run it again
            retry_exceptions=False,  # a run that raises (a bad config) would fail again
            max_calls=1,  # a fresh process per run, as the local runner's subprocess
        )(run_task)
        self.refs: dict[Any, Job] = {}
        self.where: dict[str, Job] = {}
        self.starts: Counter[str] = Counter()

    def run(self, jobs: list[Job], demo_files: list[Path]) -> int:
        ray = self.ray
        res = ray.cluster_resources()
        print(f"ray: job {ray.get_runtime_context().get_job_id()}, {len(ray.nodes())} node(s), "
              f"{res.get('CPU', 0):g} CPUs, {res.get('GPU', 0):g} GPUs", flush=True)  # fmt: skip
        demos = {p: ((_digest(p), p.name), ray.put(p.read_bytes())) for p in demo_files}
        storage = None if self.opts.storage is None else str(self.opts.storage)
        for j in jobs:  # submitted seed-major, as planned; Ray starts them in that order
            where = f"{j.testbed.name}/{j.out.name}"
            if storage is None:  # scratch runs of drivers with different --root kept apart
                root_id = f"{socket.gethostname()}:{j.out.parent.parent.resolve()}"
                where = f"{hashlib.sha1(root_id.encode()).hexdigest()[:12]}/{where}"
            ref = self.task.options(name=f"{j.testbed.name}/{j.out.name}").remote(
                j.spec(), where, *demos[j.testbed.demo_path], storage, self.events
            )
            self.refs[ref], self.where[where] = j, j
        self.tally = _Tally(len(jobs))
        try:
            while self.refs:
                ready, _ = ray.wait(list(self.refs), num_returns=len(self.refs), timeout=0.5)
                self.drain()
                for ref in ready:
                    self.settle(ref)
                self.tally.update()
            return self.tally.failed
        except KeyboardInterrupt:
            self.tally.close()
            self.cancel(graceful=storage is not None)
            raise
        finally:
            self.tally.close()

    def drain(self) -> None:
        """Print a line for every task that started (or started again after a death)."""
        for where, node, pid in self.ray.get(self.events.take.remote()):
            job = self.where[where]
            self.starts[where] += 1
            n = self.starts[where]
            if n == 1:
                self.tally.running += 1
                self.tally.started += 1
                print(f"[{self.tally.started}/{self.tally.total}] start {_label(job)} on {node}, "
                      f"pid {pid}", flush=True)  # fmt: skip
            else:
                print(f"    retry {_label(job)} on {node}, pid {pid}: attempt {n}, the previous "
                      "worker died", flush=True)  # fmt: skip

    def settle(self, ref: Any, cancelling: bool = False) -> None:
        """Write a finished run's outputs, or report its failure."""
        ray, job, t = self.ray, self.refs.pop(ref), self.tally
        t.running = max(0, t.running - 1)
        try:
            r = ray.get(ref)
        except (ray.exceptions.TaskCancelledError, ray.exceptions.RayError) as e:
            if cancelling or isinstance(e, ray.exceptions.TaskCancelledError):
                return
            t.failed += 1
            _log_path(job).parent.mkdir(parents=True, exist_ok=True)
            _log_path(job).write_text(f"{e}\n")
            if isinstance(e, ray.exceptions.RayTaskError):  # the run raised: not retried
                cause = e.cause if e.cause is not None else e
                why = f"{type(cause).__name__}: {str(cause).strip().splitlines()[-1]}"
            else:  # its worker or node died on every attempt
                why = f"{type(e).__name__} after {self.opts.retries + 1} attempts"
            print(f"    FAILED {_label(job)}: {why}; see {_log_path(job)} [{t.text()}]",
                  flush=True)  # fmt: skip
            return
        out = job.out
        if not (Path(r["dir"]).resolve() == out.resolve() and done_file(out).exists()):
            write_outputs(out, r["files"])  # (--storage may be --root on a shared filesystem)
        _log_path(job).write_text(
            f"ray: {r['how']} on {r['node']} in {r['seconds']:.0f} s; "
            f"its run directory there: {r['dir']}\n"
        )
        t.done += 1
        done = json.loads(r["files"][DONE_NAME])
        how = "" if r["how"] == "trained" else f", {r['how']}"
        print(f"    done  {_label(job)} on {r['node']} in {r['seconds']:.0f} s: eval "
              f"{done['eval_mean']:.1f}, {done['episodes']} training episodes{how} "
              f"[{t.text()}]", flush=True)  # fmt: skip

    def cancel(self, graceful: bool) -> None:
        """Cancel every unfinished task; `graceful`: running ones first write checkpoints."""
        ray = self.ray
        print(f"interrupted: cancelling {len(self.refs)} unfinished run(s); finished runs are "
              "kept", file=sys.stderr, flush=True)  # fmt: skip
        for ref in self.refs:
            ray.cancel(ref, force=not graceful)  # not forced: SIGINT, the trainer checkpoints
        if graceful:
            print(f"waiting up to {CANCEL_WAIT_S:.0f} s for the running runs to write their "
                  "checkpoints into --storage (Ctrl-C again: stop now)", file=sys.stderr,
                  flush=True)  # fmt: skip
            t_end = time.monotonic() + CANCEL_WAIT_S
            try:
                while self.refs and time.monotonic() < t_end:
                    ready, _ = ray.wait(list(self.refs), num_returns=len(self.refs),
                                        timeout=0.5)  # fmt: skip
                    for ref in ready:
                        self.settle(ref, cancelling=True)
            except KeyboardInterrupt:
                pass
            for ref in self.refs:
                ray.cancel(ref, force=True)
