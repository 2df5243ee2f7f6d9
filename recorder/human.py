"""Simulated human players: a scripted demonstrator seen and played through a model of a person.

`make_human(game, skill, env, seed)` returns a policy `(obs, info) -> action` for Pong,
Freeway, Breakout or Boxing: the games of recorder/scripted.py's registry with a `Human`
(recorder/games.py: what is perceived, the noise scale, the reference score). Every step the
scripted demonstrator decides what the perfect player would press on the screen as the person
perceives it (late and misjudged); the person presses it, holds keys for at least a tap, and
looks away at times:

- **Reaction time.** The person sees the ball as it was d steps ago, carried forward along
  the motion it had then (off the walls): predictable motion is anticipated, as people do,
  but a bounce off a brick or a paddle is seen only d steps late. The own paddle (or the
  chicken) is known as it is now, from the keys pressed. d is drawn per decision (each key
  change) from a lognormal reaction time: median `rt_median_s`, shape `rt_sigma`, in steps
  of 1/15 s (frame skip 4 at 60 frames/s = 66.7 ms a step). Simple visual reaction time is
  about 200-250 ms; choosing between responses takes longer, RT = a + b log2(N) (Hick 1952,
  Hyman 1953), and these games ask for one of two directions (N = 2, one bit) against a
  slope of ~50-150 ms/bit that practice and a compatible stimulus-response mapping flatten.
  Average: median 220 ms (mean 227 ms, 3.4 steps); novice 280 ms, expert 190 ms. The
  distribution is right-skewed as measured RTs are (lognormal / ex-Gaussian fits; Luce
  1986). The demonstrator is run on every step's (perceived) screen, so its trackers (ball
  velocity from consecutive steps, its new-episode check on `info["frame"]`) see one step
  after another; delaying its decisions instead, or feeding it whole RAM snapshots from d
  steps ago, was measured: it lost nearly every Pong point and Freeway fell to ~20. Freeway's cars
  move at fixed speeds, so carrying them forward is exact: there the delay costs nothing
  beyond the misjudgement below.
- **Keys held.** Once the pressed key changes (a release included) it is kept for at least a
  drawn hold: lognormal, median `hold_median_s`, never under 2 steps (133 ms). A deliberate
  key tap lasts ~100 ms or more (dwell times in keystroke studies are ~80-130 ms, e.g.
  Killourhy & Maxion 2009); only the episode's last run can be shorter (cut by its end).
- **Misjudgement that grows with the horizon.** Positions the demonstrator reads are seen
  with noise, so what it extrapolates from them is off by more the further ahead it looks:
  Breakout's ball x and y get Gaussian noise every step (sd = the game's `Human.noise` x the
  skill's `noise`, in RAM units: 0.3 at average), and its landing point comes from one
  step's motion, so its error is about sd x sqrt(2) x (steps until the ball lands) (+ sd);
  Pong's ball gets the same (sd 0.25), and the
  slope it fits since the last bounce makes the error at the paddle grow with the distance
  left to fly; Freeway's cars are seen at a distance from the chicken's column that is off
  by a fraction e (drawn per car pass, sd 0.01 at average), an error in time-to-contact that
  is proportional to it (Weber-like, as time-to-contact judgements are; Tresilian 1999).
  Boxing's opponent is seen late and carried forward as the ball is (its x and y, within
  the ring), with noise of sd 2 RAM units (half a step's move) at average.
  Noise on what is perceived, rather than on a predicted target, keeps the demonstrators
  untouched and makes near things (the ball at the paddle) seen better than far ones.
- **Attention lapses.** When free to act, the player looks away at `lapses_per_min` on
  average (a Poisson process) for a lognormal duration (median `lapse_median_s`, at least
  2 steps), keeping the held key (probability `lapse_keep`) or releasing it, then resumes.
  Lapses (responses slower than 500 ms) are what the psychomotor vigilance task counts
  (Dinges & Powell 1985); the rate and duration here are calibration parameters, set within
  what a player glancing away (or blinking in a long stare) would plausibly show.
- **No two episodes alike.** The model's generator is seeded from (recorder seed, episode
  reset seed, game), read from the environment when a new episode starts (its frame count
  went back), so the same seeds give the same episode, byte for byte, and others differ.
- **Skill.** `novice`, `average` (default) and `expert` scale reaction time, noise and lapses.
  `average` is calibrated so that the mean score over 12 games (seeds 0-11) sits near the
  human tester's score of Mnih et al. 2015 (Nature DQN), Extended Data Table 2: Pong 9.3,
  Breakout 31.8, Freeway 29.6, Boxing 4.3 (as reported there for the human tester). The
  parameters that set the score (each game's noise scale, the lapse rate, the reaction time
  within the band above; Boxing's punch cue) were tuned against those; the holds are the
  measured human values.

Measured (`python -m benchmarks.human_scores`, 12 games, seeds 0-11, recorder seed 0):

    game      skill    games  mean   worst  best   human tester
    breakout  average  12     23.4   4      44     31.8
    freeway   average  12     27.9   24     31     29.6
    pong      average  12     7.5    3      14     9.3
    breakout  novice   6      15.8   4      36
    breakout  expert   6      36.0   20     43
    freeway   novice   6      25.0   23     28
    freeway   expert   6      30.2   27     32
    pong      novice   6      -1.0   -5     8
    pong      expert   6      7.8    3      10
    boxing    average  12     5.0    -10    13     4.3
    boxing    novice   6      -6.2   -17    0
    boxing    expert   6      1.5    -10    12

Pong: the scripted demonstrator's exact plans rely on one-step moves (a two-step tap moves
the paddle's controller 46 units, the paddle's reach is 19), and with taps of 2+ steps it
loses every point; so Pong has its own planner (`_pong_for_people` in recorder/scripted.py,
the `play` of Pong's entry), which plans as the scripted one does but only among the moves a
person holding keys can make. Its noise
scale (sd 0.25 RAM units; positions are whole units, so below about 0.2 it rounds away)
is what sets the score: sd 1 gives about -1, sd 0.5 about 0 to 3, sd 0.25 7.5. Expert is
only a little better than average at this scale (its noise rounds away; its quicker
reactions and fewer lapses are what remain).

Boxing: the scripted demonstrator (stand 16 beside and 10 above the opponent, punch within
6 units of there) wins by knockout; through the model it lost (about -11 over 4 games at
sd 0: seen late, an opponent that moves in bursts is out of place, and the computer
counter-punches). The simulated person punches on a looser cue, within `_BX_HUMAN_REACH`
(recorder/scripted.py) = 10 units of the spot (calibrated), which brings average to 2-6 for
noise sd 0-2. The noise
scale (sd 2) matters less than elsewhere (sd 0: 5.8, 2: 5.0, 4: 0.7 over 12 games), games
vary by about 6 points, and expert does not beat average over 12 games (1.8 vs 5.0).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from datasets.episode import Policy
from recorder.games import Ball, Cars, GameEntry, Opponent, reflect
from recorder.scripted import GAMES as SCRIPTED_GAMES

STEP_S = 4 / 60  # one agent step: frame skip 4 at 60 emulator frames/s (66.7 ms)
MIN_HOLD_STEPS = 2  # 133 ms: a deliberate key tap lasts ~100 ms or more
MAX_DELAY_STEPS = 19  # decisions kept for the reaction delay (1.27 s)
# The games the simulated people play: those of recorder/scripted.py's registry with a `Human`
GAMES: dict[str, GameEntry] = {n: e for n, e in SCRIPTED_GAMES.items() if e.human is not None}
# Reference human scores: Mnih et al. 2015, Extended Data Table 2 ("human tester")
HUMAN_REFERENCE: dict[str, float] = {n: e.human.reference for n, e in GAMES.items()}  # type: ignore


@dataclass(frozen=True)
class Skill:
    """A simulated player's parameters (times in seconds; `noise` scales each game's own)."""

    rt_median_s: float  # reaction time: lognormal median
    rt_sigma: float  # and shape (sd of log RT)
    hold_median_s: float  # key hold: lognormal median, at least MIN_HOLD_STEPS
    hold_sigma: float
    noise: float  # perceptual noise, x the game's scale (GAMES)
    lapses_per_min: float  # attention lapses per minute of play
    lapse_median_s: float  # lapse duration: lognormal median
    lapse_sigma: float
    lapse_keep: float  # probability that a lapse keeps the held key (else releases it)


SKILLS: dict[str, Skill] = {
    "average": Skill(
        rt_median_s=0.22, rt_sigma=0.25, hold_median_s=0.12, hold_sigma=0.3, noise=1.0,
        lapses_per_min=1.0, lapse_median_s=0.5, lapse_sigma=0.5, lapse_keep=0.5,
    ),
    # slower, noisier, more distracted; and quicker, steadier, more focused
    "novice": Skill(
        rt_median_s=0.28, rt_sigma=0.3, hold_median_s=0.15, hold_sigma=0.35, noise=2.0,
        lapses_per_min=3.0, lapse_median_s=0.7, lapse_sigma=0.5, lapse_keep=0.5,
    ),
    "expert": Skill(
        rt_median_s=0.19, rt_sigma=0.2, hold_median_s=0.12, hold_sigma=0.25, noise=0.5,
        lapses_per_min=0.5, lapse_median_s=0.4, lapse_sigma=0.5, lapse_keep=0.5,
    ),
}  # fmt: skip


def skill_params(skill: str) -> Skill:
    """The parameters of `skill`; ValueError names the known ones."""
    if skill not in SKILLS:
        raise ValueError(f"unknown skill {skill!r}; known: {', '.join(SKILLS)}")
    return SKILLS[skill]


def _steps(rng: np.random.Generator, median_s: float, sigma: float, size: Any = None) -> Any:
    """Lognormal durations (median `median_s`, shape `sigma`) rounded to whole steps."""
    return np.rint(median_s * np.exp(sigma * rng.standard_normal(size)) / STEP_S).astype(np.int64)


def reaction_delays(skill: Skill, rng: np.random.Generator, size: int) -> np.ndarray:
    """`size` reaction delays in steps, as the model draws them (1 .. MAX_DELAY_STEPS)."""
    return np.clip(_steps(rng, skill.rt_median_s, skill.rt_sigma, size), 1, MAX_DELAY_STEPS)


def hold_steps(skill: Skill, rng: np.random.Generator, size: int) -> np.ndarray:
    """`size` key holds in steps, as the model draws them (at least MIN_HOLD_STEPS)."""
    return np.maximum(_steps(rng, skill.hold_median_s, skill.hold_sigma, size), MIN_HOLD_STEPS)


class _SeenALE:
    """The emulator as the person sees it: `getRAM()` returns the perceived RAM of this step."""

    def __init__(self, ale: Any):
        self._ale = ale
        self.ram: np.ndarray = ale.getRAM()

    def getRAM(self) -> np.ndarray:  # noqa: N802 (ALE's name)
        return self.ram

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ale, name)


class _SeenEnv:
    """`env` with `ale` replaced by what the person sees (the demonstrator reads `env.ale`)."""

    def __init__(self, env: Any):
        self._env = env
        self.ale = _SeenALE(env.ale)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)


class _Perception:
    """What the person sees of `ram` now, from the RAM of the last steps (`history`, newest last).

    `sight` is the game's perception model (recorder/games.py). A `Ball` is where it was
    `delay` steps ago, carried forward along its motion then (off the walls), plus Gaussian
    noise of sd `sd` on each coordinate; an `Opponent` likewise, within the ring. `Cars`, which
    move at fixed speeds, are carried forward exactly and seen with a time-to-contact error.
    The player's own paddle, chicken or boxer is seen as it is now.
    """

    def __init__(self, sight: Ball | Opponent | Cars, sd: float):
        self.sight, self.sd = sight, sd
        if isinstance(sight, Cars):
            self.direction = np.array(sight.direction)
        self.reset()

    def reset(self) -> None:
        if isinstance(self.sight, Cars):
            lanes = len(self.sight.direction)
            self.car_error = np.zeros(lanes)  # time-to-contact fraction per lane
            self.car_distance = np.full(lanes, 1 << 20)

    def __call__(self, history: deque, delay: int, rng: np.random.Generator) -> np.ndarray:
        ram = history[-1].copy()
        sight = self.sight
        if isinstance(sight, Ball):
            bx, by = sight.x, sight.y
            k = len(history) - 1 - min(delay, len(history) - 1)  # the step it was seen
            old = history[k]
            if not old[by]:
                ram[by] = 0  # no ball was in play then
            else:
                pos = np.array([old[bx], old[by]], np.float64)
                if k > 0 and history[k - 1][by]:  # carry it forward along its motion then
                    before = history[k - 1]
                    pos += (len(history) - 1 - k) * (pos - [before[bx], before[by]])
                    lo, hi = sight.walls
                    pos[sight.axis] = reflect(pos[sight.axis], lo, hi)
                pos += self.sd * rng.standard_normal(2)
                ram[bx] = np.clip(np.rint(pos[0]), 0, 255)
                ram[by] = np.clip(np.rint(pos[1]), 1, 255)
        elif isinstance(sight, Opponent):
            ox, oy = sight.x, sight.y
            k = len(history) - 1 - min(delay, len(history) - 1)  # the step it was seen
            pos = history[k][[ox, oy]].astype(np.float64)
            if k > 0:  # carried forward along its motion then, no further than the ropes
                pos += (len(history) - 1 - k) * (pos - history[k - 1][[ox, oy]])
            pos += self.sd * rng.standard_normal(2)
            ram[[ox, oy]] = np.rint(np.clip(pos, *np.array(sight.bounds).T))
        else:
            x = ram[sight.x].astype(np.int64)
            centre = sight.column
            # how far each car must still drive to the player's column (lanes wrap at 160)
            distance = (self.direction * (centre - x)) % 160
            new_car = distance > self.car_distance + 40  # it passed: judge the next one afresh
            self.car_error[new_car] = self.sd * rng.standard_normal(int(new_car.sum()))
            self.car_distance = distance
            seen = distance * (1 + self.car_error)
            ram[sight.x] = np.rint(centre - self.direction * seen).astype(np.int64) % 160
        return ram


class HumanPlayer:
    """A policy `(obs, info) -> action`: the scripted demonstrator `game` played by a person.

    See the module docstring for the model; `skill` is a name in SKILLS or a Skill.
    """

    def __init__(self, game: str, skill: str | Skill, env: Any, seed: int = 0):
        if game not in GAMES:
            raise ValueError(f"unknown human game {game!r}; known: {', '.join(sorted(GAMES))}")
        self.game = game
        self.skill = skill_params(skill) if isinstance(skill, str) else skill
        self.seed = int(seed)
        self.env = env
        self._seen = _SeenEnv(env)
        entry = GAMES[game]
        human = entry.human
        assert human is not None and human.perception is not None  # GAMES holds human games
        if human.play is not None:  # played otherwise than through the demonstrator
            self._scripted = human.play(self._seen, self)
        else:
            self._scripted = entry.demonstrator(self._seen)
        self._perceive = _Perception(human.perception, human.noise * self.skill.noise)
        self.release = 0  # NOOP: no key pressed (action 0 in the minimal and full sets)
        self._lapse_p = self.skill.lapses_per_min * STEP_S / 60  # per step
        self._frame = 1 << 62
        self.lapsed_steps = 0  # steps spent in lapses this episode (for checks)

    def _new_episode(self) -> None:
        episode_seed = getattr(self.env, "np_random_seed", None)
        episode_seed = 0 if episode_seed is None or episode_seed < 0 else int(episode_seed)
        salt = sum(ord(c) << (8 * i) for i, c in enumerate(self.game))
        self.rng = np.random.default_rng([self.seed, episode_seed, salt])
        self._perceive.reset()
        self._history: deque[np.ndarray] = deque(maxlen=MAX_DELAY_STEPS + 2)
        self.key = self.release
        self.hold = 0  # steps the current key must still be held
        self.lapse = 0  # steps of the current lapse still to come
        self.delay = self._delay()
        self.next_hold = int(hold_steps(self.skill, self.rng, 1)[0])  # of the next key change
        self.lapsed_steps = 0

    def _delay(self) -> int:
        return int(reaction_delays(self.skill, self.rng, 1)[0])

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        frame = int(info.get("frame", 0))
        if frame <= self._frame:  # the emulator's frame count went back: a new episode
            self._new_episode()
        self._frame = frame
        self._history.append(self.env.ale.getRAM().copy())
        # the demonstrator runs every step on what is seen, so its trackers stay in step
        self._seen.ale.ram = self._perceive(self._history, self.delay, self.rng)
        wanted = int(self._scripted(obs, info))
        if self.lapse > 0:  # looking away: the key stays as it was left
            self.lapse -= 1
            self.lapsed_steps += 1
            return self.key
        if self.hold > 0:
            self.hold -= 1
            return self.key
        if self.rng.random() < self._lapse_p:
            s = self.skill
            self.lapse = max(int(_steps(self.rng, s.lapse_median_s, s.lapse_sigma)), MIN_HOLD_STEPS)
            if self.rng.random() >= s.lapse_keep:
                self.key = self.release
            self.lapse -= 1
            self.lapsed_steps += 1
            return self.key
        if wanted != self.key:  # a decision: press the new key, hold it, react anew next time
            self.key = wanted
            self.hold = self.next_hold - 1
            self.next_hold = int(hold_steps(self.skill, self.rng, 1)[0])
            self.delay = self._delay()
        return self.key


def make_human(game: str, skill: str, env: Any, seed: int = 0) -> Policy:
    """A simulated `skill` player of `game` (a name in GAMES) for `env`.

    `seed` is the recorder's seed; each episode's generator also takes its reset seed.
    """
    return HumanPlayer(game, skill, env, seed)


def with_skill(skill: str, **changes: float) -> Skill:
    """`skill`'s parameters with some changed (for calibration)."""
    return replace(skill_params(skill), **changes)
