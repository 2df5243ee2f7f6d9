"""`dqfd`: record demonstrations, inspect demo files, train DQfD on them.

Each subcommand is a thin layer: parse options, call the package that does the work, and
turn every expected failure into one line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Callable, Iterator
from typing import Any

import click

# Exceptions that mean "bad input": reported as one line, never as a traceback.
EXPECTED_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    KeyError,
)


INTERRUPTED = 130  # the exit status of a command stopped by Ctrl-C, as shells report it
TERMINATED = 143  # and by SIGTERM (128 + 15), for the commands that catch it


def _quiet_broken_pipe() -> None:
    """The reader of stdout went away (`dqfd inspect FILE | head`): stop quietly, exit 0."""
    import os
    import sys

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the final flush at exit does not fail too
    except (OSError, ValueError):
        pass
    raise SystemExit(0)


def one_line_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Report expected failures as `Error: <message>` and exit 1, without a traceback."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        import sys

        from datasets.reader import DemoFileError

        try:
            try:
                return fn(*args, **kwargs)
            finally:
                sys.stdout.flush()  # a closed pipe fails here rather than at exit
        except click.ClickException:
            raise
        except BrokenPipeError:
            _quiet_broken_pipe()
        except (DemoFileError, *EXPECTED_ERRORS) as e:
            from datasets.text import escape_controls

            message = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise click.ClickException(escape_controls(message)) from None

    return wrapper


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is (as Ctrl-C is), so that its clean-up runs."""


_PENDING: list[BaseException] = []  # a signal's exception, kept until it has been raised


def raise_pending() -> None:
    """Raise the Ctrl-C or SIGTERM received inside `_sigterm_interrupts` again: called at safe
    points (a command's per-episode progress), since an exception raised while Python runs a
    weakref or h5py callback is swallowed there (and not printed: `_sigterm_interrupts` hides
    a swallowed one, which this raises)."""
    if _PENDING:
        raise _PENDING[0]


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """While inside, SIGTERM raises Terminated (and Ctrl-C KeyboardInterrupt) in the main
    thread instead of ending the process at once (which would leave a temporary output
    behind); `raise_pending` raises it again where it may have been swallowed."""
    import signal
    import sys
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_signal(signum: int, frame: Any) -> None:
        e = Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()
        _PENDING.append(e)
        raise e

    def quiet_swallowed(unraisable: Any) -> None:  # raised again by raise_pending
        if not (_PENDING and isinstance(unraisable.exc_value, KeyboardInterrupt)):
            previous_hook(unraisable)

    previous = {n: signal.signal(n, raise_signal) for n in (signal.SIGTERM, signal.SIGINT)}
    previous_hook, sys.unraisablehook = sys.unraisablehook, quiet_swallowed
    try:
        yield
    finally:
        for n, handler in previous.items():
            signal.signal(n, handler)
        sys.unraisablehook = previous_hook
        _PENDING.clear()


def interrupt_exits(
    saved: Callable[[dict[str, Any]], str], sigterm: bool = False
) -> Callable[..., Any]:
    """On Ctrl-C, print what `saved(kwargs)` says was kept and exit 130 (no traceback); with
    `sigterm`, SIGTERM does the same and exits 143 (128 + its number), as shells report it."""

    def decorate(fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                try:
                    with _sigterm_interrupts() if sigterm else contextlib.nullcontext():
                        return fn(*args, **kwargs)
                except SystemError as e:  # raised in an h5py callback, it comes wrapped
                    cause = e.__cause__ or e.__context__
                    if not isinstance(cause, KeyboardInterrupt):
                        raise
                    raise cause from None
            except KeyboardInterrupt as e:
                term = isinstance(e, Terminated)
                click.echo(f"{'terminated' if term else 'interrupted'}: {saved(kwargs)}", err=True)
                raise SystemExit(TERMINATED if term else INTERRUPTED) from None

        return wrapper

    return decorate


def _console(**kwargs: Any) -> Any:
    """A rich Console whose closed pipe raises BrokenPipeError (rich itself exits 1)."""
    from rich.console import Console

    class PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            self.quiet = True
            raise BrokenPipeError

    return PipeConsole(**kwargs)


class FiniteRange(click.ParamType):
    """A float from `lo` to `hi` (inclusive); NaN and infinity are refused, naming the flag."""

    name = "float"

    def __init__(self, lo: float, hi: float, what: str):
        self.lo, self.hi, self.what = lo, hi, what

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        import math

        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x) or not self.lo <= x <= self.hi:
            self.fail(f"{value} is not {self.what}", param, ctx)
        return x


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask; all cores where unknown)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def auto_threads() -> int:
    """`--threads auto`: the cores this process may use that other processes are not using
    (its affinity, less the share of the 1-minute load average that falls on them), at least
    1. On 2 cores with a load average of about 8, 2 threads ran a pre-training update 10-20x
    slower than 1 thread did (threads that wait for each other at every operation, one of them
    off its core)."""
    import os

    cores = usable_cores()
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # not available: take the cores as free
        return cores
    busy = load / (os.cpu_count() or cores)  # the share of every core others keep busy
    return max(1, min(cores, round(cores * (1 - busy))))


class Threads(click.ParamType):
    """`auto` (kept as the string, resolved by the command) or a whole number >= 1."""

    name = "auto|N"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> int | str:
        if isinstance(value, int) or value == "auto":
            n = value
        else:
            try:
                n = int(str(value))
            except ValueError:
                self.fail(f"{value!r} is not 'auto' or a whole number of threads", param, ctx)
        if n != "auto" and n < 1:
            self.fail(f"{value} is not 'auto' or a number of threads >= 1", param, ctx)
        return n


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="dqfd")
def main() -> None:
    """Record Atari play, inspect demo files, and train DQfD on them."""


