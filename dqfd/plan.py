"""`dqfd train --hours H`: a run on demos that plans itself to end within H hours here.

The rule (every figure it uses is written into the plan, so it can be checked afterwards):

1. **Calibrate.** The run's first `CALIBRATION` pre-training updates (counted as pre-training
   like any other) are timed after `WARMUP` untimed ones: seconds per update. The network then
   plays `CALIBRATION_STEPS` greedy steps in an environment of its own (the run's environment
   and random streams are untouched): seconds per acted step, which also prices evaluation
   games, each taken as long as the demonstrator's mean episode (capped as evaluation caps it)
   or, when pre-training ends, as the network's last evaluation games if they were longer.
2. **Pre-train until the agreement stops improving.** `HOLDOUT` of the demo steps (blocks of
   100, `dqfd/holdout.py`) are kept out of the buffer. Every `check_every` updates the greedy
   action on them is compared with the demonstrator's. Pre-training ends at the first check at
   or after `MIN_PRETRAIN` updates where the best agreement (a new best must beat the old by
   `MIN_GAIN`) is as old as it was when it was reached, and at least `PATIENCE` updates old:
   u - u_best >= max(PATIENCE, u_best), once the best beats the share of the held-out states
   that playing the commonest action would get (by `MIN_GAIN`: the supervised loss's plateau
   is that action). It ends at the cap in any case: the updates that
   `PRETRAIN_SHARE` of the budget buys at the calibrated speed (at most the paper's 750,000).
3. **Interact for the rest.** When pre-training ends, the network is evaluated (when the run
   evaluates at all), which prices the games still due, and the interaction steps are what is
   left of the budget (less the run's time so far, from the start of `train` on, the
   evaluations still due and `RESERVE_S`) at the calibrated cost of a step (R =
   updates_per_step updates and one acted step). After a fifth of them (at most `REFIT_MAX`),
   they are fitted again at the speed measured since.

Each decision is written to config.json ("plan") when it is taken and saved in every
checkpoint; a resume continues the plan it reads and never remakes a decision already taken,
whatever its clock or CPU says. The time so far (`used_s`) counts every sitting of the run.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

from dqfd.config import Config

WARMUP = 10  # untimed first updates (allocations, caches)
CALIBRATION = 40  # timed updates
CALIBRATION_STEPS = 100  # timed greedy steps
HOLDOUT = 0.05  # share of the demo steps kept out of the buffer to judge the agreement on
MIN_PRETRAIN = 2_000  # no stop before this many updates (He init's plateau ends by ~1,000)
PATIENCE = 1_000  # updates without a new best before a stop
MIN_GAIN = 0.005  # a new best agreement must beat the old by this much
PRETRAIN_SHARE = 0.3  # the cap: this share of the budget at most goes to pre-training
PAPER_PRETRAIN = 750_000  # the paper's pre-training length, the cap's cap
RESERVE_S = 5.0  # seconds kept for the last checkpoint, model and curve
REFIT_SHARE, REFIT_MAX = 5, 20_000  # the steps are fitted again after a fifth of them (at most)
LONG_RUN_S = 12 * 3600.0  # a run planned longer than this says so before it starts


@dataclass
class Plan:
    """A run's time budget, the speeds measured for it and the decisions taken."""

    budget_s: float
    update_s: float = 0.0  # seconds per pre-training update, calibrated
    step_s: float = 0.0  # seconds per greedy acted step (no update), calibrated
    check_s: float = 0.0  # seconds per agreement check, calibrated
    eval_game_steps: int = 0  # steps an evaluation game is priced at
    final_eval: bool = False  # the run ends with an evaluation (a schedule, or the verdict)
    holdout_states: int = 0
    majority: float = 0.0  # share of the held-out states whose action is the commonest one
    cap: int = 0  # pre-training updates at most
    check_every: int = 100
    agreement: list[list[float]] = field(default_factory=list)  # [update, agreement] checks
    pretrain_end: int | None = None  # decided: the update pre-training ended at
    steps: int | None = None  # decided: interaction steps
    decided_s: float = 0.0  # the run's time when pre-training ended
    eval_game_s: float = 0.0  # seconds per evaluation game, measured when pre-training ended
    eval_s: float = 0.0  # seconds spent on evaluations so far
    eval_s_decided: float = 0.0  # ... when pre-training ended
    refit_at: int | None = None  # the interaction step at which the steps are fitted again
    measured_step_s: float = 0.0  # seconds per interaction step, measured then
    used_s: float = 0.0  # the run's time so far, every sitting (as of the last save)
    why: str = ""  # the decision in words
    updates_per_step: float = 1.0  # the run's R: updates an interaction step costs on average

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Plan:
        return cls(**data)

    # --- the rule --------------------------------------------------------------------------
    def calibrate(self, update_s: float, step_s: float, check_s: float, game_steps: int) -> None:
        """Set the measured speeds and the figures that follow from them."""
        self.update_s, self.step_s, self.check_s = update_s, step_s, check_s
        self.eval_game_steps = int(game_steps)
        per_update = update_s + check_s / self.check_every
        self.cap = int(min(PAPER_PRETRAIN, PRETRAIN_SHARE * self.budget_s / per_update))
        self.cap = max(self.cap, WARMUP + CALIBRATION)

    def best(self) -> tuple[int, float]:
        """(update, agreement) of the best check so far (a later one counts only if it beats
        the best by MIN_GAIN)."""
        u_best, a_best = int(self.agreement[0][0]), self.agreement[0][1]
        for u, a in self.agreement[1:]:
            if a >= a_best + MIN_GAIN:
                u_best, a_best = int(u), a
        return u_best, a_best

    def should_stop(self, update: int) -> bool:
        """Whether pre-training ends at this update (after its check, if one is due)."""
        if update >= self.cap:
            return True
        if update < min(MIN_PRETRAIN, self.cap) or not self.agreement:
            return False
        u_best, a_best = self.best()
        if a_best < self.majority + MIN_GAIN:  # still on the plateau of the commonest action
            return False
        return update - u_best >= max(PATIENCE, u_best)

    def step_cost(self) -> float:
        """Seconds per interaction step: measured once fitted again, else calibrated."""
        return self.measured_step_s or self.updates_per_step * self.update_s + self.step_s

    def eval_cost(self, games: int) -> float:
        return games * max(self.eval_game_s, self.eval_game_steps * self.step_s)

    def evaluations(self, cfg: Config, update: int, steps: int) -> int:
        """Evaluations still due from `update` on when `steps` follow: the schedule's (with
        `eval_every`) and the last one."""
        n = int(self.final_eval)
        if cfg.eval_every:
            n += (update + steps) // cfg.eval_every - update // cfg.eval_every
        return n

    def cost(self, cfg: Config, update: int, steps: int) -> float:
        """Seconds that `steps` interaction steps and the evaluations due take."""
        return steps * self.step_cost() + self.evaluations(cfg, update, steps) * self.eval_cost(
            cfg.eval_games
        )

    def decide_steps(self, cfg: Config, update: int, used_s: float) -> int:
        """The most interaction steps whose cost fits what is left of the budget after
        `used_s` (less RESERVE_S), pre-training having ended at `update`."""
        left = self.budget_s - used_s - RESERVE_S
        lo, hi = 0, max(0, int(left / self.step_cost())) + 1  # cost(lo) fits or lo = 0
        while hi - lo > 1:  # the cost grows with the steps: bisect for the last that fits
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if self.cost(cfg, update, mid) <= left else (lo, mid)
        return lo

    def decide(self, cfg: Config, update: int, used_s: float) -> None:
        """Record the end of pre-training at `update` and the steps that follow."""
        self.pretrain_end, self.used_s, self.decided_s = update, used_s, used_s
        self.eval_s_decided = self.eval_s
        self.steps = self.decide_steps(cfg, update, used_s)
        self.refit_at = min(self.steps // REFIT_SHARE, REFIT_MAX) if self.steps >= 500 else None
        if update >= self.cap:
            reason = f"the cap ({PRETRAIN_SHARE:.0%} of the budget)"
        else:
            u_best, a_best = self.best()
            reason = (
                f"the held-out agreement stopped improving (best {a_best:.3f} at update "
                f"{u_best}, none better by {MIN_GAIN} since)"
            )
        self.why = (
            f"pre-training ended at update {update}: {reason}; {self.steps} interaction steps "
            f"at {1 / self.step_cost():.1f}/s fill the {fmt_hours(self.budget_s - used_s)} left"
        )

    def refit(self, cfg: Config, update: int, steps_done: int, used_s: float) -> None:
        """Fit the steps again at interaction step `steps_done`, from the speed measured
        since pre-training ended (evaluations left out)."""
        spent = used_s - self.decided_s - (self.eval_s - self.eval_s_decided)
        # a measurement far off the calibrated cost is not believed
        calibrated = self.updates_per_step * self.update_s + self.step_s
        self.measured_step_s = min(max(spent / steps_done, calibrated / 5), calibrated * 5)
        before = self.steps
        self.steps = steps_done + self.decide_steps(cfg, update, used_s)
        self.why += (
            f"; at step {steps_done} the measured {1 / self.measured_step_s:.1f} steps/s "
            f"made it {self.steps} steps (from {before})"
        )

    def initial_steps(self, cfg: Config) -> int:
        """The steps the plan expects before pre-training has ended (if it runs to the cap)."""
        pre = self.cap * (self.update_s + self.check_s / self.check_every)
        return self.decide_steps(cfg, self.cap, pre)

    def describe(self) -> str:
        """The plan in two lines: what was measured and what the rule will do."""
        return (
            f"plan: {fmt_hours(self.budget_s)}; measured {1 / self.update_s:.1f} updates/s, "
            f"{1 / self.step_cost():.1f} interaction steps/s, evaluation games priced at "
            f"{self.eval_game_steps} steps ({self.eval_game_steps * self.step_s:.1f} s)\n"
            f"plan: pre-train until the greedy agreement on {self.holdout_states} held-out demo "
            f"states stops improving (checked every {self.check_every} updates; at least "
            f"{min(MIN_PRETRAIN, self.cap)}, at most {self.cap} updates), then interact for "
            f"the rest{self.ratio_words()}"
        )

    def ratio_words(self) -> str:
        """How many updates each interaction step gets, said where it is not the paper's 1."""
        r = self.updates_per_step
        return "" if r == 1 else f" with {r:g} updates per step"


def check_interval(cap: int) -> int:
    """Updates between agreement checks: about 50 checks up to the cap, 100 to 1,000."""
    return int(min(1000, max(100, cap // 50 // 100 * 100)))


def fmt_hours(seconds: float) -> str:
    """120 -> '2.0 min', 7200 -> '2.0 h'."""
    return f"{seconds / 60:.1f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def long_run_line(cfg: Config, update_s: float, step_s: float) -> str | None:
    """The warning a run without --hours prints when its schedule takes over 12 hours here."""
    total = cfg.total_updates * update_s + cfg.steps * step_s
    if total <= LONG_RUN_S:
        return None
    return (
        f"{cfg.pretrain_updates:,} pre-training updates and {cfg.steps:,} steps at "
        f"{1 / update_s:.1f} updates/s: about {total / 3600:.0f} h on this CPU; --hours 3 "
        "plans a run that fits an afternoon"
    )


class Clock:
    """Seconds a run has spent, across sittings: `used_before` from the checkpoint plus this
    sitting's monotonic time. Tests replace `now`."""

    def __init__(self, used_before: float = 0.0):
        self.used_before = used_before
        self.t0 = self.now()

    @staticmethod
    def now() -> float:
        return time.monotonic()

    def used(self) -> float:
        return self.used_before + self.now() - self.t0

