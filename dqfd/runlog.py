"""The run directory: config, metrics (CSV and TensorBoard), learning curve, progress display.

Layout of RUN_DIR:
    config.json      the Config, the environment settings, the demo file, tool versions
    metrics.csv      one row every `log_every` updates: beta, the loss terms J_DQ, J_n, J_E,
                     J_L2 (= ||theta||^2) unweighted and their weighted total, mean |TD|,
                     demo share of minibatches, demo share of the buffer, their ratio, rates
    episodes.csv     one row per finished training episode (return in game points)
    evals.csv        one row per game of each scheduled greedy evaluation (`eval_every`)
    tb/              TensorBoard events of the same numbers
    curve.png        training episode returns and the demo up-sample ratio (paper Figure 1)
    checkpoint.pt    everything needed to resume; model.pt: the online network for eval
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from dqfd.loss import LOSS_TERMS

METRIC_COLUMNS = (
    "phase", "update", "step", "episode", "beta", *(f"loss_{t}" for t in LOSS_TERMS),
    "td_mean", "demo_share", "demo_fraction", "upsample_ratio", "updates_per_s", "steps_per_s",
    "recent_return", "q_mean", "greedy_top_action", "greedy_top_share", "demo_agreement",
)  # fmt: skip
EPISODE_COLUMNS = ("episode", "step", "update", "return", "length")
# position: pre-training updates, then pretrain_updates + interaction steps (the schedule's x)
EVAL_COLUMNS = ("position", "update", "step", "game", "return", "length")


LOCK_NAME = ".dqfd-run.lock"  # held (flock) by the process training in the directory


def run_name(preset: str, seed: int) -> str:
    """The default name of a run's folder: `dqfd train`'s runs/<name>, and the experiments'
    <testbed>/<name> (which the experiment runner resumes by)."""
    return f"{preset}-s{seed}"


class RunFiles:
    """Where each file of a run directory is: the one place their names are spelled.

    For reading a run (experiments, `dqfd eval`); `RunDir` writes one.
    """

    CONFIG, METRICS, EPISODES, EVALS = "config.json", "metrics.csv", "episodes.csv", "evals.csv"
    CHECKPOINT, MODEL, CURVE, TB = "checkpoint.pt", "model.pt", "curve.png", "tb"
    MODEL_BEST = "model-best.pt"  # the network of the best scheduled evaluation

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.config_path = self.path / self.CONFIG
        self.metrics_path = self.path / self.METRICS
        self.episodes_path = self.path / self.EPISODES
        self.evals_path = self.path / self.EVALS
        self.checkpoint_path = self.path / self.CHECKPOINT
        self.model_path = self.path / self.MODEL
        self.model_best_path = self.path / self.MODEL_BEST
        self.curve_path = self.path / self.CURVE
        self.tb_path = self.path / self.TB

    def read_evals(self) -> list[dict[str, str]]:
        """The rows of evals.csv (none when there is no such file)."""
        return read_csv(self.evals_path)


class RunDir(RunFiles):
    """Files of one training run. `resume=False` refuses a directory that holds a run or
    anything else (a folder of the user's is never written into); a run is written by one
    process at a time (`lock`, taken by `write_config` or a resume)."""

    def __init__(self, path: str | os.PathLike, resume: bool = False):
        super().__init__(path)
        self.resume = resume
        self._tb: Any = None
        self._lock_fd: int | None = None
        if resume:
            if not self.config_path.exists():
                raise ValueError(f"{self.path}: not a run directory (no config.json)")
            self.lock()  # first: a run another process is training has no checkpoint yet
            if not self.checkpoint_path.exists():
                self.unlock()
                raise ValueError(f"{self.path}: no checkpoint.pt to resume from")
        elif self.config_path.exists():
            raise ValueError(
                f"{self.path}: already holds a run; continue it with --resume {self.path} "
                "or choose another --out"
            )
        elif self.path.exists() and not self.path.is_dir():
            raise ValueError(f"{self.path}: not a directory; choose another --out")
        elif self.path.exists() and (others := sorted(
            q.name for q in self.path.iterdir() if q.name != LOCK_NAME
        )):  # fmt: skip
            shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
            raise ValueError(
                f"{self.path}: holds files ({shown}) and is not a run directory (no "
                "config.json); choose a new or empty --out"
            )

    def lock(self) -> None:
        """Hold the directory's lock (an flock, which the kernel releases if the process dies);
        ValueError if another live process holds it, or, for a new run, if a run appeared."""
        import fcntl

        if self._lock_fd is not None:
            return
        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise ValueError(
                f"{self.path}: another process (pid {pid}) is training in it; wait for it to "
                "end or choose another --out"
            ) from None
        if not self.resume and self.config_path.exists():  # a run that finished meanwhile
            os.close(fd)
            raise ValueError(f"{self.path}: already holds a run; choose another --out")
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._lock_fd = fd

    def unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    # --- config ----------------------------------------------------------------------------
    def write_config(self, meta: dict[str, Any]) -> None:
        self.lock()
        tmp = self.config_path.with_suffix(".json.tmp")
        with _named(self.config_path, tmp):
            tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, self.config_path)

    def read_config(self) -> dict[str, Any]:
        try:
            return json.loads(self.config_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{self.config_path}: not valid JSON: {e}") from e

    # --- metrics ---------------------------------------------------------------------------
    def open_logs(
        self,
        purge_update: int | None = None,
        purge_step: int | None = None,
        purge_eval: int | None = None,
    ) -> None:
        """Start writing; on resume, drop rows written after the checkpoint being resumed
        (evaluations after position `purge_eval`, the last one the checkpoint knows)."""
        if purge_update is not None:
            _truncate_csv(self.metrics_path, lambda r: int(r["update"]) <= purge_update)
        if purge_step is not None:
            _truncate_csv(self.episodes_path, lambda r: int(r["step"]) <= purge_step)
        if purge_eval is not None:
            _truncate_csv(self.evals_path, lambda r: int(r["position"]) <= purge_eval)
        for path, columns in ((self.metrics_path, METRIC_COLUMNS),
                              (self.episodes_path, EPISODE_COLUMNS),
                              (self.evals_path, EVAL_COLUMNS)):  # fmt: skip
            if not path.exists():  # the header, so every file exists from the start
                with path.open("w", newline="") as f:
                    csv.writer(f).writerow(columns)
        from torch.utils.tensorboard import SummaryWriter

        self._tb = SummaryWriter(str(self.tb_path), purge_step=purge_update)

    def log_metrics(self, row: dict[str, Any]) -> None:
        _append_csv(self.metrics_path, METRIC_COLUMNS, row)
        if self._tb is not None:
            x = int(row["update"])
            for k, v in row.items():
                if k not in ("phase", "update") and isinstance(v, (int, float)) and v == v:
                    self._tb.add_scalar(f"train/{k}", v, x)

    def log_episode(self, row: dict[str, Any]) -> None:
        _append_csv(self.episodes_path, EPISODE_COLUMNS, row)
        if self._tb is not None:
            self._tb.add_scalar("episode/return", row["return"], int(row["step"]))
            self._tb.add_scalar("episode/length", row["length"], int(row["step"]))

    def log_eval(self, rows: list[dict[str, Any]]) -> None:
        """The games of one scheduled evaluation (EVAL_COLUMNS each)."""
        for row in rows:
            _append_csv(self.evals_path, EVAL_COLUMNS, row)
        if self._tb is not None and rows:
            mean = sum(float(r["return"]) for r in rows) / len(rows)
            self._tb.add_scalar("eval/mean_return", mean, int(rows[0]["position"]))

    def flush(self) -> None:
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        """Close the event files and release the lock (safe to call again)."""
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        self.unlock()

    # --- learning curve --------------------------------------------------------------------
    def plot(self, title: str = "", band: tuple[float, float, float] | None = None) -> Path:
        """Write curve.png: episode returns and the scheduled evaluations' means over env
        steps, with the demonstrator's worst-best `band` and mean; and the demo up-sample
        ratio."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        episodes = read_csv(self.episodes_path)
        metrics = [r for r in read_csv(self.metrics_path) if r["phase"] == "interact"]
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
        if episodes:
            steps = [int(r["step"]) for r in episodes]
            rets = [float(r["return"]) for r in episodes]
            ax1.plot(steps, rets, ".", alpha=0.4, label="episode")
            k = max(1, min(10, len(rets)))
            mean = [sum(rets[max(0, i - k + 1) : i + 1]) / len(rets[max(0, i - k + 1) : i + 1])
                    for i in range(len(rets))]  # fmt: skip
            ax1.plot(steps, mean, "-", label=f"mean of last {k}")
        evals: dict[int, list[float]] = {}
        for r in self.read_evals():
            evals.setdefault(int(r["step"]), []).append(float(r["return"]))
        if evals:
            xs = sorted(evals)
            ax1.plot(xs, [sum(evals[x]) / len(evals[x]) for x in xs], "o-", color="C3",
                     label="greedy evaluation (mean)")  # fmt: skip
        if band is not None:
            ax1.axhspan(band[0], band[2], color="C2", alpha=0.15, label="demonstrator worst-best")
            ax1.axhline(band[1], color="C2", lw=1, label="demonstrator mean")
        if episodes or evals or band is not None:
            ax1.legend(fontsize=8)
        if not episodes and not evals:
            ax1.text(0.5, 0.5, "no finished training episode yet", ha="center",
                     transform=ax1.transAxes)  # fmt: skip
        ax1.set(xlabel="environment step", ylabel="return (game points)")
        ratio = [(int(r["step"]), float(r["upsample_ratio"])) for r in metrics
                 if r["upsample_ratio"] not in ("", "nan")]  # fmt: skip
        if ratio:
            ax2.plot(*zip(*ratio, strict=True), "-")
        ax2.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax2.set(xlabel="environment step", ylabel="demo up-sample ratio")
        ax1.set_title(title)
        ax2.set_title("demo share of minibatches / demo share of buffer")
        fig.tight_layout()
        tmp = self.curve_path.with_name("curve.tmp.png")
        fig.savefig(tmp, dpi=80)
        plt.close(fig)
        os.replace(tmp, self.curve_path)
        return self.curve_path


@contextlib.contextmanager
def _named(path: Path, tmp: Path | None = None) -> Iterator[None]:
    """An OSError of a write to `path` (through `tmp`, removed then) names `path` (a full disk
    says ENOSPC without a file name)."""
    try:
        yield
    except OSError as e:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        if e.filename is None:
            raise OSError(e.errno, e.strerror, str(path)) from None
        raise


def _append_csv(path: Path, columns: tuple[str, ...], row: dict[str, Any]) -> None:
    """Append `row` under the file's own header (a run begun before a column was added keeps
    its columns), or under `columns` in a new file."""
    new = not path.exists()
    if not new:
        with path.open(newline="") as f:
            header = next(csv.reader(f), None)
        if header:
            row = {k: v for k, v in row.items() if k in header}
            columns = tuple(header)
    with _named(path), path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="raise")
        if new:
            w.writeheader()
        w.writerow({k: _fmt(row.get(k, "")) for k in columns})