# --- inspect -------------------------------------------------------------------------------
@contextlib.contextmanager
def _json_on_failure(path: str, as_json: bool) -> Iterator[None]:
    """With --json, a file that cannot be read still gives one JSON object on stdout (ok false,
    the error, and a validation report with that one problem); the error line goes to stderr
    and the exit status is non-zero as without --json."""
    import json

    from datasets.reader import DemoFileError

    try:
        yield
    except (DemoFileError, click.ClickException, *EXPECTED_ERRORS) as e:
        if as_json:
            text = e.format_message() if isinstance(e, click.ClickException) else str(e)
            line = text.splitlines()[0] if text else type(e).__name__
            problem = {"file": path, "episode": None, "field": "file", "message": line,
                       "severity": "error"}  # fmt: skip
            doc = {"file": path, "ok": False, "error": line,
                   "validation": {"file": path, "ok": False, "problems": [problem]}}  # fmt: skip
            click.echo(json.dumps(doc, indent=2))
        raise


def _same_file(a: str, b: str) -> bool:
    import os

    return os.path.exists(a) and os.path.exists(b) and os.path.samefile(a, b)


def _rate(r: dict[str, Any]) -> str:
    """An episode's achieved rate against its target, e.g. "14.9/15 steps/s", and "slow" under
    90% of the target; empty for episodes that did not record it."""
    achieved, target = r.get("achieved_steps_per_second"), r.get("steps_per_second")
    if achieved is None:
        return ""
    if target is None:
        return f"{achieved:.3g} steps/s"
    return f"{achieved:.3g}/{target:g} steps/s" + (" slow" if r.get("slow") else "")


def _episode_table(rows: list[dict[str, Any]]) -> Any:
    """The episode table as one rich Text: plain columns (a rich Table costs ~1 ms a row, 5 s
    for 5,000 episodes), the file's text never read as markup, invalid episodes in red."""
    from rich.text import Text

    def num(x: float | None, fmt: str = "{:g}") -> str:
        return "-" if x is None else fmt.format(x)

    heads = ["id", "game", "source", "steps", "score", "duration", "ended", "valid"]
    right = {"id", "steps", "score", "duration"}
    cells = [
        [str(r["id"]), r["game"], r["source"], str(r["steps"]), num(r["score"]),
         num(r["duration_s"], "{:.1f}s"), r["end_reason"], "yes" if r["valid"] else "no"]
        for r in rows
    ]  # fmt: skip
    rates = [_rate(r) for r in rows]
    if any(rates):
        heads.append("rate")
        for row, rate in zip(cells, rates, strict=True):
            row.append(rate)
    widths = [max([len(h), *(len(c[k]) for c in cells)]) for k, h in enumerate(heads)]

    def line(values: list[str]) -> str:
        cols = zip(values, widths, heads, strict=True)
        return "  ".join(v.rjust(w) if h in right else v.ljust(w) for v, w, h in cols).rstrip()

    text = Text()
    text.append(line(heads) + "\n", style="bold")
    text.append("  ".join("-" * w for w in widths) + "\n")
    valid_at = sum(widths[:7]) + 2 * 7  # where the valid column starts
    for row, r in zip(cells, rows, strict=True):
        start = len(text)
        text.append(line(row) + "\n")
        if not r["valid"]:
            text.stylize("red", start + valid_at, start + valid_at + 2)
    text.rstrip()
    return text


def _print_inspection(
    summary: dict[str, Any],
    report: Any,
    replays: list[Any] | None,
    console: Any,
    quick: bool,
    episodes: list[dict[str, Any]] | None = None,
) -> None:
    """Render `inspect`'s findings with rich: episodes, totals, actions, rewards, checks.
    `episodes`: the rows as the table shows them (control characters escaped, not markup)."""
    from rich import box
    from rich.table import Table

    def num(x: float | None, fmt: str = "{:g}") -> str:
        return "-" if x is None else fmt.format(x)

    made = [
        f"{name} {summary[key]}"
        for name, key in (("ale-py", "ale_version"), ("gymnasium", "gymnasium_version"),
                          ("OpenCV", "opencv_version"))  # fmt: skip
        if summary.get(key)
    ]
    head = (
        f"[bold]{summary['file']}[/]: {summary['game']} ({summary['format']} "
        f"v{summary['format_version']}, {', '.join([str(summary['created_by']), *made])})"
    )
    console.print(head, highlight=False)
    console.print(_episode_table(summary["episodes"] if episodes is None else episodes),
                  soft_wrap=True)  # fmt: skip
    t, rw = summary["totals"], summary["rewards"]
    mean = rw["per_episode_score"]["mean"]
    console.print(
        f"Totals: {t['episodes']} episodes ({t['valid_episodes']} valid), {t['steps']} steps, "
        f"score {num(t['score'])} (mean {num(mean, '{:.2f}')} per episode), "
        f"{num(t['duration_s'], '{:.1f}')} s played",
        highlight=False,
    )
    actions = Table(title="Actions", box=box.SIMPLE_HEAD, pad_edge=False, title_justify="left")
    for col in ("id", "action", "steps", "share", ""):
        actions.add_column(col, justify="left" if col in ("action", "") else "right")
    top = max((a["fraction"] for a in summary["actions"]), default=0.0) or 1.0
    for a in summary["actions"]:
        bar = "#" * round(20 * a["fraction"] / top)
        actions.add_row(str(a["id"]), a["name"], str(a["count"]), f"{a['fraction']:.1%}", bar)
    console.print(actions)
    ps, pe = rw["per_step"], rw["per_episode_score"]
    values = ", ".join(f"{num(v['value'])} x{v['count']}" for v in rw["values"])
    console.print(
        f"Rewards per step: {rw['steps']} steps, {rw['positive']} positive, "
        f"{rw['negative']} negative, {rw['zero']} zero; mean {num(ps['mean'], '{:.4g}')}, "
        f"std {num(ps['std'], '{:.4g}')}, min {num(ps['min'])}, max {num(ps['max'])}\n"
        f"Reward values: {values or '-'}\n"
        f"Episode scores: mean {num(pe['mean'], '{:.4g}')}, std {num(pe['std'], '{:.4g}')}, "
        f"min {num(pe['min'])}, median {num(pe['median'])}, max {num(pe['max'])}",
        highlight=False,
    )
    n_err, n_warn = len(report.errors), len(report.warnings)
    console.print(
        "Validation: [green]OK[/]"
        if report.ok
        else f"Validation: [red]{n_err} problem{'s' * (n_err != 1)}[/] (listed on stderr)",
        f"({n_warn} warning{'s' * (n_warn != 1)})" if n_warn else "",
    )
    if summary["checksums"]:
        line = "Checksums: Fletcher-32 on every chunk; " + (
            "the frames were not read (--quick)" if quick else "every chunk was read and checked"
        )
    else:
        line = (
            f"Checksums: none (format version {summary['format_version']}): damage that still "
            "decompresses cannot be detected" + ("; frames not read (--quick)" if quick else "")
        )
    console.print(line, highlight=False)
    from datasets.summary import digest_line

    console.print(digest_line(summary, quick), highlight=False)
    if replays is not None:
        bad = [r for r in replays if r.ok is False]
        skipped = [r for r in replays if r.ok is None]
        if not bad:
            matched = len(replays) - len(skipped)
            console.print(f"Replay check: [green]OK[/], {matched} episodes match")
        for r in bad:
            console.print(f"Replay check: [red]{r}[/]", highlight=False)
        for r in skipped:
            console.print(f"Replay check: {r}", highlight=False)


