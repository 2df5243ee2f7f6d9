"""`dqfd`: record demonstrations, inspect demo files, train DQfD on them.

Each subcommand is a thin layer: parse options, call one function of the package that does
the work, print its lines, and turn every expected failure into one line on stderr and a
non-zero exit code (cli_support.py: one-line errors, the Ctrl-C rule, the option types, the
options several commands share, the Config flags).
"""

from __future__ import annotations

from typing import Any

import click

from cli_support import (
    EPSILON,
    EXPECTED_ERRORS,
    INTERRUPTED,
    SPEED,
    FiniteRange,
    LazyEpilog,
    LazyHelp,
    Threads,
    budget_hours,
    budget_options,
    config_options,
    config_overrides,
    demo_out_option,
    device_option,
    interrupt_exits,
    minari_root_option,
    one_line_errors,
    raise_pending,
    reset_seed_option,
    zoom_option,
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="dqfd")
def main() -> None:
    """Record Atari play, inspect demo files, and train DQfD on them."""


def _warn(line: str) -> None:
    click.echo(f"Warning: {line}", err=True)


def _open_display(alternative: str | None = None) -> None:
    """Open the video system first: with no screen, say so before anything is loaded."""
    from recorder.display import NoDisplayError, open_video

    try:
        open_video(*([] if alternative is None else [alternative]))
    except NoDisplayError as e:
        raise click.ClickException(str(e)) from None


# --- inspect -------------------------------------------------------------------------------
def _check_inspect_flags(quick: bool, frames: bool, video: str | None, episode: int | None) -> None:
    """Refuse flags that contradict each other."""
    if quick and frames:
        raise click.UsageError("--quick and --frames contradict each other")
    if video is not None and episode is None:
        raise click.UsageError("--video needs --episode N")
    if episode is not None and video is None:
        raise click.UsageError("--episode goes with --video FILE")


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

    from datasets import inspection as ins
    from datasets.reader import DemoFileError

    _check_inspect_flags(quick, frames, video, episode)
    try:
        ins.check_outputs(path, plot, video)
    except ins.UsageProblem as e:
        raise click.UsageError(str(e)) from None
    try:
        found = ins.inspect_file(path, quick, replay, plot, video, episode, fps, warn=_warn)
    except (DemoFileError, *EXPECTED_ERRORS) as e:
        if as_json:  # one JSON object on stdout all the same; the error line goes to stderr
            line = str(e).splitlines()[0] if str(e) else type(e).__name__
            click.echo(json.dumps(ins.failure_doc(path, line), indent=2))
        if isinstance(e, ins.UsageProblem):  # --episode names no episode of the file
            raise click.UsageError(str(e)) from None
        raise
    if as_json:
        click.echo(json.dumps(found.to_dict(), indent=2))
    else:
        ins.print_inspection(found, ins.pipe_console(highlight=False))
        for line in found.written():
            click.echo(line)
    for line in found.problem_lines({"--replay": replay, "--plot": plot, "--video": video}):
        click.echo(line, err=True)
    if found.failed:
        sys.exit(1)


# --- record --------------------------------------------------------------------------------
MAX_MINUTES = round((2**31 - 1) / 3600)  # ALE counts frames in an int32 (60 frames/s)


def _load_checkpoint_policy(path: str, settings: Any) -> Any:
    try:
        from dqfd.evaluate import load_policy
    except ImportError:
        raise click.ClickException(
            "checkpoint policies need the trainer (dqfd/evaluate.py)"
        ) from None
    return load_policy(path, settings)


@main.command(cls=LazyEpilog, epilog_from="recorder.keys:help_text")  # the key maps, no pygame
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
@click.option("--speed", type=SPEED, cls=LazyHelp, help_from="recorder.session:speed_help")
@zoom_option
@reset_seed_option(help="Reset seed of the first episode (then +1 each).")
@click.option("--rgb/--no-rgb", default=False, help="Also store the full-resolution screen.")
@click.option("--policy", cls=LazyHelp, help_from="recorder.session:policy_help")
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
        _open_display()
    from recorder.session import record_headless, record_settings, record_window

    settings = record_settings(game, max_minutes, out)
    seed = secrets.randbelow(2**31) if seed is None else seed
    if headless:
        click.echo(record_headless(settings, out, str(policy), seed, rgb, episodes,
                                   play_minutes, _load_checkpoint_policy, click.echo))  # fmt: skip
        return
    import pygame

    try:
        click.echo(record_window(settings, out, policy, seed, rgb, episodes, speed, zoom,
                                 _load_checkpoint_policy, click.echo))  # fmt: skip
    except pygame.error as e:
        raise click.ClickException(
            f"cannot open the game window ({e}); record a policy with --headless instead"
        ) from None


