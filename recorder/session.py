"""`dqfd record`'s work: the game's settings (once the output and the game's dependencies are
known to be fine), then a policy recorded with no window, or the keyboard (or a watched policy)
in the game window; and the lists its help shows, from the registries."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from datasets.env import FRAMES_PER_SECOND, EnvSettings, make_env, settings_for

CheckpointLoader = Callable[[str, EnvSettings], Any]  # a checkpoint path -> a policy factory
Echo = Callable[[str], None]


def record_settings(game: str, max_minutes: float, out: str) -> EnvSettings:
    """The settings of `game` with episodes of at most `max_minutes`; ValueError, before
    anything is played, for an `out` that could not take the recording or a game whose
    optional dependency (Box2D) is missing."""
    from gymnasium import error as gym_error

    from datasets.preflight import check_output
    from datasets.text import escape_controls

    frames = int(round(max_minutes * 60 * FRAMES_PER_SECOND))
    settings = settings_for(game, max_episode_frames=frames)
    problem = check_output(out, settings)
    if problem is not None:
        raise ValueError(f"--out {escape_controls(out)}: {problem}")
    if settings.kind == "gym":
        try:
            make_env(settings).close()  # a missing optional dependency shows up here
        except gym_error.DependencyNotInstalled as e:
            raise ValueError(f"{settings.game}: {e}") from None
    return settings


def record_headless(
    settings: EnvSettings, out: str, policy: str, seed: int, rgb: bool, episodes: int | None,
    play_minutes: float | None, load_checkpoint: CheckpointLoader, echo: Echo,
) -> str:  # fmt: skip
    """Record `policy` (a --policy value) with no window into `out`; the line that sums the
    episodes up."""
    from recorder.headless import record_policy, resolve_policy

    factory, source = resolve_policy(policy, settings, seed, load_checkpoint)
    env = make_env(settings, keep_rgb=rgb)
    results = record_policy(
        settings, factory(env), out, env, episodes or (None if play_minutes else 1),
        source, seed, rgb, echo=echo, play_minutes=play_minutes,
    )  # fmt: skip
    scores = [s for _, s, _ in results]
    steps = sum(n for n, _, _ in results)
    return (
        f"mean score {sum(scores) / len(scores):g} over {len(scores)} episode(s), "
        f"{steps} steps ({steps * settings.frame_skip / 60 / FRAMES_PER_SECOND:.1f} min)"
    )


def record_window(
    settings: EnvSettings, out: str, policy: str | None, seed: int, rgb: bool,
    episodes: int | None, speed: float | None, zoom: int | None,
    load_checkpoint: CheckpointLoader, echo: Echo,
) -> str:  # fmt: skip
    """Record the keyboard (or `policy`, watched) in the game window into `out`; the line
    that sums it up. A window that cannot open raises pygame.error."""
    from recorder.headless import resolve_policy
    from recorder.play import HUMAN_SOURCE, KeyboardRecorder

    factory, source = None, HUMAN_SOURCE
    if policy is not None:
        factory, source = resolve_policy(policy, settings, seed, load_checkpoint)
    result = KeyboardRecorder(
        settings, out, episodes=episodes, speed=speed, zoom=zoom, keep_rgb=rgb, seed=seed,
        policy=factory, source=source, echo=echo, start_screen=factory is None,
    ).run()  # fmt: skip
    discarded = f", {result.discarded} discarded" if result.discarded else ""
    return f"{len(result.saved)} episode(s) saved to {out}{discarded}"


def speed_help() -> str:
    """`dqfd record --speed`'s help, with the key maps' default speeds (recorder/keys.py)."""
    from fractions import Fraction

    from recorder.keys import GYM_KEYS

    def speed(x: float) -> str:
        return f"{x:g}" if len(f"{x:g}") <= 4 else str(Fraction(x).limit_denominator(10))

    slowed = []
    for m in GYM_KEYS.values():  # a key map's reason starts with its rate: "10 steps/s: ..."
        rate = m.why.split(":", 1)[0] if m.why.split(":", 1)[0].endswith(" steps/s") else ""
        rate = rate if not slowed else rate.removesuffix(" steps/s")  # the unit named once
        slowed.append(f"{m.game} {speed(m.speed)}" + (f" ({rate})" if rate else ""))
    return (
        "Game speed multiplier, stored with each episode. 1 is a game's own rate (Atari: real "
        "time, 60 frames/s = 15 steps/s). Default: 1, but keyboard play of classic control is "
        f"slowed so that a person can react: {', '.join(slowed)}; the reasons are listed below."
    )


def policy_help() -> str:
    """`dqfd record --policy`'s help, with the scripted and simulated players' games."""
    from recorder.human import GAMES as HUMAN_GAMES
    from recorder.human import SKILLS
    from recorder.scripted import GAMES

    skills = "|".join(sorted(SKILLS, key=lambda s: -SKILLS[s].rt_median_s))  # slowest first
    return (
        f"Record a policy instead of the keyboard: random, scripted:<name> "
        f"({', '.join(sorted(GAMES))}), human:<game>[:{skills}] (a simulated person; games "
        f"{', '.join(sorted(HUMAN_GAMES))}; default average), or a checkpoint."
    )
