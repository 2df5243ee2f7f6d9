"""What a game is to the scripted and simulated players: one `GameEntry` per game.

An entry holds the game's scripted demonstrator, the public RAM addresses it reads, and, for a
game the simulated people (recorder/human.py) play, a `Human`: what a person sees late and
with noise (a `Ball`, an `Opponent` or `Cars`), the game's noise scale, how the person plays
it, and the human tester's reference score. recorder/scripted.py writes each game's entry
beside its demonstrator and builds the registry (`scripted.GAMES`) with `registry`; the
`--policy scripted:<name>` and `human:<game>` spellings, their error messages and the human
reference scores are read from it. An entry for a human game without a perception model or
a reference score raises ValueError when it is made, that is when recorder/scripted.py is
imported.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from datasets.episode import Policy


def reflect(x: float, lo: float, hi: float) -> float:
    """Where a ball moving freely to x ends up between walls at lo and hi."""
    width = hi - lo
    y = (x - lo) % (2 * width)
    return lo + (y if y <= width else 2 * width - y)


@dataclass(frozen=True)
class Ball:
    """A ball seen late and carried forward along its motion then, off two walls, with noise."""

    x: int  # RAM address of its x
    y: int  # and of its y (0 while no ball is in play)
    axis: int  # the axis the walls bound (0 = x, 1 = y)
    walls: tuple[float, float]  # where, in RAM units


@dataclass(frozen=True)
class Opponent:
    """An opponent seen late, carried forward along its motion then (within bounds), with noise."""

    x: int  # RAM address of its x
    y: int  # and of its y
    bounds: tuple[tuple[int, int], tuple[int, int]]  # the x range and the y range (the ring)


@dataclass(frozen=True)
class Cars:
    """Cars at fixed speeds: carried forward exactly, their distance to a column misjudged."""

    x: slice  # RAM of the cars' x, one per lane
    direction: tuple[int, ...]  # per lane: +1 driving right, -1 left (x wraps at 160)
    column: int  # the x the distance is judged to (the player's column)


PERCEPTIONS = (Ball, Opponent, Cars)


@dataclass(frozen=True)
class Human:
    """How the simulated people play a game (recorder/human.py has the model itself)."""

    perception: Ball | Opponent | Cars | None = None  # what is seen late and with noise
    # sd of the perceived positions' noise at skill noise 1 (RAM units; Cars: sd of the
    # time-to-contact fraction)
    noise: float = 0.0
    reference: float | None = None  # human tester, Mnih et al. 2015, Extended Data Table 2
    # (env as seen, player) -> the policy the person follows, for a game played otherwise than
    # through its demonstrator; `player` has the key state (`key`, `hold`, `next_hold`)
    play: Callable[[Any, Any], Policy] | None = None


@dataclass(frozen=True)
class GameEntry:
    """One game of the scripted (`scripted:<name>`) and simulated (`human:<name>`) players."""

    name: str  # as --policy spells it
    game: str  # the game it plays (an ALE game or a gymnasium id), as --game spells it
    demonstrator: Callable[[Any], Policy]  # env -> the scripted demonstrator's policy
    ram: Mapping[str, int | slice] = field(default_factory=dict)  # RAM it reads, by name
    human: Human | None = None  # None: not played by the simulated people

    def __post_init__(self) -> None:
        if self.human is None:
            return
        if not isinstance(self.human.perception, PERCEPTIONS):
            kinds = ", ".join(k.__name__ for k in PERCEPTIONS)
            raise ValueError(
                f"human game {self.name!r} has no perception model (one of {kinds}); "
                "without one the person would see the true RAM"
            )
        if self.human.reference is None:
            raise ValueError(f"human game {self.name!r} has no human reference score")

    @property
    def ale_game(self) -> str:
        """The game it plays (the name the human scores benchmark reads)."""
        return self.game


def registry(*entries: GameEntry) -> dict[str, GameEntry]:
    """The entries by name; ValueError for a name given twice."""
    games: dict[str, GameEntry] = {}
    for entry in entries:
        if entry.name in games:
            raise ValueError(f"game {entry.name!r} is registered twice")
        games[entry.name] = entry
    return games