def _fmt(v: Any) -> Any:
    return f"{v:.6g}" if isinstance(v, float) else v


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a run's CSV file (none if it does not exist)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _truncate_csv(path: Path, keep: Any) -> None:
    rows = read_csv(path)
    if not rows:
        return
    kept = [r for r in rows if keep(r)]
    if len(kept) == len(rows):
        return
    tmp = path.with_suffix(".csv.tmp")
    with _named(path, tmp), tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(kept)
    os.replace(tmp, path)


def _duration(seconds: float) -> str:
    """95 -> '1m35s', 7300 -> '2h01m'."""
    s = int(seconds)
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 60}m{s % 60:02d}s"


class ProgressDisplay:
    """A one-line live display: phase, updates or steps done of the total, rate, losses, return.

    Disabled (`enabled=False`) it prints nothing; the run directory has the same numbers.
    """

    def __init__(self, enabled: bool = True, console: Any = None):
        self.enabled = enabled
        self._progress: Any = None
        self._task: Any = None
        self._phase = ""
        self._t0 = time.monotonic()
        self._n0 = 0
        if enabled:
            from rich.console import Console

            self.console = console or Console(stderr=True)
        else:
            self.console = None

    def start(self) -> None:
        if not self.enabled:
            return
        from rich.progress import BarColumn, Progress, TextColumn

        self._progress = Progress(
            BarColumn(bar_width=10),
            TextColumn("{task.fields[line]}"),
            console=self.console,
            transient=False,
            refresh_per_second=4,
        )
        self._progress.start()

    def update(self, phase: str, done: int, total: int, unit: str, info: str) -> None:
        if not self.enabled or self._progress is None:
            return
        now = time.monotonic()
        if phase != self._phase:
            self._phase = phase
            self._t0, self._n0 = now, done
            self._task = self._progress.add_task(phase, total=total, phase=phase, line="")
        dt = now - self._t0
        rate = (done - self._n0) / dt if dt > 0.5 else 0.0
        speed = f" {rate:.1f}/s" if rate > 0 else ""
        left = f", {_duration((total - done) / rate)} left" if rate > 0 and total > done else ""
        line = f"{phase} {done}/{total} {unit}{speed}{left}  {info}"
        self._progress.update(self._task, completed=done, line=line)

    def print(self, text: str) -> None:
        if self.enabled and self.console is not None:
            self.console.print(text, highlight=False, markup=False)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