@main.command()
@click.argument("path", type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
@click.option("--replay", is_flag=True, help="Re-run every episode from its seed and compare.")
@click.option("--plot", type=click.Path(dir_okay=False, path_type=str), help="Write a PNG.")
@click.option(
    "--video",
    type=click.Path(dir_okay=False, path_type=str),
    help="Write episode --episode as .gif or .mp4.",
)
@click.option("--episode", type=click.IntRange(min=0), default=None, help="Episode id for --video.")
@click.option(
    "--fps",
    type=FiniteRange(0.1, 240.0, "a frame rate from 0.1 to 240"),
    default=None,
    help="Video frame rate (default: real time).",
)
@click.option(
    "--quick",
    is_flag=True,
    help="Skip the frames (a version 4 file: checked from its episode index, with its actions "
    "and rewards read).",
)
@click.option("--frames", is_flag=True, hidden=True, help="The default now; kept for old scripts.")
@interrupt_exits(lambda kw: f"{kw['path']} is unchanged; no half-written --plot or --video is "
                 "kept", sigterm=True)  # fmt: skip
@one_line_errors
def inspect(
    path: str,
    as_json: bool,
    replay: bool,
    plot: str | None,
    video: str | None,
    episode: int | None,
    fps: float | None,
    quick: bool,
    frames: bool,
) -> None:
    """Validate and summarize a demo file: episodes, totals, actions, rewards.

    Reads every chunk of every episode, which verifies the checksums of a version 2 file
    (--quick skips the frames, and checks a version 4 file from its episode index). Exits 1
    when the file is invalid or the replay check finds a difference; problems are listed on
    stderr, one line each.
    """
    import json
    import sys

    from datasets.provenance import version_warnings
    from datasets.reader import DemoFile
    from datasets.replay_check import replay_check
    from datasets.summary import summarize
    from datasets.validate import validate

    if quick and frames:
        raise click.UsageError("--quick and --frames contradict each other")
    if video is not None and episode is None:
        raise click.UsageError("--video needs --episode N")
    if episode is not None and video is None:
        raise click.UsageError("--episode goes with --video FILE")
    if video is not None:
        from datasets.media import VIDEO_SUFFIXES

        if not video.lower().endswith(VIDEO_SUFFIXES):
            raise click.UsageError(f"--video {video}: must end in .gif or .mp4")
    for out in (plot, video):
        if out is not None and _same_file(out, path):
            raise click.UsageError(f"{out} is the demo file itself; choose another output")
    if plot is not None:
        _check_path("--plot", plot, "plot")
    if video is not None:
        from datasets.media import check_video_path

        try:  # a folder that cannot be written fails now, not after the work
            check_video_path(video)
        except ValueError as e:
            raise click.ClickException(f"--video {_shown(str(e))}") from None

    err = _console(stderr=True, highlight=False)
    with _json_on_failure(path, as_json), DemoFile(path, strict=False) as demos:
        drift = version_warnings(path, demos.attrs, demos.settings)
        if demos.writer_pid is not None:
            who = f"pid {demos.writer_pid}" if demos.writer_pid > 0 else "another process"
            drift.append(f"{path}: {who} is recording into this file; shown are the episodes "
                         "it had finished writing")  # fmt: skip
        for line in drift:
            click.echo(f"Warning: {line}", err=True)
        report = validate(demos, frames=not quick, quick=quick)
        summary = summarize(demos, report)
        replays = None
        if replay and report.ok:
            from rich.progress import Progress

            with Progress(console=err, transient=True) as bar:
                task = bar.add_task("replaying", total=summary["totals"]["steps"])
                replays = replay_check(demos, progress=lambda k: bar.advance(task, k))
        outputs: dict[str, Any] = {}
        if report.ok and plot is not None:
            from datasets.media import plot_summary

            outputs["plot"] = str(plot_summary(summary, plot))
        if report.ok and video is not None:
            from datasets.media import write_video

            ids = [e.index for e in demos.episodes]
            if episode not in ids:
                raise click.UsageError(
                    f"--episode {episode}: {path}: no episode {episode} (ids {ids[0]}..{ids[-1]})"
                    if ids
                    else f"--episode {episode}: {path}: the file has no episodes"
                )
            written, count = write_video(demos, ids.index(episode), video, fps=fps)
            outputs["video"] = {"path": str(written), "episode": episode, "frames": count}

    if as_json:
        doc = {
            **summary,
            "validation": report.to_dict(),
            "version_warnings": drift,
            "replay": None if replays is None else [r.to_dict() for r in replays],
            "outputs": outputs,
        }
        click.echo(json.dumps(doc, indent=2))
    else:
        from rich.markup import escape

        from datasets.summary import for_display

        shown = for_display(summary, escape)  # the file's text: no terminal escapes, no markup
        rows = for_display(summary["episodes"])  # the table's: printed as text, not markup
        _print_inspection(shown, report, replays, _console(highlight=False), quick, rows)
        for key, value in outputs.items():
            where = (
                value if isinstance(value, str) else f"{value['path']} ({value['frames']} frames)"
            )
            click.echo(f"Wrote {key}: {where}")
    for p in report.problems:
        click.echo(f"{'Error' if p.severity == 'error' else 'Warning'}: {p}", err=True)
    if not report.ok:
        skipped = [
            name
            for name, asked in (("--replay", replay), ("--plot", plot), ("--video", video))
            if asked
        ]
        if skipped:
            click.echo(f"Error: {path}: invalid file; skipped {', '.join(skipped)}", err=True)
    if not report.ok or (replays is not None and any(r.ok is False for r in replays)):
        sys.exit(1)


# --- record --------------------------------------------------------------------------------
# --seed of record, eval and watch: the games' reset seeds start there (record: episode k gets
# seed + k, far inside the file's int64); the training seed is bounded by config.TRAIN_SEED_MAX
RESET_SEED_MAX = 2**32 - 1
MAX_MINUTES = round((2**31 - 1) / 3600)  # ALE counts frames in an int32 (60 frames/s)


class _RecordCommand(click.Command):
    """`record` with the key maps appended to its help (read lazily, no pygame at start-up)."""

    def format_epilog(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        from recorder.keys import help_text

        formatter.write_paragraph()
        for line in help_text().splitlines():
            formatter.write(f"  {line}\n")


def _check_out(out: str, settings: Any) -> None:
    """Refuse, before anything is played, an --out that could not take the recording."""
    from datasets.preflight import check_output

    problem = check_output(out, settings)
    if problem is not None:
        raise click.ClickException(f"--out {_shown(out)}: {problem}")


def _load_checkpoint_policy(path: str, settings: Any) -> Any:
    try:
        from dqfd.evaluate import load_policy
    except ImportError:
        raise click.ClickException(
            "checkpoint policies need the trainer (dqfd/evaluate.py)"
        ) from None
    return load_policy(path, settings)


@main.command(cls=_RecordCommand)
@click.option("--game", default="hero", show_default=True, help="ALE game or gymnasium id.")
@click.option("--out", default="demos.h5", show_default=True, help="Demo file (appended to).")
@click.option(
    "--episodes",
    type=click.IntRange(min=1),
    help="Stop after N saved episodes (with --play-minutes: at most N).",
)
@click.option(
    "--play-minutes",
    type=FiniteRange(1 / 3600, 1e6, "a number of minutes from 1/3600 to 1e6"),
    help="Headless: keep recording whole episodes until they sum to M emulator minutes "
    "(15 steps/s; each episode still ends at game over or --max-minutes).",
)
@click.option(
    "--max-minutes",
    type=FiniteRange(1 / 3600, MAX_MINUTES, f"a number of minutes from 1/3600 to {MAX_MINUTES:g}"),
    default=20.0,
    show_default=True,
    help="Episode time limit in emulator minutes (truncation 'time_limit').",
)
@click.option(
    "--speed",
    type=FiniteRange(0.01, 100.0, "a speed from 0.01 to 100"),
    help="Game speed multiplier, stored with each episode. 1 is a game's own rate (Atari: real "
    "time, 60 frames/s = 15 steps/s). Default: 1, but keyboard play of classic control is "
    "slowed so that a person can react: CartPole-v1 0.2 (10 steps/s), Acrobot-v1 1/3 (5), "
    "MountainCar-v0 1 (30), LunarLander-v3 0.5 (25); the reasons are listed below.",
)
@click.option(
    "--zoom",
    type=click.IntRange(min=1),
    help="Window scale. Default: the largest that fits the screen (the window can be resized).",
)
@click.option(
    "--seed",
    type=click.IntRange(0, RESET_SEED_MAX),
    help="Reset seed of the first episode (then +1 each).",
)
@click.option("--rgb/--no-rgb", default=False, help="Also store the full-resolution screen.")
@click.option(
    "--policy",
    help="Record a policy instead of the keyboard: random, scripted:<name> (boxing, "
    "breakout, cartpole, freeway, mountaincar, pong), human:<game>[:novice|average|expert] "
    "(a simulated person; games boxing, breakout, freeway, pong; default average), or a "
    "checkpoint.",
)
@click.option("--headless", is_flag=True, help="No window, full speed (needs --policy).")
@interrupt_exits(lambda kw: f"every episode finished before Ctrl-C is saved in {kw['out']}")
@one_line_errors
def record(
    game: str,
    out: str,
    episodes: int | None,
    play_minutes: float | None,
    max_minutes: float,
    speed: float | None,
    zoom: int | None,
    seed: int | None,
    rgb: bool,
    policy: str | None,
    headless: bool,
) -> None:
    """Record people playing from the keyboard, or a policy with --policy."""
    import secrets

    if headless and policy is None:
        raise click.UsageError("--headless needs --policy (nobody can play without a window)")
    if play_minutes is not None and not headless:
        raise click.UsageError("--play-minutes needs --headless (a window records until closed)")
    if not headless:
        from recorder.display import NoDisplayError, open_video

        try:
            open_video()  # first: with no screen, say so before anything is loaded
        except NoDisplayError as e:
            raise click.ClickException(str(e)) from None

    from gymnasium import error as gym_error

    from datasets.env import FRAMES_PER_SECOND, make_env, settings_for

    frames = int(round(max_minutes * 60 * FRAMES_PER_SECOND))
    settings = settings_for(game, max_episode_frames=frames)
    _check_out(out, settings)
    if settings.kind == "gym":
        try:
            make_env(settings).close()  # a missing optional dependency (Box2D) shows up here
        except gym_error.DependencyNotInstalled as e:
            raise click.ClickException(f"{settings.game}: {e}") from None
    seed = secrets.randbelow(2**31) if seed is None else seed
    if headless:
        from recorder.headless import record_policy, resolve_policy

        factory, source = resolve_policy(policy, settings, seed, _load_checkpoint_policy)
        env = make_env(settings, keep_rgb=rgb)
        try:
            results = record_policy(
                settings, factory(env), out, env, episodes or (None if play_minutes else 1),
                source, seed, rgb, echo=click.echo, play_minutes=play_minutes,
            )  # fmt: skip
        except KeyboardInterrupt:  # every episode finished before this one is already saved
            click.echo(f"interrupted; the episodes finished so far are in {out}", err=True)
            raise SystemExit(INTERRUPTED) from None
        scores = [s for _, s, _ in results]
        steps = sum(n for n, _, _ in results)
        click.echo(
            f"mean score {sum(scores) / len(scores):g} over {len(scores)} episode(s), "
            f"{steps} steps ({steps * settings.frame_skip / 60 / FRAMES_PER_SECOND:.1f} min)"
        )
        return

    import pygame

    from recorder.play import HUMAN_SOURCE, KeyboardRecorder

    factory, source = None, HUMAN_SOURCE
    if policy is not None:
        from recorder.headless import resolve_policy

        factory, source = resolve_policy(policy, settings, seed, _load_checkpoint_policy)
    rec = KeyboardRecorder(
        settings, out, episodes=episodes, speed=speed, zoom=zoom, keep_rgb=rgb, seed=seed,
        policy=factory, source=source, echo=click.echo, start_screen=factory is None,
    )  # fmt: skip
    try:
        result = rec.run()
    except pygame.error as e:
        raise click.ClickException(
            f"cannot open the game window ({e}); record a policy with --headless instead"
        ) from None
    click.echo(
        f"{len(result.saved)} episode(s) saved to {out}"
        + (f", {result.discarded} discarded" if result.discarded else "")
    )


# --- train / eval --------------------------------------------------------------------------
def _config_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """One flag per Config field (`--lambda-nstep`, `--dueling/--no-dueling`, ...), unset
    by default so that a preset's values stay unless a flag is given."""
    import dataclasses
    import math

    from dqfd.config import FIELD_TYPES, Config, field_help

    defaults, helps = Config(), field_help()
    for f in reversed(dataclasses.fields(Config)):
        flag = "--" + f.name.replace("_", "-")
        kind = FIELD_TYPES[f.name]
        help_text = f"{helps.get(f.name, '')}  [dqfd default: {getattr(defaults, f.name)!r}]"
        if kind is bool:
            decl = f"{flag}/--no-{f.name.replace('_', '-')}"
            fn = click.option(decl, f.name, default=None, help=help_text)(fn)
        else:
            finite = FiniteRange(-math.inf, math.inf, "a finite number")
            ptype = finite if kind is float else kind
            fn = click.option(flag, f.name, type=ptype, default=None, help=help_text)(fn)
    return fn


def _budget(
    hours: float | None, minutes: float | None, resume_dir: str | None, overrides: dict[str, Any]
) -> float | None:
    """The --hours / --minutes budget in hours (None: a fixed schedule), its conflicts refused."""
    if hours is not None and minutes is not None:
        raise click.ClickException("--hours and --minutes both give the budget: give one")
    given = "--hours" if hours is not None else "--minutes"
    budget = hours if hours is not None else None if minutes is None else minutes / 60
    if budget is None:
        return None
    if budget <= 0:
        raise click.BadParameter("must be more than 0", param_hint=f"'{given}'")
    if resume_dir is not None:
        raise click.ClickException(
            f"{given} with --resume: a resumed run continues its own plan; leave {given} out"
        )
    for name in ("pretrain_updates", "steps"):
        if name in overrides:
            raise click.ClickException(
                f"{given} conflicts with --{name.replace('_', '-')}: the plan chooses "
                "the pre-training updates and the steps"
            )
    return budget


def _warn_versions(path: str | None) -> None:
    """Print a warning line for each package whose version differs from the demo file's."""
    from datasets.provenance import version_warnings
    from datasets.reader import DemoFile, DemoFileError

    if path is None:
        return
    try:
        with DemoFile(path, strict=False) as demos:
            lines = version_warnings(path, demos.attrs, demos.settings)
    except DemoFileError:
        return  # the loader reports what is wrong with the file
    for line in lines:
        click.echo(f"Warning: {line}", err=True)


@main.command()
@click.option("--demos", type=click.Path(dir_okay=False), help="Demo file (HDF5) to learn from.")
@click.option(
    "--preset",
    help="dqfd, pdd-dqn, imitation, rbs, her, adet, dqfd-no-supervised, "
    "dqfd-no-nstep  [default: dqfd]",
)
@click.option(
    "--out", type=click.Path(file_okay=False), help="Run directory  [default: runs/<preset>-<seed>]"
)
@click.option(
    "--resume",
    "resume_dir",
    type=click.Path(file_okay=False),
    help="Continue the run in RUN_DIR from its checkpoint.",
)
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda.")
@click.option("--quiet", is_flag=True, help="No progress display.")
@click.option(
    "--threads",
    type=Threads(),
    default="auto",
    show_default=True,
    help="CPU threads for torch, at most the cores this process may use (its CPU affinity). "
    "auto: those cores less the ones the load average shows busy, at least 1: threads that "
    "compete with other processes for cores make updates many times slower. Sweeps run one "
    "thread per job.",
)
@click.option("--bf16", "bf16_alias", is_flag=True, hidden=True, help="= --precision bf16.")
@click.option(
    "--hours",
    type=FiniteRange(0.0, math.inf, "a number of hours"),
    help="Plan the run to end within H hours on this machine: it measures its own speed, "
    "pre-trains until the greedy agreement with held-out demo states stops improving, then "
    "interacts for the rest (dqfd/plan.py). Replaces --pretrain-updates and --steps.",
)
@click.option(
    "--minutes", type=FiniteRange(0.0, math.inf, "a number of minutes"), help="--hours in minutes."
)
@click.option(
    "--verdict/--no-verdict",
    default=True,
    show_default=True,
    help="End a run on demos with greedy games (whole, unless --eval-max-steps cuts them) "
    "against the demonstrator's scores in the demo file.",
)
@_config_options
@interrupt_exits(
    lambda kw: "stopped before a checkpoint was written; the run's last checkpoint, if any, "
    "is kept"
)
@one_line_errors
def train(
    demos: str | None,
    preset: str | None,
    out: str | None,
    resume_dir: str | None,
    device: str,
    quiet: bool,
    threads: int | str,
    bf16_alias: bool,
    hours: float | None,
    minutes: float | None,
    verdict: bool,
    **fields: Any,
) -> None:
    """Train DQfD (or one of the paper's baselines, by --preset) on a demo file.

    Pre-trains for --pretrain-updates on the demos alone, then plays --steps environment
    steps with one prioritized update each; --hours H plans both to fit H hours here. A run
    on demos ends with its verdict against the demonstrator. Ctrl-C writes a checkpoint;
    --resume RUN_DIR continues it (a planned run, its plan), and --resume RUN_DIR --steps N
    trains a run on to N steps.
    """
    import torch

    from dqfd.device import resolve_device

    cores = usable_cores()
    if threads == "auto":  # silent: a refusal below stays the one line on stderr
        threads = auto_threads()
    if threads > cores:  # more threads than cores only slow every update down
        raise click.BadParameter(
            f"{threads} is more than the {cores} CPU core{'s' * (cores != 1)} this process "
            "may use",
            param_hint="'--threads'",
        )
    torch.set_num_threads(threads)
    overrides = {k: v for k, v in fields.items() if v is not None}
    if bf16_alias:  # the flag before --precision existed
        if overrides.get("precision", "bf16") != "bf16":
            other = overrides["precision"]
            raise click.ClickException(f"--bf16 conflicts with --precision {other}")
        overrides["precision"] = "bf16"
    budget = _budget(hours, minutes, resume_dir, overrides)
    dev = resolve_device(device)
    if resume_dir is not None:
        from pathlib import Path

        from dqfd.train import check_resume, resume

        if out is not None and Path(out).resolve() != Path(resume_dir).resolve():
            raise click.ClickException(f"--out {out} and --resume {resume_dir} name different runs")
        meta = check_resume(resume_dir, dev, preset, demos, overrides)  # the refusals first
        _warn_versions(meta.get("demos") if meta["config"].get("use_demos", True) else None)
        result = resume(resume_dir, device=dev, progress=not quiet, preset=preset, demos=demos,
                        options=overrides, verdict=verdict)  # fmt: skip
    else:
        from dqfd.config import preset as make_preset
        from dqfd.train import train as run_training

        name = preset or "dqfd"
        cfg = make_preset(name, **overrides)
        out = out or f"runs/{name}-{cfg.seed}"
        _warn_versions(demos if cfg.use_demos else None)
        result = run_training(cfg, out, demos, device=dev, preset=name, progress=not quiet,
                              hours=budget, verdict=verdict)  # fmt: skip
    if result.verdict is not None:
        click.echo(result.verdict)
    n = len(result.returns)
    tail = f", mean return {sum(result.returns) / n:.1f} over {n} episodes" if n else ""
    state = "interrupted" if result.interrupted else "done"
    click.echo(
        f"{state}: {result.updates} updates, {result.steps} steps{tail}; run in {result.run_dir}"
    )
    if result.interrupted:  # Ctrl-C: the checkpoint is written; exit as shells expect
        from dqfd.runlog import RunFiles

        click.echo(
            f"interrupted: checkpoint of update {result.updates} saved in "
            f"{RunFiles(result.run_dir).checkpoint_path}; continue with dqfd train --resume "
            f"{result.run_dir}",
            err=True,
        )
        raise SystemExit(INTERRUPTED)


@main.command(name="eval")
@click.argument("checkpoint", type=click.Path())
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True)
@click.option(
    "--eps",
    type=FiniteRange(0.0, 1.0, "an epsilon from 0 to 1"),
    help="Evaluation epsilon. Default: the run's eval_eps (the paper's 0.001 unless changed).",
)
@click.option(
    "--video", type=click.Path(dir_okay=False), help="Write the first episode (.gif or .mp4)."
)
@click.option("--seed", type=click.IntRange(0, RESET_SEED_MAX), default=0, show_default=True)
@click.option("--max-steps", type=click.IntRange(min=1), help="Cut each episode after N steps.")
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda.")
@click.option(
    "--against",
    type=click.Path(dir_okay=False),
    help="Demo file whose episodes the games are judged against.  [default: the run's own]",
)
@one_line_errors
def eval_command(
    checkpoint: str,
    episodes: int,
    eps: float | None,
    video: str | None,
    seed: int,
    max_steps: int | None,
    device: str,
    against: str | None,
) -> None:
    """Play EPISODES episodes of a trained run (RUN_DIR, model.pt, model-best.pt or
    checkpoint.pt), then the verdict against the demonstrator (the run's demo file, or
    --against FILE)."""
    from pathlib import Path

    from datasets.reader import DemoFileError
    from dqfd.device import resolve_device
    from dqfd.evaluate import evaluate, load_network, run_demo_file
    from dqfd.verdict import Verdict, cut_games, demo_scores

    demos = against or run_demo_file(checkpoint)
    scores = None
    if demos is not None and (against is not None or Path(demos).exists()):
        settings = load_network(checkpoint)[2]
        try:  # before any game is played
            scores = demo_scores(demos, settings)
        except (ValueError, OSError, DemoFileError) as e:
            if against is None:
                raise
            raise click.ClickException(f"--against: {e}") from None

    def show(k: int, score: float, length: int) -> None:
        click.echo(f"  episode {k + 1}/{episodes}: {score:g} points, {length} steps", err=True)

    r = evaluate(checkpoint, episodes, eps, video, seed, resolve_device(device), max_steps, show)
    click.echo(
        f"{checkpoint}: {episodes} episodes, mean {r.mean:.1f}, std {r.std:.1f}, "
        f"best {r.best:g} (eps {r.eps:g})"
    )
    if scores is not None:
        click.echo(Verdict(scores, r.scores, cut_games(r.lengths, max_steps)).text())
    elif demos is not None:
        click.echo(f"no verdict: the run's demo file {demos} is missing; give --against FILE")
    if video:
        click.echo(f"video: {video}")


# --- watch ---------------------------------------------------------------------------------
@main.command()
@click.argument("run_dir", type=click.Path(path_type=str))
@click.option("--episodes", type=click.IntRange(min=1), help="Stop after N (default: at Esc).")
@click.option(
    "--seed",
    type=click.IntRange(0, RESET_SEED_MAX),
    default=0,
    show_default=True,
    help="The games of dqfd eval --seed.",
)
@click.option(
    "--eps",
    type=FiniteRange(0.0, 1.0, "an epsilon from 0 to 1"),
    help="Exploration epsilon. Default: the run's eval_eps, as dqfd eval plays.",
)
@click.option(
    "--speed",
    type=FiniteRange(0.01, 100.0, "a speed from 0.01 to 100"),
    default=1.0,
    show_default=True,
    help="Game speed multiplier (1: real time, Atari 15 steps/s; - / = change it while playing).",
)
@click.option(
    "--zoom",
    type=click.IntRange(min=1),
    help="Window scale. Default: the largest that fits the screen (the window can be resized).",
)
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda.")
@interrupt_exits(lambda kw: "nothing was written")
@one_line_errors
def watch(
    run_dir: str,
    episodes: int | None,
    seed: int,
    eps: float | None,
    speed: float,
    zoom: int | None,
    device: str,
) -> None:
    """Watch a trained run (RUN_DIR, model.pt or checkpoint.pt) play live in a window.

    Episode k is the game dqfd eval --seed plays as its episode k. The HUD shows the score,
    the step, the action and the network's Q-values. P pauses, Enter skips to the next
    episode, Esc or closing the window stops. Nothing is written.
    """
    from recorder.display import NoDisplayError, open_video

    alternative = f"or play it without a window: dqfd eval {run_dir} --video FILE"
    try:
        open_video(alternative)  # first: with no screen, say so before anything is loaded
    except NoDisplayError as e:
        raise click.ClickException(str(e)) from None

    import pygame
    import torch
    from gymnasium import error as gym_error

    from dqfd.device import resolve_device
    from dqfd.evaluate import load_games
    from recorder.watch import Watcher, watch_summary

    torch.set_num_threads(1)  # one state a step: more threads only compete with the game
    try:
        games, settings = load_games(run_dir, eps, seed, resolve_device(device))
        result = Watcher(settings, games, episodes=episodes, speed=speed, zoom=zoom,
                         echo=click.echo).run()  # fmt: skip
    except gym_error.DependencyNotInstalled as e:  # a game trained where Box2D was installed
        raise click.ClickException(f"{run_dir}: {e}") from None
    except pygame.error as e:
        raise click.ClickException(f"cannot open the game window ({e})") from None
    click.echo(f"{run_dir}: {watch_summary(result)} (eps {games.eps:g})")


# --- merge ---------------------------------------------------------------------------------
@main.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--out", required=True, type=click.Path(path_type=str), help="New demo file.")
@interrupt_exits(lambda kw: f"{kw['out']} was not made (a merge writes it only when it "
                 "completes)", sigterm=True)  # fmt: skip
@one_line_errors
def merge(inputs: tuple[str, ...], out: str) -> None:
    """Copy every episode of the demo files INPUTS, in order, into the new demo file --out.

    Each input is validated first (frames and digests) and all must have the same settings;
    --out must not exist, and appears only once it is complete and valid, in the current
    format version. The inputs are left as they are."""
    from pathlib import Path

    from datasets.collection import merge_new

    for path in inputs:
        if not Path(path).is_file():
            raise click.ClickException(f"{_shown(path)}: no such demo file")
    _check_path("--out", out)
    if Path(out).exists():
        raise click.ClickException(f"--out {_shown(out)}: already exists; merge writes a new file")

    def progress(done: int, total: int) -> None:
        raise_pending()
        click.echo(f"  episode {done}/{total}", err=True)

    result = merge_new(inputs, out, progress=progress)
    files = f"{len(inputs)} file{'s' * (len(inputs) != 1)}"
    click.echo(f"{_shown(out)}: merged {result.episodes} episodes of {files}")


# --- import / export -------------------------------------------------------------------------
def _report_episode(index: int, episode: Any) -> None:
    click.echo(
        f"  episode {index}: {episode.length} steps, score {episode.score:g}, {episode.end_reason}",
        err=True,
    )


def _note(message: str) -> None:
    click.echo(message, err=True)


def _imported(out: str, indices: list[int]) -> None:
    click.echo(f"{out}: imported {len(indices)} episodes (ids {indices[0]}-{indices[-1]})")


def _shown(text: str) -> str:
    """A path or value from the command line as a message shows it: on one line, inert."""
    from datasets.text import escape_controls

    return escape_controls(text)


def _check_path(option: str, path: str, what: str = "demo file") -> None:
    """Refuse, naming `option`, an output path that cannot be written (a link, a FIFO, a
    read-only file, a name with control characters: datasets.preflight.output_problem)."""
    from datasets.preflight import output_problem

    problem = output_problem(path, what)
    if problem is not None:
        raise click.ClickException(f"{option} {_shown(path)}: {problem}")


def _unchanged(kw: dict[str, Any]) -> str:
    return f"{kw['out']} is unchanged (an import changes it only when it completes)"


@main.group(name="import")
def import_group() -> None:
    """Import demonstrations from Atari-HEAD, the Atari Grand Challenge or Minari.

    Imported episodes have source import:<dataset>, seed -1 where it is unknown (they are not
    replayed) and the dataset's identifiers in their meta. The output file is created, or
    appended to when its settings match; it changes only when the whole import succeeds.
    """


@import_group.command("atari-head")
@click.argument("paths", nargs=-1, required=True, type=click.Path(exists=True, path_type=str))
@click.option("--game", required=True, help="ALE game the trials are of, e.g. breakout.")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="Demo file.")
@click.option(
    "--frames",
    type=click.Path(exists=True, path_type=str),
    help="The trial's frames (folder or .tar.bz2) if not beside its label file (one PATH).",
)
@interrupt_exits(_unchanged, sigterm=True)
@one_line_errors
def import_atari_head(paths: tuple[str, ...], game: str, out: str, frames: str | None) -> None:
    """Import Atari-HEAD trials: each PATH is a trial's label .txt, .tar.bz2 or frame folder."""
    from datasets.importers.atari_head import import_trials

    _check_path("--out", out)

    _imported(out, import_trials(paths, game, out, frames, _note, _report_episode))