# --- train / eval --------------------------------------------------------------------------
@main.command()
@click.option("--demos", type=click.Path(dir_okay=False), help="Demo file (HDF5) to learn from.")
@click.option("--preset", cls=LazyHelp, help_from="dqfd.launch:preset_help")
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Run directory  [default: runs/<preset>-s<seed>]",
)
@click.option(
    "--resume",
    "resume_dir",
    type=click.Path(file_okay=False),
    help="Continue the run in RUN_DIR from its checkpoint.",
)
@device_option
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
@budget_options
@click.option(
    "--verdict/--no-verdict",
    default=True,
    show_default=True,
    help="End a run on demos with greedy games (whole, unless --eval-max-steps cuts them) "
    "against the demonstrator's scores in the demo file.",
)
@config_options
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
    from dqfd.launch import interrupted_line, launch, result_lines
    from dqfd.machine import choose_threads

    try:  # "auto": silent, so that a refusal below stays the one line on stderr
        torch.set_num_threads(choose_threads(threads))
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="'--threads'") from None
    overrides = config_overrides(fields, bf16_alias)
    budget = budget_hours(hours, minutes, resume_dir, overrides)
    result = launch(resume_dir, preset, out, resolve_device(device), demos, overrides, _warn,
                    hours=budget, progress=not quiet, verdict=verdict)  # fmt: skip
    for line in result_lines(result):
        click.echo(line)
    if result.interrupted:  # Ctrl-C: the checkpoint is written; exit as shells expect
        click.echo(interrupted_line(result), err=True)
        raise SystemExit(INTERRUPTED)


@main.command(name="eval")
@click.argument("checkpoint", type=click.Path())
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True)
@click.option(
    "--eps",
    type=EPSILON,
    help="Evaluation epsilon. Default: the run's eval_eps (the paper's 0.001 unless changed).",
)
@click.option(
    "--video", type=click.Path(dir_okay=False), help="Write the first episode (.gif or .mp4)."
)
@reset_seed_option(default=0, show_default=True)
@click.option("--max-steps", type=click.IntRange(min=1), help="Cut each episode after N steps.")
@device_option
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
    from dqfd.launch import evaluate_run

    def show(k: int, score: float, length: int) -> None:
        click.echo(f"  episode {k + 1}/{episodes}: {score:g} points, {length} steps", err=True)

    lines = evaluate_run(checkpoint, episodes, eps, video, seed, device, max_steps, against, show)
    for line in lines:
        click.echo(line)


# --- watch ---------------------------------------------------------------------------------
@main.command()
@click.argument("run_dir", type=click.Path(path_type=str))
@click.option("--episodes", type=click.IntRange(min=1), help="Stop after N (default: at Esc).")
@reset_seed_option(default=0, show_default=True, help="The games of dqfd eval --seed.")
@click.option(
    "--eps",
    type=EPSILON,
    help="Exploration epsilon. Default: the run's eval_eps, as dqfd eval plays.",
)
@click.option(
    "--speed",
    type=SPEED,
    default=1.0,
    show_default=True,
    help="Game speed multiplier (1: real time, Atari 15 steps/s; - / = change it while playing).",
)
@zoom_option
@device_option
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
    _open_display(f"or play it without a window: dqfd eval {run_dir} --video FILE")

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
    from datasets.collection import merge_files

    def progress(done: int, total: int) -> None:
        raise_pending()
        click.echo(f"  episode {done}/{total}", err=True)

    click.echo(merge_files(inputs, out, progress=progress))


# --- import / export -------------------------------------------------------------------------
def _report_episode(index: int, episode: Any) -> None:
    click.echo(
        f"  episode {index}: {episode.length} steps, score {episode.score:g}, {episode.end_reason}",
        err=True,
    )


def _note(message: str) -> None:
    click.echo(message, err=True)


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
@demo_out_option
@click.option(
    "--frames",
    type=click.Path(exists=True, path_type=str),
    help="The trial's frames (folder or .tar.bz2) if not beside its label file (one PATH).",
)
@interrupt_exits(_unchanged, sigterm=True)
@one_line_errors
def import_atari_head(paths: tuple[str, ...], game: str, out: str, frames: str | None) -> None:
    """Import Atari-HEAD trials: each PATH is a trial's label .txt, .tar.bz2 or frame folder."""
    from datasets.importers.atari_head import run_import

    click.echo(run_import(paths, game, out, frames, _note, _report_episode))


@import_group.command("atari-grand-challenge")
@click.argument("path", type=click.Path(exists=True, path_type=str))
@click.option("--game", required=True, help="ALE game, e.g. space_invaders, ms_pacman.")
@demo_out_option
@interrupt_exits(_unchanged, sigterm=True)
@one_line_errors
def import_grand_challenge(path: str, game: str, out: str) -> None:
    """Import Grand Challenge trajectories: PATH is the dataset folder (holding trajectories/
    and screens/), a trajectories/<game>/ folder or one <n>.txt file."""
    from datasets.importers.grand_challenge import run_import

    click.echo(run_import(path, game, out, _note, _report_episode))


@import_group.command("minari")
@click.argument("dataset_id")
@demo_out_option
@minari_root_option
@click.option("--game", help="Game or gymnasium id, for datasets not exported by dqfd.")
@interrupt_exits(_unchanged, sigterm=True)
@one_line_errors
def import_minari_dataset(dataset_id: str, out: str, root: str | None, game: str | None) -> None:
    """Import a local Minari dataset DATASET_ID (e.g. dqfd/breakout-human-v0)."""
    from datasets.importers.minari_io import run_import

    click.echo(run_import(dataset_id, out, root, game, _report_episode))


@main.group(name="export")
def export_group() -> None:
    """Export a demo file to another format."""


@export_group.command("minari")
@click.argument("path", type=click.Path(exists=True, dir_okay=False, path_type=str))
@click.option("--dataset-id", required=True, help="namespace/name-v<N>, e.g. dqfd/hero-human-v0.")
@minari_root_option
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
