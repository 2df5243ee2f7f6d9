"""Watch a trained agent play live, in the recorder's window: `dqfd watch RUN_DIR`.

`Watcher` is the recorder's game loop (`recorder.play.KeyboardRecorder`: real time at 60 x
speed frames/s, frames left undrawn rather than the game slowed, the "display too slow"
warning, P to pause, - / = for speed, Esc or closing the window to stop) with no file: nothing
is written. The agent comes in as a `WatchedAgent` (this package does not depend on the
trainer; `dqfd.evaluate.EvalGames` is one): episode k is reset with `agent.seed(k)` and played
by `agent.policy(k)`, so `dqfd watch` shows the games `dqfd eval` scores. The HUD's second
line shows the Q-values of the state the agent acts on: each action's for games with few
actions, the greedy one, the runner-up and the spread for the 18 of Atari; a step that explored
(epsilon) is marked there.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from datasets.env import EnvSettings
from datasets.episode import Policy
from datasets.format import Episode
from recorder.keys import action_label
from recorder.play import END_BY_COMMAND, EventHook, KeyboardRecorder, RecordResult

# Games with at most this many actions show every action's Q-value on the HUD.
ALL_VALUES_UP_TO = 4
SKIPPED, STOPPED = END_BY_COMMAND["save"], END_BY_COMMAND["quit"]  # Enter, Esc
RANDOM = "random step; "  # before the Q-values of a step whose action was not the greedy one


class WatchedAgent(Protocol):
    """What `Watcher` plays: episode k's reset seed and policy, and the Q-values of the state
    the current policy last acted on (None before it has acted)."""

    def seed(self, k: int) -> int: ...

    def policy(self, k: int) -> Policy: ...

    def q_values(self) -> Sequence[float] | None: ...


def q_text(q: Sequence[float], name: Callable[[int], str]) -> str:
    """The HUD's line of Q-values `q`, actions named by `name(action id)`."""
    q = np.asarray(q, dtype=float)
    if len(q) <= ALL_VALUES_UP_TO:
        best = int(q.argmax())
        values = "  ".join(f"{name(a)} {v:.2f}" for a, v in enumerate(q))
        return f"Q: {values}  (greedy: {name(best)})"
    order = np.argsort(-q, kind="stable")
    first, second = int(order[0]), int(order[1])
    return (
        f"Q: greedy {name(first)} {q[first]:.2f}, next {name(second)} {q[second]:.2f}, "
        f"spread {q.max() - q.min():.2f}"
    )


class Watcher(KeyboardRecorder):
    """`agent` playing `settings` live in a window, `episodes` episodes (None: until Esc).

    `result` lists each episode played as (length, end_reason) with its score; one stopped by
    Esc (or the window closing) ends "player_quit", one skipped by Enter "player_save".
    `shown_q` is the Q-values on the HUD now. The other arguments are the recorder's.
    """

    TITLE = "dqfd watch"
    PAUSE_LINES = ("P: resume", "Enter: next episode", "Esc: quit")

    def __init__(
        self,
        settings: EnvSettings,
        agent: WatchedAgent,
        *,
        episodes: int | None = None,
        speed: float | None = None,
        zoom: float | None = None,
        realtime: bool = True,
        event_hook: EventHook | None = None,
        echo: Callable[[str], None] = print,
    ):
        super().__init__(
            settings, None, episodes=episodes, speed=speed, zoom=zoom,
            policy=lambda env: agent.policy(0), source="policy:watch", realtime=realtime,
            start_screen=False, event_hook=event_hook, echo=echo,
        )  # fmt: skip
        self.agent = agent
        self.shown_q: np.ndarray | None = None

    def _next_seed(self) -> int:
        """Episode k is `dqfd eval`'s game k: its seed, and a policy of its own."""
        self.policy = self.agent.policy(self.attempt)
        self.shown_q = None
        self.hud.detail = ""
        return self.agent.seed(self.attempt)

    def _upcoming_seed(self) -> int:
        return self.agent.seed(self.attempt + 1)

    def _episode_name(self) -> str:
        of = f"/{self.max_episodes}" if self.max_episodes is not None else ""
        return f"episode {self.episode + 1}{of}"

    def _events(self) -> list[str]:
        return [c for c in super()._events() if c != "discard"]  # nothing to discard

    def _update_hud(self, builder) -> None:
        super()._update_hud(builder)
        self.hud.episode, self.hud.episodes = self.episode + 1, self.max_episodes

    def _acted(self, action: int) -> None:
        super()._acted(action)
        q = self.agent.q_values()
        self.shown_q = None if q is None else np.array(q, dtype=float)
        if self.shown_q is None:
            return
        text = q_text(self.shown_q, lambda a: action_label(self.settings, a))
        # An exploring step (epsilon) is said on this line: on the status line it would change
        # that line's font size.
        self.hud.detail = text if action == int(self.shown_q.argmax()) else f"{RANDOM}{text}"

    def _written(self, index: int, episode: Episode) -> None:
        if episode.end_reason == STOPPED:
            return  # the closing line tells of it
        how = "skipped, " if episode.end_reason == SKIPPED else ""
        self.echo(
            f"{self._episode_name()}: {episode.score:g} points, {episode.length} steps "
            f"({how}{episode.end_reason}){self._notes.pop(id(episode), '')}"
        )


def watch_summary(result: RecordResult) -> str:
    """One line on what was watched: the episodes played to their end (mean, best), and the
    one stopped by Esc, if any."""
    ends = zip(result.saved, result.scores, strict=True)
    done = [s for (_, why), s in ends if why not in (SKIPPED, STOPPED)]
    parts = [f"watched {len(done)} episode{'s' * (len(done) != 1)}"]
    if done:
        parts[0] += f", mean {np.mean(done):.1f}, best {max(done):g}"
    skipped = sum(why == SKIPPED for _, why in result.saved)
    if skipped:
        parts.append(f"{skipped} skipped")
    if result.saved and result.saved[-1][1] == STOPPED:
        length, score = result.saved[-1][0], result.scores[-1]
        parts.append(f"stopped in episode {len(result.saved)} at step {length} (score {score:g})")
    return "; ".join(parts)