@import_group.command("atari-grand-challenge")
@click.argument("path", type=click.Path(exists=True, path_type=str))
@click.option("--game", required=True, help="ALE game, e.g. space_invaders, ms_pacman.")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="Demo file.")
@interrupt_exits(_unchanged, sigterm=True)
@one_line_errors
def import_grand_challenge(path: str, game: str, out: str) -> None:
    """Import Grand Challenge trajectories: PATH is the dataset folder (holding trajectories/
    and screens/), a trajectories/<game>/ folder or one <n>.txt file."""
    from datasets.importers.grand_challenge import import_trajectories

    _check_path("--out", out)

    _imported(out, import_trajectories(path, game, out, _note, _report_episode))


@import_group.command("minari")
@click.argument("dataset_id")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="Demo file.")
@click.option("--root", type=click.Path(file_okay=False), help="Minari datasets folder.")
@click.option("--game", help="Game or gymnasium id, for datasets not exported by dqfd.")
@interrupt_exits(_unchanged, sigterm=True)
@one_line_errors
def import_minari_dataset(dataset_id: str, out: str, root: str | None, game: str | None) -> None:
    """Import a local Minari dataset DATASET_ID (e.g. dqfd/breakout-human-v0)."""
    from datasets.importers.minari_io import import_minari

    _check_path("--out", out)

    _imported(out, import_minari(dataset_id, out, root, game, _report_episode))


