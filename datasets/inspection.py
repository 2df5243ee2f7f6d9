"""`dqfd inspect`'s work and its rendering: a demo file validated, summarized, replayed,
drawn (--plot, --video), and shown as tables or as one JSON object."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from datasets.reader import DemoFile, DemoFileError
from datasets.validate import Problem, Report

if TYPE_CHECKING:
    from datasets.replay_check import ReplayResult


class UsageProblem(ValueError):
    """A flag's value that cannot be used with this file (a usage error: the file is fine)."""


class NoSuchEpisode(UsageProblem):
    """--episode names no episode of the file."""


def check_outputs(path: str, plot: str | None, video: str | None) -> None:
    """Refuse, before the file is read, a --plot or --video that could not be written:
    UsageProblem for a wrong video suffix or the demo file itself, ValueError (naming the
    flag) for a path that cannot be written."""
    import os

    from datasets.media import VIDEO_SUFFIXES, check_video_path
    from datasets.preflight import refuse_output
    from datasets.text import escape_controls

    if video is not None and not video.lower().endswith(VIDEO_SUFFIXES):
        raise UsageProblem(f"--video {video}: must end in .gif or .mp4")
    for out in (plot, video):
        if out is not None and os.path.exists(out) and os.path.exists(path):
            if os.path.samefile(out, path):
                raise UsageProblem(f"{out} is the demo file itself; choose another output")
    if plot is not None:
        refuse_output("--plot", plot, "plot")
    if video is not None:
        try:  # a folder that cannot be written fails now, not after the work
            check_video_path(video)
        except ValueError as e:
            raise ValueError(f"--video {escape_controls(str(e))}") from None


@dataclass
class Inspection:
    """What inspecting one file found: its summary and validation, the warnings about it, the
    replay check (None unless asked for and the file is valid) and the files written."""

    path: str
    quick: bool
    summary: dict[str, Any]
    report: Report
    warnings: list[str]
    replays: list[ReplayResult] | None = None
    outputs: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        """The file is invalid, or the replay check found a difference (`inspect` exits 1)."""
        return not self.report.ok or (
            self.replays is not None and any(r.ok is False for r in self.replays)
        )

    def to_dict(self) -> dict[str, Any]:
        """`inspect --json`'s object."""
        return {
            **self.summary,
            "validation": self.report.to_dict(),
            "version_warnings": self.warnings,
            "replay": None if self.replays is None else [r.to_dict() for r in self.replays],
            "outputs": self.outputs,
        }

    def written(self) -> list[str]:
        """A line for each file written (--plot, --video)."""
        return [
            f"Wrote {key}: "
            + (value if isinstance(value, str) else f"{value['path']} ({value['frames']} frames)")
            for key, value in self.outputs.items()
        ]

    def problem_lines(self, asked: dict[str, Any]) -> list[str]:
        """The lines for stderr: each problem, then for an invalid file what of `asked` (flag:
        value, e.g. {"--plot": path}) was skipped."""
        problems = self.report.problems
        lines = [f"{'Error' if p.severity == 'error' else 'Warning'}: {p}" for p in problems]
        skipped = [name for name, value in asked.items() if value]
        if not self.report.ok and skipped:
            lines.append(f"Error: {self.path}: invalid file; skipped {', '.join(skipped)}")
        return lines


def failure_doc(path: str, line: str) -> dict[str, Any]:
    """`inspect --json`'s object for a file that cannot be read: ok false, the error, and a
    validation report with that one problem."""
    report = Report(path, [Problem(path, None, "file", line)])
    return {"file": path, "ok": False, "error": line, "validation": report.to_dict()}


def file_warnings(path: str, demos: DemoFile) -> list[str]:
    """The warnings about an open demo file: package versions that differ from the ones it was
    recorded with, and a process still recording into it."""
    from datasets.provenance import version_warnings

    lines = version_warnings(path, demos.attrs, demos.settings)
    if demos.writer_pid is not None:
        who = f"pid {demos.writer_pid}" if demos.writer_pid > 0 else "another process"
        lines.append(f"{path}: {who} is recording into this file; shown are the episodes "
                     "it had finished writing")  # fmt: skip
    return lines


