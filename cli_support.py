"""What the commands of cli.py share: one-line errors, the Ctrl-C rule, option types, the
options more than one command declares, and the Config and budget flags of `dqfd train`.

An expected failure becomes `Error: <one line>` and exit 1 (`one_line_errors`); Ctrl-C (and,
where asked, SIGTERM) one line saying what was kept and exit 130 (143) (`interrupt_exits`).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import Any

import click

# Exceptions that mean "bad input": reported as one line, never as a traceback.
EXPECTED_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    KeyError,
)


Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]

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
    """Raise the Ctrl-C or SIGTERM received inside `sigterm_interrupts` again: called at safe
    points (a command's per-episode progress), since an exception raised while Python runs a
    weakref or h5py callback is swallowed there (and not printed: `sigterm_interrupts` hides
    a swallowed one, which this raises)."""
    if _PENDING:
        raise _PENDING[0]


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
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
                    with sigterm_interrupts() if sigterm else contextlib.nullcontext():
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


class Threads(click.ParamType):
    """`auto` (kept as the string, resolved by the command) or a whole number >= 1."""

    name = "auto|N"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> int | str:
        from dqfd.machine import parse_threads

        try:
            return parse_threads(value)
        except ValueError as e:
            self.fail(str(e), param, ctx)


class LazyHelp(click.Option):
    """An option whose help text `help_from()` makes when help is shown ("module:function",
    imported then: the registries it lists are slow to import, and `dqfd --help` is not)."""

    def __init__(self, *args: Any, help_from: str, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.help_from = help_from

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        import importlib

        module, _, name = self.help_from.partition(":")
        self.help = getattr(importlib.import_module(module), name)()
        return super().get_help_record(ctx)


class LazyEpilog(click.Command):
    """A command whose help ends with the lines `epilog_from()` makes when help is shown
    ("module:function", as `LazyHelp`), each indented as click indents a paragraph."""

    def __init__(self, *args: Any, epilog_from: str, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.epilog_from = epilog_from

    def format_epilog(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        import importlib

        module, _, name = self.epilog_from.partition(":")
        formatter.write_paragraph()
        for line in getattr(importlib.import_module(module), name)().splitlines():
            formatter.write(f"  {line}\n")


# --- options more than one command declares ----------------------------------------------------
# --seed of record, eval and watch: the games' reset seeds start there (record: episode k gets
# seed + k, far inside the file's int64); the training seed is bounded by config.TRAIN_SEED_MAX
RESET_SEED_MAX = 2**32 - 1
SPEED = FiniteRange(0.01, 100.0, "a speed from 0.01 to 100")  # record and watch --speed
EPSILON = FiniteRange(0.0, 1.0, "an epsilon from 0 to 1")  # eval and watch --eps


def reset_seed_option(**kwargs: Any) -> Decorator:
    """`--seed`, a game's reset seed from 0 to RESET_SEED_MAX (`kwargs`: its default, help)."""
    return click.option("--seed", type=click.IntRange(0, RESET_SEED_MAX), **kwargs)


def device_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    """`--device` of train, eval and watch: auto, cpu or cuda (dqfd.device.resolve_device)."""
    what = "auto, cpu or cuda."
    return click.option("--device", default="auto", show_default=True, help=what)(fn)


def zoom_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    """`--zoom` of the game window (record and watch)."""
    return click.option(
        "--zoom",
        type=click.IntRange(min=1),
        help="Window scale. Default: the largest that fits the screen (the window can be resized).",
    )(fn)


def demo_out_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    """`--out` of the import commands: the demo file the episodes go to."""
    path = click.Path(dir_okay=False)
    return click.option("--out", required=True, type=path, help="Demo file.")(fn)


def minari_root_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    """`--root` of the Minari import and export: the Minari datasets folder."""
    path = click.Path(file_okay=False)
    return click.option("--root", type=path, help="Minari datasets folder.")(fn)


# --- dqfd train's Config and budget flags ------------------------------------------------------
def config_options(fn: Callable[..., Any]) -> Callable[..., Any]:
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


def config_overrides(fields: dict[str, Any], bf16_alias: bool) -> dict[str, Any]:
    """The Config fields given as flags (--bf16: the flag before --precision existed)."""
    overrides = {k: v for k, v in fields.items() if v is not None}
    if bf16_alias:
        if overrides.get("precision", "bf16") != "bf16":
            other = overrides["precision"]
            raise click.ClickException(f"--bf16 conflicts with --precision {other}")
        overrides["precision"] = "bf16"
    return overrides


def budget_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """`--hours` and `--minutes`: the time budget a planned run fits (`budget_hours`)."""
    import math

    fn = click.option(
        "--minutes",
        type=FiniteRange(0.0, math.inf, "a number of minutes"),
        help="--hours in minutes.",
    )(fn)
    return click.option(
        "--hours",
        type=FiniteRange(0.0, math.inf, "a number of hours"),
        help="Plan the run to end within H hours on this machine: it measures its own speed, "
        "pre-trains until the greedy agreement with held-out demo states stops improving, then "
        "interacts for the rest (dqfd/plan.py). Replaces --pretrain-updates and --steps.",
    )(fn)


def budget_hours(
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