@main.group(name="export")
def export_group() -> None:
    """Export a demo file to another format."""


@export_group.command("minari")
@click.argument("path", type=click.Path(exists=True, dir_okay=False, path_type=str))
@click.option("--dataset-id", required=True, help="namespace/name-v<N>, e.g. dqfd/hero-human-v0.")
@click.option("--root", type=click.Path(file_okay=False), help="Minari datasets folder.")
@click.option("--author", help="Dataset author (Minari metadata).")
@click.option("--author-email", help="Author contact (Minari metadata).")
@click.option("--description", help="Dataset description (default: generated).")
@click.option("--code-permalink", help="Link to the code that made the data.")
@interrupt_exits(lambda kw: f"{kw['path']} is unchanged; no Minari dataset {kw['dataset_id']} "
                 "was made (the partial one is removed)", sigterm=True)  # fmt: skip
@one_line_errors
def export_minari_dataset(
    path: str,
    dataset_id: str,
    root: str | None,
    author: str | None,
    author_email: str | None,
    description: str | None,
    code_permalink: str | None,
) -> None:
    """Write the demo file PATH as a Minari dataset (lossless frames; minari.load_dataset reads
    it). The datasets folder is --root, else $MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    from datasets.importers.minari_io import export_minari

    def progress(index: int, steps: int) -> None:
        raise_pending()
        click.echo(f"  episode {index}: {steps} steps", err=True)

    target = export_minari(
        path, dataset_id, root, author, author_email, description, code_permalink, progress
    )
    click.echo(f"{path}: exported as Minari dataset {dataset_id} in {target}")


if __name__ == "__main__":
    main()