def version_lines(path: str | None) -> list[str]:
    """The package-version warnings of the demo file `path` (none for None, or for a file that
    cannot be read: whoever loads it reports what is wrong)."""
    from datasets.provenance import version_warnings

    if path is None:
        return []
    try:
        with DemoFile(path, strict=False) as demos:
            return version_warnings(path, demos.attrs, demos.settings)
    except DemoFileError:
        return []


def inspect_file(
    path: str,
    quick: bool = False,
    replay: bool = False,
    plot: str | None = None,
    video: str | None = None,
    episode: int | None = None,
    fps: float | None = None,
    warn: Callable[[str], None] = lambda line: None,
) -> Inspection:
    """Validate and summarize the demo file `path` (frames unless `quick`); if it is valid,
    replay it, draw `plot` and write episode `episode` to `video` as asked. `warn` gets each
    warning about the file as soon as it is known; NoSuchEpisode for an `episode` not in it."""
    from datasets.replay_check import replay_check
    from datasets.summary import summarize
    from datasets.validate import validate

    with DemoFile(path, strict=False) as demos:
        drift = file_warnings(path, demos)
        for line in drift:
            warn(line)
        report = validate(demos, frames=not quick, quick=quick)
        found = Inspection(path, quick, summarize(demos, report), report, drift)
        if not report.ok:
            return found
        if replay:
            from rich.progress import Progress

            err = pipe_console(stderr=True, highlight=False)
            with Progress(console=err, transient=True) as bar:
                task = bar.add_task("replaying", total=found.summary["totals"]["steps"])
                found.replays = replay_check(demos, progress=lambda k: bar.advance(task, k))
        if plot is not None:
            from datasets.media import plot_summary

            found.outputs["plot"] = str(plot_summary(found.summary, plot))
        if video is not None:
            found.outputs["video"] = _video(demos, path, video, episode, fps)
    return found


def _video(demos: DemoFile, path: str, video: str, episode: int | None, fps: float | None) -> dict:
    """Write episode id `episode` of `demos` to `video`; what --json says of it."""
    from datasets.media import write_video

    ids = [e.index for e in demos.episodes]
    if episode not in ids:
        raise NoSuchEpisode(
            f"--episode {episode}: {path}: no episode {episode} (ids {ids[0]}..{ids[-1]})"
            if ids
            else f"--episode {episode}: {path}: the file has no episodes"
        )
    written, count = write_video(demos, ids.index(episode), video, fps=fps)
    return {"path": str(written), "episode": episode, "frames": count}


def pipe_console(**kwargs: Any) -> Any:
    """A rich Console whose closed pipe raises BrokenPipeError (rich itself exits 1)."""
    from rich.console import Console

    class PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            self.quiet = True
            raise BrokenPipeError

    return PipeConsole(**kwargs)


def print_inspection(found: Inspection, console: Any) -> None:
    """Show `found` on `console`, the file's text with no terminal escapes and no markup."""
    from rich.markup import escape

    from datasets.summary import for_display

    shown = for_display(found.summary, escape)
    rows = for_display(found.summary["episodes"])  # the table's: printed as text, not markup
    render(shown, found.report, found.replays, console, found.quick, rows)


def rate_text(r: dict[str, Any]) -> str:
    """An episode's achieved rate against its target, e.g. "14.9/15 steps/s", and "slow" under
    90% of the target; empty for episodes that did not record it."""
    achieved, target = r.get("achieved_steps_per_second"), r.get("steps_per_second")
    if achieved is None:
        return ""
    if target is None:
        return f"{achieved:.3g} steps/s"
    return f"{achieved:.3g}/{target:g} steps/s" + (" slow" if r.get("slow") else "")


def episode_table(rows: list[dict[str, Any]]) -> Any:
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
    rates = [rate_text(r) for r in rows]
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


def render(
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
        for name, key in (
            ("ale-py", "ale_version"),
            ("gymnasium", "gymnasium_version"),
            ("OpenCV", "opencv_version"),
        )  # fmt: skip
        if summary.get(key)
    ]
    head = (
        f"[bold]{summary['file']}[/]: {summary['game']} ({summary['format']} "
        f"v{summary['format_version']}, {', '.join([str(summary['created_by']), *made])})"
    )
    console.print(head, highlight=False)
    console.print(episode_table(summary["episodes"] if episodes is None else episodes),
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
