"""The experiment grid on Ray (experiments/ray_grid.py) against the local runner.

A tiny grid (2 vector-env testbeds x 2 presets x 2 seeds, a few hundred updates a run) runs
once through the local runner (`run.main`, each planned run's `experiments.job.run_job` called
in this process rather than in a subprocess, to spare 8 torch imports); a local Ray instance
and a two-node cluster on localhost
(`ray start --head` plus `ray start --address`) must give the same done.json scores and model.pt
weights, also when a task's worker is killed (found through Ray's state API). Every Ray process
is stopped by the PIDs the tests started, also on failure. `-m "not cluster"` skips the cluster.

Addresses: a local instance listens on 127.0.0.1 only (RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, as
the runner sets it). A multi-node cluster needs that switch on, and then Ray rewrites 127.0.0.1
to the machine's network address; the cluster's nodes are 127.0.0.2 and 127.0.0.3 instead,
loopback addresses Ray keeps, so no traffic leaves the loopback range.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
import torch

from experiments import analyze, run

REPO = Path(__file__).resolve().parents[1]
RAY_BIN = Path(sys.executable).with_name("ray")
STORE = str(100 << 20)
BUDGET = {"pretrain_updates": 60, "steps": 150, "lr": 0.001, "target_update": 50,
          "replay_capacity": 1000, "checkpoint_every": 50, "log_every": 50}  # fmt: skip


@dataclass
class Grid:
    dir: Path
    configs: list[str]  # testbed JSON paths: tmc (MountainCar), tcp (CartPole)
    local: Path  # the local runner's root, every run done

    def testbed(self, name: str, **changes: object) -> str:
        """A variant of testbed `name` written beside it; its path."""
        cfg = {**json.loads((self.dir / "tmc.json").read_text()), **changes, "name": name}
        path = self.dir / f"{name}.json"
        path.write_text(json.dumps(cfg))
        return str(path)


@pytest.fixture(scope="module")
def grid(tmp_path_factory: pytest.TempPathFactory) -> Grid:
    from conftest import write_demos

    d = tmp_path_factory.mktemp("grid")
    configs = []
    for name, game, scripted in (("tmc", "MountainCar-v0", "mountaincar"),
                                 ("tcp", "CartPole-v1", "cartpole")):  # fmt: skip
        write_demos(d / f"{name}.h5", game, 2, max_steps=None, scripted=scripted)
        cfg = {"name": name, "title": name, "game": game, "demos": str(d / f"{name}.h5"),
               "record": [], "presets": ["dqfd", "pdd-dqn"], "seeds": [0, 1],
               "overrides": BUDGET, "eval_episodes": 1, "eval_max_steps": 100,
               "first_steps": 100}  # fmt: skip
        (d / f"{name}.json").write_text(json.dumps(cfg))
        configs.append(str(d / f"{name}.json"))
    local = d / "local"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run, "execute", _in_process)
        assert run.main([*configs, "--root", str(local), "--jobs", "2"]) == 0
    return Grid(d, configs, local)


def _in_process(jobs: list[run.Job], parallel: int) -> int:
    """`run.execute` without its subprocesses: what each one runs, `run_job(out, spec)`."""
    from experiments.job import run_job

    torch.set_num_threads(1)
    for j in jobs:
        j.out.parent.mkdir(parents=True, exist_ok=True)
        run_job(j.out, j.spec())
    return 0


def assert_same_runs(a: Path, b: Path, runs: list[str]) -> None:
    """Runs `runs` (testbed/preset-sN) of roots `a` and `b`: same scores, episodes, weights."""
    for r in runs:
        da, db = (json.loads((root / r / "done.json").read_text()) for root in (a, b))
        for k in ("eval_scores", "updates", "steps", "episodes"):
            assert da[k] == db[k], (r, k)
        assert (a / r / "episodes.csv").read_text() == (b / r / "episodes.csv").read_text(), r
        wa, wb = (torch.load(root / r / "model.pt", weights_only=True)["online"]
                  for root in (a, b))  # fmt: skip
        assert wa.keys() == wb.keys()
        for k in wa:
            assert torch.equal(wa[k], wb[k]), (r, k)


def all_runs(seeds: tuple[int, ...] = (0, 1)) -> list[str]:
    return [f"{tb}/{p}-s{s}" for tb in ("tmc", "tcp") for s in seeds for p in ("dqfd", "pdd-dqn")]


def ray_env(tmp: Path, local: bool) -> dict[str, str]:
    """The environment of Ray's processes and drivers: their temp files all under `tmp`."""
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_TMPDIR": str(tmp),
           "TMPDIR": str(tmp), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0" if local else "1"}
    return env


