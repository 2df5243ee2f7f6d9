"""`dqfd train`'s and `dqfd eval`'s work: a new run of a preset or a resumed one, started from
the flags with the demo file's version warnings first, and the lines that report how it ended;
a trained run played and judged against the demonstrator; `--preset`'s help list."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from datasets.inspection import version_lines


def preset_help() -> str:
    """`dqfd train --preset`'s help: the presets of dqfd/config.py."""
    from dqfd.config import PRESETS

    return f"{', '.join(PRESETS)}  [default: dqfd]"


def train_new(
    preset: str | None, out: str | None, device: Any, demos: str | None,
    overrides: dict[str, Any], warn: Callable[[str], None], **kw: Any,
) -> Any:  # fmt: skip
    """Train a new run of `preset` (default dqfd) with the `overrides` into `out` (default
    runs/<preset>-s<seed>); `kw` goes to dqfd.train.train. Returns its TrainResult."""
    from dqfd import train as training
    from dqfd.config import preset as make_preset
    from dqfd.runlog import run_name

    name = preset or "dqfd"
    cfg = make_preset(name, **overrides)
    out = out or f"runs/{run_name(name, cfg.seed)}"
    for line in version_lines(demos if cfg.use_demos else None):
        warn(line)
    return training.train(cfg, out, demos, device=device, preset=name, **kw)


def resume_run(
    resume_dir: str, out: str | None, device: Any, preset: str | None, demos: str | None,
    overrides: dict[str, Any], warn: Callable[[str], None], **kw: Any,
) -> Any:  # fmt: skip
    """Continue the run in `resume_dir`, its refusals (ValueError) first; `kw` goes to
    dqfd.train.resume. Returns its TrainResult."""
    from dqfd import train as training

    if out is not None and Path(out).resolve() != Path(resume_dir).resolve():
        raise ValueError(f"--out {out} and --resume {resume_dir} name different runs")
    meta = training.check_resume(resume_dir, device, preset, demos, overrides)
    for line in version_lines(meta.get("demos") if meta["config"].get("use_demos", True) else None):
        warn(line)
    return training.resume(resume_dir, device=device, preset=preset, demos=demos,
                           options=overrides, **kw)  # fmt: skip


def launch(
    resume_dir: str | None, preset: str | None, out: str | None, device: Any,
    demos: str | None, overrides: dict[str, Any], warn: Callable[[str], None],
    hours: float | None = None, **kw: Any,
) -> Any:  # fmt: skip
    """`dqfd train`'s run: the one in `resume_dir` continued (`resume_run`), else a new one of
    `preset` (`train_new`, planned to end within `hours` when given); `kw` goes to both.
    Returns its TrainResult."""
    if resume_dir is not None:
        return resume_run(resume_dir, out, device, preset, demos, overrides, warn, **kw)
    return train_new(preset, out, device, demos, overrides, warn, hours=hours, **kw)


def result_lines(result: Any) -> list[str]:
    """What a finished (or Ctrl-C'd) run reports on stdout: its verdict, then its last line."""
    n = len(result.returns)
    tail = f", mean return {sum(result.returns) / n:.1f} over {n} episodes" if n else ""
    state = "interrupted" if result.interrupted else "done"
    last = f"{state}: {result.updates} updates, {result.steps} steps{tail}; run in {result.run_dir}"
    return ([] if result.verdict is None else [str(result.verdict)]) + [last]


def interrupted_line(result: Any) -> str:
    """A run stopped by Ctrl-C: where its checkpoint is and how to continue it."""
    from dqfd.runlog import RunFiles

    return (
        f"interrupted: checkpoint of update {result.updates} saved in "
        f"{RunFiles(result.run_dir).checkpoint_path}; continue with dqfd train --resume "
        f"{result.run_dir}"
    )


def evaluate_run(
    checkpoint: str, episodes: int, eps: float | None, video: str | None, seed: int,
    device: str, max_steps: int | None, against: str | None,
    show: Callable[[int, float, int], None],
) -> list[str]:  # fmt: skip
    """`dqfd eval`: play `episodes` games of `checkpoint` (`show` gets each), then judge them
    against the demonstrator (`against`, else the run's own demo file, read before any game is
    played); the lines to print."""
    from datasets.reader import DemoFileError
    from dqfd.device import resolve_device
    from dqfd.evaluate import evaluate, load_network, run_demo_file
    from dqfd.verdict import Verdict, cut_games, demo_scores

    demos = against or run_demo_file(checkpoint)
    scores = None
    if demos is not None and (against is not None or Path(demos).exists()):
        settings = load_network(checkpoint)[2]
        try:
            scores = demo_scores(demos, settings)
        except (ValueError, OSError, DemoFileError) as e:
            if against is None:
                raise
            raise ValueError(f"--against: {e}") from None
    r = evaluate(checkpoint, episodes, eps, video, seed, resolve_device(device), max_steps, show)
    lines = [
        f"{checkpoint}: {episodes} episodes, mean {r.mean:.1f}, std {r.std:.1f}, "
        f"best {r.best:g} (eps {r.eps:g})"
    ]
    if scores is not None:
        lines.append(Verdict(scores, r.scores, cut_games(r.lengths, max_steps)).text())
    elif demos is not None:
        lines.append(f"no verdict: the run's demo file {demos} is missing; give --against FILE")
    if video:
        lines.append(f"video: {video}")
    return lines