def processes_of(marker: str, sessions: tuple[int, ...] = ()) -> list[int]:
    """Live processes whose command line names `marker` or that are in one of `sessions`."""
    pids = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == os.getpid():
            continue
        try:
            cmd = (p / "cmdline").read_bytes()
            fields = (p / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and (marker.encode() in cmd or int(fields[3]) in sessions):
            pids.append(int(p.name))
    return pids


def kill_all(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def command_lines(pids: list[int]) -> str:
    lines = []
    for pid in pids:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()[:120].rstrip(b"\0")
            lines.append(f"{pid}: {cmd!r}")
        except OSError:
            pass
    return "; ".join(lines)


def stop_leftovers(marker: str, sessions: tuple[int, ...] = ()) -> str:
    """Wait up to 15 s for Ray's processes to exit (idle workers see their raylet gone); kill
    what is left. Returns the command lines of those that had to be killed."""
    t_end = time.monotonic() + 15
    while (left := processes_of(marker, sessions)) and time.monotonic() < t_end:
        time.sleep(0.25)
    names = command_lines(left)
    kill_all(left)
    return names


def driver(args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    """`python -m experiments.run ARGS` as a user runs it, in a session of its own (a local
    Ray instance's processes stay in it: that is how the test finds leftovers)."""
    cmd = [sys.executable, "-m", "experiments.run", *args]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, text=True,
                            stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip


def finish(proc: subprocess.Popen[str], timeout: float = 300) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"driver timed out:\n{out}")
    return proc.returncode, out


def test_missing_ray_is_one_line_install_hint(
    grid: Grid, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # what --ray sets, undone
    assert run.main([grid.configs[0], "--root", str(grid.local), "--ray"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'pip install "dqfd[ray]"' in err
    assert run.main([grid.configs[0], "--root", str(grid.local), "--storage", "/x"]) == 1
    assert "--storage goes with --ray" in capsys.readouterr().err
    # `--ray mountaincar`: a testbed name where the address goes
    assert run.main([grid.configs[0], "--ray", "tmc"]) == 1
    assert "expected HOST:PORT or auto" in capsys.readouterr().err


def test_without_ray_flag_ray_is_not_imported(grid: Grid) -> None:
    code = ("import sys; from experiments import run; "
            f"rc = run.main([{grid.configs[0]!r}, '--root', {str(grid.local)!r}]); "
            "print(rc, 'ray' in sys.modules, 'experiments.ray_grid' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    assert "0 runs to do" in out and out.strip().endswith("0 False False")


def test_local_ray_instance_gives_the_local_runners_results(grid: Grid) -> None:
    pytest.importorskip("ray")
    tmp = Path(tempfile.mkdtemp(prefix="rl", dir="/tmp"))  # short: Ray's socket paths
    sessions: list[int] = []
    try:
        # seed 0 of each testbed and preset: 4 runs, 2 at a time (each Ray task is seconds of
        # worker start-up beside its training; the local runner has both seeds)
        root, args = grid.dir / "local-ray", [*grid.configs, "--seeds", "1", "--ray"]
        proc = driver([*args, "--root", str(root), "--jobs", "2"], ray_env(tmp, local=True))
        sessions.append(proc.pid)
        rc, out = finish(proc)
        assert rc == 0, out
        assert "4 runs to do on Ray (a local instance)" in out and "all runs done" in out
        assert out.count("] start ") == 4 and out.count("    done  ") == 4
        assert "[4/4 done, 0 failed, 0 running]" in out
        assert_same_runs(grid.local, root, all_runs(seeds=(0,)))
        for cfg in grid.configs:  # experiments.analyze reads the tree as it reads the local one
            tb = replace(run.load_testbed(cfg), seeds=[0])
            # the tables without the line of timings (minutes of training differ run to run)
            tables = [re.sub(r"^Machine: .*$", "", analyze.analyze(tb, r, grid.dir / f"res-{k}"),
                             flags=re.M) for k, r in (("ray", root), ("local", grid.local))]
            assert tables[0] == tables[1]
        for r in all_runs(seeds=(0,)):  # the small outputs came back; the checkpoint stayed
            assert sorted(p.name for p in (root / r).iterdir()) == sorted(
                ["config.json", "metrics.csv", "episodes.csv", "evals.csv", "curve.png",
                 "model.pt", "done.json"])  # fmt: skip
            assert "ray: trained on 127.0.0.1" in (root / f"{r}.log").read_text()
        assert list(tmp.glob("dqfd-ray/runs/*/tmc/dqfd-s0/checkpoint.pt"))
        proc = driver([*args, "--root", str(root)], ray_env(tmp, local=True))
        sessions.append(proc.pid)
        rc, out = finish(proc)
        assert rc == 0 and "0 runs to do" in out  # a finished grid is kept
    finally:
        left = stop_leftovers(str(tmp), tuple(sessions))
        shutil.rmtree(tmp, ignore_errors=True)
    assert not left, f"Ray processes left running: {left}"


# --- a two-node cluster on localhost ---------------------------------------------------------
@dataclass
class Cluster:
    address: str
    dashboard: str
    env: dict[str, str]
    tmp: Path


def free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def node_ports() -> list[str]:
    """Ports a node would otherwise take at fixed defaults, so two nodes fit on one host."""
    names = ("--node-manager-port", "--object-manager-port", "--metrics-export-port",
             "--dashboard-agent-listen-port", "--dashboard-agent-grpc-port",
             "--runtime-env-agent-port")  # fmt: skip
    ports = free_ports(len(names))
    return [x for name, port in zip(names, ports, strict=True) for x in (name, str(port))]


def wait_for_nodes(dashboard: str, n: int, procs: list[subprocess.Popen[bytes]],
                   tmp: Path) -> None:
    from ray.util.state import list_nodes

    t_end = time.monotonic() + 90
    while time.monotonic() < t_end and all(p.poll() is None for p in procs):
        try:
            if len(list_nodes(address=dashboard, filters=[("state", "=", "ALIVE")])) >= n:
                return
        except Exception:  # the dashboard is not up yet
            pass
        time.sleep(0.5)
    logs = "\n".join(f"{p.name}:\n{p.read_text()[-3000:]}" for p in sorted(tmp.glob("*.log")))
    pytest.fail(f"the cluster did not reach {n} nodes:\n{logs}")


def stop(procs: list[subprocess.Popen[bytes]], tmp: Path) -> str:
    """Stop `ray start --block` processes (they stop what they started); kill what is left.

    Returns the command lines of the processes that had to be killed.
    """
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
    return stop_leftovers(str(tmp), tuple(p.pid for p in procs))


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    pytest.importorskip("ray")
    tmp = Path(tempfile.mkdtemp(prefix="rc", dir="/tmp"))
    env = ray_env(tmp, local=False)
    gcs, dash, client = free_ports(3)
    common = ["--block", "--num-cpus", "1", "--object-store-memory", STORE,
              "--disable-usage-stats"]  # fmt: skip
    procs: list[subprocess.Popen[bytes]] = []

    def start(args: list[str], log: str) -> None:
        with (tmp / log).open("wb") as f:
            procs.append(subprocess.Popen([str(RAY_BIN), "start", *args, *common, *node_ports()],
                                          env=env, stdout=f, stderr=subprocess.STDOUT,
                                          start_new_session=True))  # fmt: skip

    url = f"http://127.0.0.1:{dash}"
    try:
        start(["--head", "--node-ip-address", "127.0.0.2", "--port", str(gcs),
               "--include-dashboard", "true", "--dashboard-host",
               "127.0.0.1", "--dashboard-port", str(dash), "--ray-client-server-port",
               str(client), "--temp-dir", str(tmp / "ray")], "head.log")  # fmt: skip
        wait_for_nodes(url, 1, procs, tmp)
        start(["--address", f"127.0.0.2:{gcs}", "--node-ip-address", "127.0.0.3"], "worker.log")
        wait_for_nodes(url, 2, procs, tmp)
        yield Cluster(f"127.0.0.2:{gcs}", url, env, tmp)
    finally:
        left = stop(procs, tmp)
        shutil.rmtree(tmp, ignore_errors=True)
    assert not left, f"Ray processes left running after ray start stopped: {left}"


def running_task(c: Cluster, name: str, proc: subprocess.Popen[str]) -> int:
    """The worker PID of the running task `name` (testbed/preset-sN), from the state API."""
    from ray.util.state import list_tasks

    t_end = time.monotonic() + 120
    while time.monotonic() < t_end and proc.poll() is None:
        try:
            tasks = list_tasks(address=c.dashboard, filters=[("name", "=", name),
                                                             ("state", "=", "RUNNING")])
        except Exception:
            tasks = []
        if tasks and tasks[0].worker_pid:
            return int(tasks[0].worker_pid)
        time.sleep(0.1)
    pytest.fail(f"task {name} never ran: {finish(proc)[1]}")


def attempts(c: Cluster, out: str, name: str, expect: int = 1,
             timeout: float = 30) -> list[tuple[int, str]]:  # fmt: skip
    """Attempt number and state of each attempt of task `name` in the job the driver printed,
    once the state API lists `expect` attempts that have all ended (it hears of a task's end a
    few seconds late, later on a loaded machine), or as it stands after `timeout` s."""
    from ray.util.state import list_tasks

    job = out.split("ray: job ", 1)[1].split(",", 1)[0]
    t_end = time.monotonic() + timeout
    while True:
        tasks = list_tasks(address=c.dashboard, filters=[("name", "=", name), ("job_id", "=", job)])
        found = sorted((t.attempt_number, t.state) for t in tasks)
        ended = all(state in ("FINISHED", "FAILED") for _, state in found)
        if (len(found) >= expect and ended) or time.monotonic() > t_end:
            return found
        time.sleep(0.5)


def wait_for(base: Path, pattern: str, proc: subprocess.Popen[str], text: str = "",
             timeout: float = 120) -> None:  # fmt: skip
    """Until a file matching `pattern` (a glob) exists below `base` (and holds `text`)."""
    t_end = time.monotonic() + timeout
    while not any(text in p.read_text(errors="replace") if text else True
                  for p in base.glob(pattern)):  # fmt: skip
        if time.monotonic() > t_end or proc.poll() is not None:
            pytest.fail(f"{base}/{pattern} never appeared: {finish(proc)[1]}")
        time.sleep(0.02)


@pytest.mark.cluster
def test_cluster_runs_the_grid_and_retries_a_killed_worker(grid: Grid, cluster: Cluster) -> None:
    root = grid.dir / "cluster"
    proc = driver([grid.configs[0], "--root", str(root), "--seeds", "1", "--ray",
                   cluster.address], cluster.env)  # fmt: skip
    pid = running_task(cluster, "tmc/dqfd-s0", proc)
    wait_for(cluster.tmp, "dqfd-ray/runs/*/tmc/dqfd-s0/config.json", proc)  # mid-run
    os.kill(pid, signal.SIGKILL)
    rc, out = finish(proc)
    assert rc == 0, out
    assert "2 node(s), 2 CPUs" in out and "2 runs to do on Ray (127.0.0.2:" in out
    assert "retry tmc dqfd seed 0 on 127.0.0." in out and "attempt 2" in out
    done = [line for line in out.splitlines() if line.startswith("    done  ")]
    assert len(done) == 2
    starts = [line for line in out.splitlines() if "] start " in line]
    assert {s.split(" on ")[1].split()[0] for s in starts} == {"127.0.0.2", "127.0.0.3"}
    assert attempts(cluster, out, "tmc/dqfd-s0", expect=2) == [(0, "FAILED"), (1, "FINISHED")]
    assert_same_runs(grid.local, root, ["tmc/dqfd-s0", "tmc/pdd-dqn-s0"])


@pytest.mark.cluster
def test_killed_run_resumes_from_its_checkpoint_in_storage(grid: Grid, cluster: Cluster) -> None:
    root, storage = grid.dir / "storage-root", grid.dir / "storage"
    proc = driver([grid.configs[0], "--root", str(root), "--presets", "dqfd", "--seeds", "1",
                   "--ray", cluster.address, "--storage", str(storage)], cluster.env)  # fmt: skip
    pid = running_task(cluster, "tmc/dqfd-s0", proc)
    wait_for(storage, "tmc/dqfd-s0/checkpoint.pt", proc)
    os.kill(pid, signal.SIGKILL)
    rc, out = finish(proc)
    assert rc == 0, out
    assert "attempt 2" in out and "resumed from its checkpoint in --storage" in out
    assert attempts(cluster, out, "tmc/dqfd-s0", expect=2) == [(0, "FAILED"), (1, "FINISHED")]
    assert_same_runs(grid.local, root, ["tmc/dqfd-s0"])
    assert (storage / "tmc/dqfd-s0/checkpoint.pt").exists()  # the checkpoint stays in storage
    assert not (root / "tmc/dqfd-s0/checkpoint.pt").exists()


@pytest.mark.cluster
def test_a_run_that_fails_on_its_own_is_reported_once(grid: Grid, cluster: Cluster) -> None:
    # a variant whose config the job refuses (the testbed itself loads: its names are known)
    cfg = grid.testbed("tbad", presets=["bad-lr"], seeds=[0],
                       variants={"bad-lr": {"preset": "dqfd", "lr": -1.0}})  # fmt: skip
    proc = driver([cfg, "--root", str(grid.dir / "bad"), "--ray", cluster.address], cluster.env)
    rc, out = finish(proc)
    assert rc == 1 and "1 run(s) failed" in out
    assert out.count("FAILED tbad bad-lr seed 0: ValueError: invalid config: --lr must be > 0") == 1
    assert "retry" not in out
    assert attempts(cluster, out, "tbad/bad-lr-s0") == [(0, "FAILED")]  # not retried
    assert "--lr must be > 0" in (grid.dir / "bad/tbad/bad-lr-s0.log").read_text()
    assert not (grid.dir / "bad/tbad/bad-lr-s0").exists()


@pytest.mark.cluster
def test_ctrl_c_cancels_keeps_finished_runs_and_the_rerun_resumes(
    grid: Grid, cluster: Cluster
) -> None:
    # imitation (60 pre-training updates) ends long before dqfd (60 + 6,000 steps, 15-30 s:
    # with 1,500 a loaded machine let dqfd finish before the Ctrl-C reached the driver)
    cfg = grid.testbed("tlong", presets=["imitation", "dqfd"], seeds=[0],
                       overrides={**BUDGET, "steps": 6000, "checkpoint_every": 0})  # fmt: skip
    root, storage = grid.dir / "ctrl-c", grid.dir / "ctrl-c-storage"
    args = [cfg, "--root", str(root), "--ray", cluster.address, "--storage", str(storage)]
    proc = driver(args, cluster.env)
    wait_for(root, "tlong/imitation-s0/done.json", proc)
    wait_for(storage, "tlong/dqfd-s0/metrics.csv", proc, text="interact")  # dqfd is training
    proc.send_signal(signal.SIGINT)
    rc, out = finish(proc, timeout=180)
    assert rc == 130, out
    assert "interrupted: cancelling 1 unfinished run(s)" in out
    assert not (root / "tlong/dqfd-s0").exists()
    # the running dqfd run wrote its checkpoint (checkpoint_every 0: only on stop or end)
    assert (storage / "tlong/dqfd-s0/checkpoint.pt").exists(), out
    assert not (storage / "tlong/dqfd-s0/done.json").exists()
    # the cancelled task ended (the state API hears of it within a few seconds)
    states = attempts(cluster, out, "tlong/dqfd-s0")
    assert "RUNNING" not in [s for _, s in states], states
    rc, out = finish(driver(args, cluster.env))
    assert rc == 0, out
    assert "1 runs to do" in out and "resumed from its checkpoint in --storage" in out
    done = json.loads((root / "tlong/dqfd-s0/done.json").read_text())
    assert done["steps"] == 6000 and done["updates"] == 6060
