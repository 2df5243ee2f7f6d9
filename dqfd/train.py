"""The training loop: pre-training on demos, then epsilon-greedy interaction with
`updates_per_step` updates per environment step (the paper's one; floor(t*R) by step t), with
checkpoints that resume bit for bit on CPU. With `augment="shift"` every sampled state is
randomly shifted (dqfd/augment.py) before the update.

Beta of the importance weights rises linearly from `beta0` to 1 over all updates of the run
(pre-training plus interaction); a resume that extends `steps` continues it linearly from its
current value to 1 at the new end. Rewards enter the buffer log-scaled; episode returns are
logged in game points. With `eval_every`, the greedy network (epsilon `eval_eps`) plays
`eval_games` games every `eval_every` units of the run's position (pre-training updates,
then pretrain_updates + interaction steps), at position 0, at the end of pre-training and at
the end of the run, in its own environments and random streams (training is bit for bit the
same with or without them); the games go to evals.csv. A Ctrl-C (SIGINT) finishes the current
update, writes a checkpoint and returns; `resume(run_dir)` continues it. The environment of a
checkpoint taken mid-episode is rebuilt by resetting with the episode's seed and replaying its
actions (the environment factory is deterministic for a seed and an action sequence).
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import shutil
import signal
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from datasets.diskfull import DiskFullError, disk_error
from datasets.env import EnvSettings, log_reward, make_env, resolve_game, settings_for
from dqfd.agent import Agent, FrameStack, state_shape
from dqfd.checkpoint import (
    CheckpointError,
    as_arrays,
    check_checkpoint,
    read_checkpoint,
    require_finite,
    save_checkpoint,
    save_model,
)
from dqfd.config import AUGMENTS, Config
from dqfd.holdout import agreement, split_demos, stacked_states
from dqfd.loss import BATCH_TERMS, LOSS_TERMS
from dqfd.machine import machine_record
from dqfd.memory import check_batch_memory, check_replay_memory
from dqfd.plan import (
    CALIBRATION,
    CALIBRATION_STEPS,
    HOLDOUT,
    LONG_RUN_S,
    PAPER_PRETRAIN,
    WARMUP,
    Clock,
    Plan,
    check_interval,
    fmt_hours,
    long_run_line,
)
from dqfd.precision import resolve_precision
from dqfd.runlog import ProgressDisplay, RunDir
from dqfd.verdict import Verdict, cut_games, demo_band

LOSS_PARTS = LOSS_TERMS
BATCH_PARTS = ("total", *BATCH_TERMS)  # summed over a log window, as tensors
Q_PARTS = ("q_max", "greedy", "agree")  # dqfd.agent.q_summary's, summed alike
# Config fields a resume may change: they extend the schedule or change only speed and logging.
RESUME_CHANGES = ("steps", "replay_threads", "log_every", "checkpoint_every")
SPACE_MARGIN = 1 << 18  # bytes a resume wants free beyond a new checkpoint and model
SLOWEST_UPDATE_S = 0.5  # no CPU of this kind is slower: a shorter run cannot take 12 hours


def beta_at(updates: int, total: int, start: tuple[int, float]) -> float:
    """Beta rising linearly from `start` = (update u0, beta b0) to 1 at update `total`."""
    u0, b0 = start
    frac = min(1.0, max(0, updates - u0) / max(1, total - u0))
    return b0 + (1.0 - b0) * frac


@dataclass
class TrainResult:
    run_dir: Path
    updates: int
    steps: int
    episodes: int
    interrupted: bool
    returns: list[float]  # game points of every finished training episode, in order
    verdict: str | None = None  # the verdict against the demonstrator, when one was made
    seconds: float = 0.0  # wall time the run has spent, its earlier sittings included


def episode_seed(seed: int, k: int) -> int:
    """Reset seed of the k-th training episode of a run with `seed`."""
    return int(np.random.SeedSequence([seed, 2, k]).generate_state(1)[0])


def load_demos(path: str | os.PathLike) -> tuple[EnvSettings, list[Any]]:
    """The recorded settings and every episode of a demo file."""
    from datasets.preflight import memory_problem
    from datasets.reader import DemoFile
    from datasets.validate import validate

    report = validate(path)
    if not report.ok:
        more = (
            f" (and {len(report.errors) - 1} more; see dqfd inspect)"
            if len(report.errors) > 1
            else ""
        )
        raise ValueError(f"{report.errors[0]}{more}")
    with DemoFile(path) as f:
        if len(f) == 0:
            raise ValueError(f"{path}: holds no episodes")
        need = sum(f.load_bytes(i) for i in range(len(f)))  # the whole file, before any of it
        problem = memory_problem(need, f"loading its {len(f)} episodes")
        if problem is not None:
            raise ValueError(f"{path}: {problem}")
        return f.settings, [f.load(i) for i in range(len(f))]


class Trainer:
    """One run: buffer, learner, environment and counters. Use `train()` or `resume()`."""

    def __init__(
        self,
        cfg: Config,
        run: RunDir,
        settings: EnvSettings,
        demo_episodes: list[Any],
        device: torch.device,
        progress: ProgressDisplay,
    ):
        from dqfd.replay import PrioritizedReplay

        self.cfg, self.run, self.settings, self.progress = cfg, run, settings, progress
        self.env = make_env(settings)
        obs_shape = tuple(self.env.observation_space.shape)
        self.frames = len(obs_shape) == 2
        stack = cfg.frame_stack if self.frames else 1
        check_batch_memory(cfg, int(np.prod(state_shape(obs_shape, stack))))  # before allocating
        frame_bytes = int(np.prod(obs_shape)) * (1 if self.frames else 4)
        demo_rows = sum(len(ep.observations) for ep in demo_episodes)
        check_replay_memory(cfg, frame_bytes, demo_rows)
        self.replay = PrioritizedReplay(
            capacity=cfg.replay_capacity,
            obs_shape=obs_shape,
            obs_dtype=np.dtype(np.uint8) if self.frames else np.dtype(np.float32),
            frame_stack=stack,
            n_step=cfg.n_step,
            gamma=cfg.gamma,
            alpha=cfg.alpha,
            eps_demo=cfg.eps_demo,
            eps_agent=cfg.eps_agent,
            demo_permanent=cfg.demo_permanent,
            seed=cfg.seed,
            gather_threads=cfg.replay_threads,
        )
        if demo_episodes:
            try:
                self.replay.add_demos(demo_episodes, reward_fn=log_reward)
            except MemoryError:  # lazily allocated: refused by the system only here
                raise ValueError(
                    f"--replay-capacity {cfg.replay_capacity}: the replay buffer cannot be "
                    "allocated (not enough memory); choose a smaller one"
                ) from None
        self.agent = Agent(cfg, state_shape(obs_shape, stack), self.env.action_space.n, device)
        self.augment_rng = np.random.default_rng([cfg.seed, 5])  # the shifts' draws
        self.augment = augmenter(cfg, self.frames, self.augment_rng)
        self.saved_at = 0  # the update of the last checkpoint
        self.stack = FrameStack(stack)
        self.steps = 0
        self.episodes = 0
        self.returns: list[float] = []
        self.recent: deque[float] = deque(maxlen=10)
        # the running episode (None between episodes)
        self.ep_seed: int | None = None
        self.ep_actions: list[int] = []
        self.ep_return = 0.0
        self.window = self._empty_window()
        self.last_losses = ""
        self.stop_requested = False
        self.beta_start = (0, cfg.beta0)  # moved by a resume that extends the schedule
        self.last_eval: int | None = None  # position of the last scheduled evaluation
        self.hook: Callable[[Trainer], None] | None = None
        self._t_window = time.monotonic()
        # the --hours plan, its held-out demo states and clock (None: a fixed schedule)
        self.plan: Plan | None = None
        self.holdout: tuple[np.ndarray, np.ndarray] | None = None
        self.clock = Clock()
        self.meta: dict[str, Any] = {}  # config.json as written
        self.demo_scores: list[float] = []  # the demonstrator's episode scores (the verdict)
        self.best_eval: dict[str, Any] | None = None  # the best scheduled evaluation so far

    # --- bookkeeping -----------------------------------------------------------------------
    @staticmethod
    def _empty_window() -> dict[str, Any]:
        return {"n": 0, "demo": 0, "samples": 0, "td": 0.0, "steps": 0, "q_max": 0.0,
                "greedy": 0, "agree": 0, **{k: 0.0 for k in LOSS_PARTS}}  # fmt: skip

    @property
    def updates(self) -> int:
        return self.agent.updates

    @property
    def phase(self) -> str:
        return "pretrain" if self.steps == 0 else "interact"

    @property
    def position(self) -> int:
        """The evaluation schedule's x: updates while pre-training, then pretrain_updates plus
        interaction steps (the update count too at the paper's one update per step)."""
        return self.updates if self.steps == 0 else self.cfg.pretrain_updates + self.steps

    def beta(self) -> float:
        return beta_at(self.updates, self.cfg.total_updates, self.beta_start)

    def reschedule(self, **changes: int) -> None:
        """Change the schedule (pretrain_updates, steps) from here on: beta goes on from where
        it is to 1 at the new end."""
        new = self.cfg.replace(**changes)
        if new.total_updates != self.cfg.total_updates:
            self.beta_start = (self.updates, self.beta())
        self.cfg = new

    def ready_to_learn(self) -> bool:
        if self.steps < self.cfg.learning_starts and self.phase == "interact":
            return False
        agent_count = len(self.replay) - self.replay.num_demo
        if self.cfg.demo_per_batch:
            return (
                self.replay.num_demo >= 1
                and agent_count >= self.cfg.batch_size - self.cfg.demo_per_batch
            )
        return len(self.replay) >= self.cfg.batch_size

    # --- one update ------------------------------------------------------------------------
    def learn(self) -> None:
        cfg = self.cfg
        # a fixed demo share (HER) only once there is agent data to mix in
        mixed = cfg.demo_per_batch > 0 and self.phase == "interact"
        batch = self.replay.sample(
            cfg.batch_size, self.beta(), demo_count=cfg.demo_per_batch if mixed else None
        )
        if self.augment is not None:
            batch = self.augment(batch)
        td, parts = self.agent.update(batch)
        if not np.isfinite(td).all():  # stop before a diverged state reaches a checkpoint
            raise CheckpointError(
                f"training diverged at update {self.updates}: the TD errors are not finite; "
                f"{self.run.checkpoint_path} is left as it was"
            )
        self.replay.update_priorities(batch.indices, td)
        w = self.window
        w["n"] += 1
        w["demo"] += int(np.count_nonzero(batch.is_demo))
        w["samples"] += len(batch.actions)
        w["td"] += float(td.mean())
        for k in (*BATCH_PARTS, *Q_PARTS):  # tensors: read once per log row, not every update
            if k in parts:
                w[k] = w[k] + parts[k]
        if self.updates % cfg.log_every == 0:
            self.log_row()

    def log_row(self) -> None:
        w = self.window
        n = max(w["n"], 1)
        now = time.monotonic()
        dt = max(now - self._t_window, 1e-9)
        demo_share = w["demo"] / max(w["samples"], 1)
        demo_fraction = self.replay.demo_fraction() if len(self.replay) else float("nan")
        losses = {k: float(w[k]) / n for k in BATCH_PARTS}
        if self.cfg.lambda_l2 > 0:  # J_L2 as it is now; the total adds it to the batch loss
            losses["l2"] = self.agent.l2_norm()
            losses["total"] += self.cfg.lambda_l2 * losses["l2"]
        row = {
            "phase": self.phase,
            "update": self.updates,
            "step": self.steps,
            "episode": self.episodes,
            "beta": self.beta(),
            **{f"loss_{k}": losses.get(k, 0.0) for k in LOSS_PARTS},
            "td_mean": w["td"] / n,
            "demo_share": demo_share,
            "demo_fraction": demo_fraction,
            "upsample_ratio": demo_share / demo_fraction if demo_fraction > 0 else float("nan"),
            **self.q_columns(),
            "updates_per_s": w["n"] / dt,
            "steps_per_s": w["steps"] / dt,
            "recent_return": float(np.mean(self.recent)) if self.recent else float("nan"),
        }
        self.run.log_metrics(row)
        self.last_losses = "loss " + " ".join(
            f"{k}={row['loss_' + k]:.3g}" for k in LOSS_PARTS if losses.get(k)
        )
        self.window = self._empty_window()
        self._t_window = now

    def q_columns(self) -> dict[str, float]:
        """The log window's Q-value columns: mean max_a Q over the sampled states, the
        commonest greedy action and its share of them, and the share of sampled demo states
        whose greedy action is the demonstrated one."""
        w = self.window
        counts = np.asarray(w["greedy"]).reshape(-1)
        top = int(counts.argmax())
        nan = float("nan")
        return {
            "q_mean": float(w["q_max"]) / w["n"] if w["n"] else nan,
            "greedy_top_action": top if counts.sum() else -1,
            "greedy_top_share": float(counts[top] / counts.sum()) if counts.sum() else nan,
            "demo_agreement": int(w["agree"]) / w["demo"] if w["demo"] else nan,
        }

    def show(self) -> None:
        losses = self.last_losses
        ret = f" return(last 10)={np.mean(self.recent):.1f}" if self.recent else ""
        if self.plan is not None:  # the planned end, from the budget and the time used
            end = time.time() + self.plan.budget_s - self.clock.used()
            losses = f"plan ends ~{time.strftime('%H:%M', time.localtime(end))}  {losses}"
        if self.phase == "pretrain":
            total = self.cfg.pretrain_updates
            if self.plan is not None and self.plan.pretrain_end is None:
                total = self.plan.cap  # at most; the agreement rule may end it sooner
            self.progress.update("pretrain", self.updates, total, "updates", losses)
        else:
            info = f"episodes={self.episodes}{ret}  {losses}"
            self.progress.update("interact", self.steps, self.cfg.steps, "steps", info)

    # --- the --hours plan ------------------------------------------------------------------
    def plan_step(self) -> None:
        """After a pre-training update of a planned run: the agreement check when due, and
        the end of pre-training when the rule says so (written to config.json and a
        checkpoint at once, so that a resume continues it)."""
        plan, u = self.plan, self.updates
        assert plan is not None and self.holdout is not None
        if u % plan.check_every == 0:
            plan.agreement.append([u, agreement(self.agent, *self.holdout)])
        if not plan.should_stop(u):
            return
        if plan.final_eval:  # the network's own games price the evaluations still due
            t0 = self.clock.used()
            res = self.evaluate_now()
            plan.eval_game_s = (self.clock.used() - t0) / len(res.scores)
            plan.eval_game_steps = max(plan.eval_game_steps, int(np.mean(res.lengths)))
        plan.decide(self.cfg, u, self.clock.used())
        self.reschedule(pretrain_updates=u, steps=int(plan.steps or 0))
        self.progress.print(f"plan: {plan.why}")
        self.write_meta()
        self.save_checkpoint()

    def plan_refit(self) -> None:
        """At the plan's refit step: the steps fitted again from the measured speed (written
        to config.json and a checkpoint at once)."""
        plan = self.plan
        assert plan is not None
        plan.refit(self.cfg, self.updates, self.steps, self.clock.used())
        self.reschedule(steps=int(plan.steps or 0))
        self.progress.print(f"plan: {plan.why.rsplit('; ', 1)[-1]}")
        self.write_meta()
        self.save_checkpoint()

    def write_meta(self) -> None:
        """config.json with the config and plan as they are now."""
        self.meta["config"] = self.cfg.to_dict()
        if self.plan is not None:
            self.meta["plan"] = {**self.plan.to_dict(), "used_s": self.clock.used()}
        self.run.write_config(self.meta)

    # --- scheduled evaluation --------------------------------------------------------------
    def eval_due(self) -> bool:
        """Whether the schedule asks for an evaluation now (not yet made at this position)."""
        every, p = self.cfg.eval_every, self.position
        if not every or p == self.last_eval:
            return False
        end_of_pretrain = self.steps == 0 and self.updates == self.cfg.pretrain_updates
        return p % every == 0 or end_of_pretrain

    def evaluate_now(self) -> Any:
        """Play `eval_games` greedy games of the current network, log them; the EvalResult."""
        from dqfd.evaluate import play

        cfg = self.cfg
        t0 = self.clock.used()
        res = play(self.agent.work, cfg.frame_stack, self.settings, cfg.eval_games, cfg.eval_eps,
                   cfg.seed, cfg.eval_max_steps or None, self.agent.device)  # fmt: skip
        p = self.position
        self.run.log_eval([
            {"position": p, "update": self.updates, "step": self.steps, "game": k,
             "return": float(r), "length": int(n)}
            for k, (r, n) in enumerate(zip(res.scores, res.lengths, strict=True))
        ])  # fmt: skip
        self.last_eval = p
        self.progress.print(
            f"eval at update {self.updates}, step {self.steps}: mean {res.mean:.1f} "
            f"(worst {min(res.scores):g}, best {res.best:g}) over {cfg.eval_games} game(s)"
        )
        if self.demo_scores:
            cut = cut_games(res.lengths, cfg.eval_max_steps)
            self.progress.print("  " + Verdict(self.demo_scores, res.scores, cut).line())
        n = 1 + (self.best_eval["of"] if self.best_eval else 0)  # evaluations so far
        if self.best_eval is None or res.mean > self.best_eval["mean"]:
            self.best_eval = {"position": p, "update": self.updates, "step": self.steps,
                              "mean": res.mean, "of": n}  # fmt: skip
            self.save_model(self.run.model_best_path)
        self.best_eval["of"] = n
        if self.plan is not None:
            self.plan.eval_s += self.clock.used() - t0
        return res

    # --- interaction -----------------------------------------------------------------------
    def start_episode(self) -> None:
        self.ep_seed = episode_seed(self.cfg.seed, self.episodes)
        self.ep_actions, self.ep_return = [], 0.0
        obs, _ = self.env.reset(seed=self.ep_seed)
        self.replay.begin_episode(obs)
        self.stack.reset(obs)

    def env_step(self) -> None:
        if self.ep_seed is None:
            self.start_episode()
        action = self.agent.act(self.stack.state, self.cfg.explore_eps)
        obs, reward, terminated, truncated, _ = self.env.step(action)
        self.ep_actions.append(action)
        self.ep_return += float(reward)
        self.replay.add(action, float(log_reward(reward)), obs, terminated, truncated)
        self.stack.push(obs)
        self.steps += 1
        self.window["steps"] += 1
        if terminated or truncated:
            self.returns.append(self.ep_return)
            self.recent.append(self.ep_return)
            self.run.log_episode(
                {"episode": self.episodes, "step": self.steps, "update": self.updates,
                 "return": self.ep_return, "length": len(self.ep_actions)}
            )  # fmt: skip
            self.episodes += 1
            self.ep_seed = None
        if self.ready_to_learn():  # the updates due at this step (a warm-up's are not made up)
            due = self.cfg.interaction_updates(self.steps)
            for _ in range(due - self.cfg.interaction_updates(self.steps - 1)):
                self.learn()

    def replay_running_episode(self) -> None:
        """Rebuild the environment and frame stack of a checkpoint taken mid-episode."""
        if self.ep_seed is None:
            return
        obs, _ = self.env.reset(seed=self.ep_seed)
        self.stack.reset(obs)
        for a in self.ep_actions:
            obs, *_ = self.env.step(a)
            self.stack.push(obs)

    # --- the loop --------------------------------------------------------------------------
    def loop(self) -> bool:
        """Run to the end of the schedule or a stop request; True if it was interrupted."""
        if self.eval_due():  # position 0 (or a resumed run's due evaluation)
            self.evaluate_now()
        while self.steps == 0 and self.updates < self.cfg.pretrain_updates:
            if self.stop_requested:
                return True
            self.learn()
            if self.plan is not None and self.plan.pretrain_end is None:
                self.plan_step()  # may end pre-training here (self.cfg changes)
            self.after_iteration()
        while self.steps < self.cfg.steps:
            if self.stop_requested:
                return True
            self.env_step()
            if self.plan is not None and self.plan.refit_at == self.steps:
                self.plan_refit()  # may change self.cfg.steps
            self.after_iteration()
        return self.stop_requested

    def after_iteration(self) -> None:
        """The end of a loop iteration (an update, or a step and its updates): the evaluation
        and the checkpoint when due, so that a checkpoint never falls inside an iteration."""
        if self.eval_due():
            self.evaluate_now()
        every = self.cfg.checkpoint_every
        if every and self.updates // every > self.saved_at // every:
            self.save_checkpoint()
        if self.hook is not None:
            self.hook(self)
        if (self.updates + self.steps) % 25 == 0:
            self.show()

    # --- checkpoints -----------------------------------------------------------------------
    def trainer_state(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "episodes": self.episodes,
            "returns": list(self.returns),
            "recent": list(self.recent),
            "ep_seed": self.ep_seed,
            "ep_actions": list(self.ep_actions),
            "ep_return": self.ep_return,
            "window": {k: plain_number(v) for k, v in self.window.items()},
            "beta_start": list(self.beta_start),
            "last_eval": self.last_eval,
            "best_eval": self.best_eval,
            "augment_rng": self.augment_rng.bit_generator.state,
            "plan": None
            if self.plan is None
            else {**self.plan.to_dict(), "used_s": self.clock.used()},  # fmt: skip
            "used_s": self.clock.used(),  # so a resumed run's seconds count every sitting
        }

    def save_checkpoint(self) -> None:
        """Write checkpoint.pt, then model.pt (`dqfd.checkpoint` owns what they hold)."""
        save_checkpoint(self.run.checkpoint_path, self.cfg.to_dict(), self.settings.to_json(),
                        self.agent.state_dict(), self.replay.state_dict(), self.trainer_state(),
                        self.updates)  # fmt: skip
        self.saved_at = self.updates
        self.save_model()
        self.run.flush()

    def save_model(self, path: Path | None = None) -> None:
        """Write model.pt (or `path`): the online network as it is now."""
        save_model(path or self.run.model_path, self.cfg.to_dict(), self.settings.to_json(),
                   self.agent.state_shape, self.agent.n_actions, self.agent.online.state_dict(),
                   self.updates, self.steps)  # fmt: skip

    def load_checkpoint(self, data: dict[str, Any]) -> None:
        self.agent.load_state_dict(data["agent"])
        self.replay.load_state_dict(as_arrays(data["replay"]))
        t = data["trainer"]
        self.steps, self.episodes = int(t["steps"]), int(t["episodes"])
        self.returns = list(t["returns"])
        self.recent = deque(t["recent"], maxlen=10)
        self.ep_seed = t["ep_seed"]
        self.ep_actions = list(t["ep_actions"])
        self.ep_return = float(t["ep_return"])
        self.window = {k: torch.tensor(v) if isinstance(v, list) else v
                       for k, v in t["window"].items()}  # fmt: skip
        self.window = {**self._empty_window(), **self.window}  # windows saved before q_*
        u0, b0 = t.get("beta_start", (0, self.cfg.beta0))
        self.beta_start = (int(u0), float(b0))
        self.last_eval = t.get("last_eval")
        self.best_eval = t.get("best_eval")
        self.saved_at = self.updates
        if "augment_rng" in t:
            self.augment_rng.bit_generator.state = t["augment_rng"]
        if t.get("plan") is not None:
            self.plan = Plan.from_dict(t["plan"])
        used = t.get("used_s", self.plan.used_s if self.plan is not None else 0.0)
        self.clock = Clock(float(used))  # checkpoints before "used_s" count this sitting only
        torch.set_rng_state(data["torch_rng"])
        self.replay_running_episode()


def plain_number(v: Any) -> int | float | list[int]:
    """A log window's value as checkpoints hold it: ints stay, 0-d tensors become floats,
    count vectors lists."""
    if isinstance(v, int):
        return v
    if isinstance(v, torch.Tensor) and v.ndim == 1:
        return [int(c) for c in v.tolist()]
    if isinstance(v, torch.Tensor) and not v.is_floating_point():
        return int(v)
    return float(v)


def augmenter(
    cfg: Config, frames: bool, rng: np.random.Generator
) -> Callable[[Any], Any] | None:
    """What `cfg.augment` does to each sampled batch (None: nothing); ValueError on a kind
    this does not know, or a shift of observations that are not frames."""
    from dqfd.augment import shift_batch

    match cfg.augment:
        case "none":
            return None
        case "shift":
            if not frames:
                raise ValueError(
                    "--augment shift shifts frames; this environment's observations are vectors"
                )
            return lambda batch: shift_batch(batch, rng)
        case other:
            raise ValueError(f"unknown augment {other!r}; known: {', '.join(AUGMENTS)}")


def _meta(cfg: Config, settings: EnvSettings, demos: str | None, preset: str) -> dict[str, Any]:
    return {
        "preset": preset,
        "config": cfg.to_dict(),
        "settings": settings.to_json(),
        "demos": None if demos is None else str(Path(demos).resolve()),
        "torch": torch.__version__,
        "python": platform.python_version(),
        **machine_record(torch.get_num_threads()),
    }


def read_run_config(run: RunDir) -> dict[str, Any]:
    """A run's config.json, checked: an object whose `config` is a valid Config, `settings`
    valid settings JSON, `demos` a path or null; ValueError names the file and the key."""
    meta = run.read_config()
    where = run.config_path
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: not a run config (a JSON {type(meta).__name__}, not an object)")
    for key in ("config", "settings"):
        if key not in meta:
            raise ValueError(f"{where}: not a run config (no {key!r})")
    if not isinstance(meta["config"], dict):
        raise ValueError(f"{where}: config: not an object")
    if not isinstance(meta["settings"], str):
        raise ValueError(f"{where}: settings: not a string of settings JSON")
    for key in ("demos", "preset"):
        if not isinstance(meta.get(key), (str, type(None))):
            raise ValueError(f"{where}: {key}: {meta[key]!r} is not a string or null")
    try:
        Config.from_dict(meta["config"])
        EnvSettings.from_json(meta["settings"])
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    return meta


# The columns of a run's CSV files that a resume or the curve parse, and how.
LOG_COLUMNS = {
    RunDir.METRICS: {"update": int, "step": int},
    RunDir.EPISODES: {"step": int, "return": float},
    RunDir.EVALS: {"position": int},
}


def check_logs(run: RunDir) -> None:
    """ValueError naming the file and line of the first CSV row a resume could not parse."""
    import csv

    for name, columns in LOG_COLUMNS.items():
        path = run.path / name
        if not path.exists():
            continue
        try:
            with path.open(newline="") as f:
                reader = csv.DictReader(f)
                for row in reader:
                    for column, parse in columns.items():
                        value = row.get(column)
                        try:
                            parse(value)
                        except (TypeError, ValueError):
                            what = "an integer" if parse is int else "a number"
                            raise ValueError(
                                f"{path}:{reader.line_num}: {column} {value!r} is not {what}; "
                                "fix or remove the row to resume"
                            ) from None
        except (OSError, UnicodeDecodeError, csv.Error) as e:
            raise ValueError(f"{path}: cannot be read ({e})") from None


def _install_sigint(trainer: Trainer) -> Any:
    def handler(signum: int, frame: Any) -> None:
        if trainer.stop_requested:  # a second Ctrl-C: stop now, without a checkpoint
            raise KeyboardInterrupt
        trainer.stop_requested = True

    try:
        return signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: no Ctrl-C handling
        return None


def _run(
    trainer: Trainer, title: str, verdict: bool = False, prepare: Callable[[], None] | None = None
) -> TrainResult:
    try:
        interrupted = _loop(trainer, verdict, prepare)
        if trainer.window["n"] and not interrupted:
            trainer.log_row()
        trainer.save_checkpoint()
        band = demo_band(trainer.demo_scores) if trainer.demo_scores else None
        trainer.run.plot(title, band)
    finally:  # the run directory's lock is released however the run ends
        trainer.run.close()
    text = None  # the verdict, for the caller to print (also under --quiet)
    if verdict and trainer.demo_scores and not interrupted:
        games = [r for r in trainer.run.read_evals() if int(r["position"]) == trainer.position]
        lengths = [int(r["length"]) for r in games]
        v = Verdict(trainer.demo_scores, [float(r["return"]) for r in games],
                    cut_games(lengths, trainer.cfg.eval_max_steps))  # fmt: skip
        text = v.text(f"at the end (update {trainer.updates}, step {trainer.steps})",
                      best=trainer.best_eval)  # fmt: skip
        if trainer.plan is not None:
            used, budget = trainer.clock.used(), trainer.plan.budget_s
            text += f"\nplan: {fmt_hours(used)} used of {fmt_hours(budget)}"
    if interrupted:
        trainer.progress.print(
            f"interrupted: checkpoint written; continue with --resume {trainer.run.path}"
        )
    return TrainResult(
        trainer.run.path,
        trainer.updates,
        trainer.steps,
        trainer.episodes,
        interrupted,
        list(trainer.returns),
        text,
        trainer.clock.used(),
    )


def _loop(
    trainer: Trainer, verdict: bool = False, prepare: Callable[[], None] | None = None
) -> bool:
    """The training loop with Ctrl-C handling and the progress display, after `prepare` (the
    calibration); True if interrupted."""
    previous = _install_sigint(trainer)
    trainer.progress.start()
    try:
        if prepare is not None:
            prepare()
        interrupted = trainer.loop()
        scheduled = trainer.cfg.eval_every or (verdict and trainer.demo_scores)
        if not interrupted and scheduled and trainer.last_eval != trainer.position:
            trainer.evaluate_now()  # the end of the run
        trainer.show()
        return interrupted
    finally:
        trainer.progress.stop()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def train(
    cfg: Config,
    out: str | os.PathLike,
    demos: str | os.PathLike | None = None,
    device: str | torch.device = "cpu",
    preset: str = "custom",
    progress: bool = True,
    hook: Callable[[Trainer], None] | None = None,
    hours: float | None = None,
    verdict: bool = False,
) -> TrainResult:
    """Train a fresh run into `out` (which must not hold a run already). `hours`: plan the
    run to end within that budget (`dqfd/plan.py`; its pretrain_updates and steps are the
    plan's). `verdict`: a run on demos ends with greedy games against the demonstrator's
    scores (`dqfd/verdict.py`), played at the end when the eval schedule has none there. A
    full disk raises DiskFullError (`No space left on device: PATH`)."""
    with disk_full_named(Path(out)):
        return _train(cfg, out, demos, device, preset, progress, hook, hours, verdict)


def _train(
    cfg: Config,
    out: str | os.PathLike,
    demos: str | os.PathLike | None,
    device: str | torch.device,
    preset: str,
    progress: bool,
    hook: Callable[[Trainer], None] | None,
    hours: float | None = None,
    verdict: bool = False,
) -> TrainResult:
    started = Clock.now()  # a plan's budget counts from here
    if cfg.needs_demos and demos is None:  # before the run directory is made
        raise ValueError(f"preset {preset} needs demos: give --demos FILE")
    if hours is not None and not (hours > 0 and math.isfinite(hours)):
        raise ValueError(f"--hours must be a positive number, got {hours}")
    if hours is not None and (demos is None or not cfg.use_demos or not cfg.pretrain_updates):
        raise ValueError(
            f"--hours plans pre-training on demos: preset {preset} "
            + ("has no demos to pre-train on" if demos is None else "does not pre-train")
            + "; size this run with --steps"
        )
    run = RunDir(out, resume=False)
    if demos is not None:
        settings, episodes = load_demos(demos)
        if cfg.game and resolve_game(cfg.game)[1] != settings.game:
            raise ValueError(
                f"--game {cfg.game} conflicts with {demos}, recorded on {settings.display_name}"
            )
        if not cfg.use_demos:
            episodes = []
    else:
        if not cfg.game:
            raise ValueError("without --demos, name the environment with --game")
        settings, episodes = settings_for(cfg.game), []
    if cfg.pretrain_updates > 0 and not episodes:
        raise ValueError("pre-training needs demos: give --demos or --pretrain-updates 0")
    scores = [float(ep.score) for ep in episodes]
    lengths = [ep.length for ep in episodes]
    holdout = None
    if hours is not None:  # the plan's held-out states; the schedule until it is calibrated
        pieces, pairs, actions = split_demos(episodes, HOLDOUT, seed=cfg.seed)
        stack = cfg.frame_stack if settings.kind == "atari" else 1
        holdout = (stacked_states(episodes, pairs, stack), actions)
        episodes = pieces
        cfg = cfg.replace(pretrain_updates=PAPER_PRETRAIN, steps=0)
    # `auto` is decided once, here, and the run keeps what it chose (a resume reuses it)
    chosen, why = resolve_precision(cfg.precision, torch.device(device), settings.kind == "atari")
    requested, cfg = cfg.precision, cfg.replace(precision=chosen)
    display = ProgressDisplay(progress)
    trainer = Trainer(cfg, run, settings, episodes, torch.device(device), display)
    display.print(_describe(cfg, settings, preset, demos, why))  # after every refusal
    trainer.hook = hook
    trainer.demo_scores = scores if verdict else []
    trainer.holdout = holdout
    trainer.meta = _meta(cfg, settings, None if demos is None else str(demos), preset)
    trainer.meta["precision"] = {"requested": requested, "chosen": chosen, "why": why}
    try:
        run.write_config(trainer.meta)  # takes the run's lock
        run.open_logs()

        def prepare() -> None:  # under the run's Ctrl-C handling; a stop waits for its end
            if hours is not None:
                start_plan(trainer, hours, lengths, verdict, Clock.now() - started)
            elif cfg.total_updates * SLOWEST_UPDATE_S > LONG_RUN_S:
                warn_long_run(trainer)

        return _run(trainer, f"{preset} on {settings.display_name}", verdict, prepare)
    finally:
        run.unlock()


def measure_speeds(trainer: Trainer) -> tuple[float, float, float]:
    """(seconds per update, per greedy acted step, per agreement check): the run's next
    WARMUP + CALIBRATION updates (real pre-training updates), timed after the warm-up, and
    CALIBRATION_STEPS greedy steps in an environment of the calibration's own."""
    if trainer.eval_due():  # the evaluation at position 0 comes before any update
        trainer.evaluate_now()
    for _ in range(WARMUP):
        trainer.learn()
    t0 = time.perf_counter()
    for _ in range(CALIBRATION):
        trainer.learn()
    update_s = (time.perf_counter() - t0) / CALIBRATION
    check_s = 0.0
    if trainer.holdout is not None:
        t0 = time.perf_counter()
        agreement(trainer.agent, *trainer.holdout)
        check_s = time.perf_counter() - t0
    env, stack, agent = make_env(trainer.settings), FrameStack(trainer.stack.stack), trainer.agent
    stack.reset(env.reset(seed=0)[0])
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(CALIBRATION_STEPS):
            action = int(agent.work(agent._states([stack.state[None]])).argmax())
            obs, _, terminated, truncated, _ = env.step(action)
            stack.push(obs)
            if terminated or truncated:
                stack.reset(env.reset(seed=0)[0])
    step_s = (time.perf_counter() - t0) / CALIBRATION_STEPS
    env.close()
    return update_s, step_s, check_s


def start_plan(
    trainer: Trainer, hours: float, lengths: list[int], verdict: bool, used_s: float
) -> None:
    """Calibrate, make the --hours plan (the demonstrator's episode `lengths` price the
    evaluation games; `used_s` were spent before it), say it and write it to config.json."""
    cfg = trainer.cfg
    trainer.clock = Clock(used_s)
    actions = trainer.holdout[1]
    plan = Plan(budget_s=hours * 3600.0, holdout_states=len(actions),
                majority=float(np.bincount(actions).max() / len(actions)),
                final_eval=bool(cfg.eval_every or verdict),
                updates_per_step=cfg.updates_per_step)  # fmt: skip
    trainer.plan = plan
    plan.agreement.append([trainer.updates, agreement(trainer.agent, *trainer.holdout)])
    update_s, step_s, check_s = measure_speeds(trainer)
    st = trainer.settings
    limit = cfg.eval_max_steps or st.max_episode_frames // max(st.frame_skip, 1)
    game_steps = int(min(limit, np.mean(lengths)))
    plan.calibrate(update_s, step_s, check_s, game_steps)
    plan.check_every = check_interval(plan.cap)
    plan.calibrate(update_s, step_s, check_s, game_steps)
    trainer.reschedule(pretrain_updates=plan.cap, steps=plan.initial_steps(trainer.cfg))
    trainer.progress.print(plan.describe())
    trainer.write_meta()


def warn_long_run(trainer: Trainer) -> None:
    """One line before a run whose schedule takes over 12 hours on this CPU (measured on the
    run's first updates); the run goes on."""
    update_s, step_s, _ = measure_speeds(trainer)
    line = long_run_line(trainer.cfg, update_s, step_s)
    if line is not None:
        trainer.progress.print(line)


def resume_conflicts(
    meta: dict[str, Any],
    device: str | torch.device,
    preset: str | None = None,
    demos: str | os.PathLike | None = None,
    options: dict[str, Any] | None = None,
) -> list[str]:
    """What a resume of the run whose config.json is `meta` refuses in the caller's `preset`,
    `demos` and config `options`, one line each in the words of the CLI's flags: a field
    outside RESUME_CHANGES must keep the run's value, and precision `auto` must resolve on
    `device` to the precision the run started with."""
    out = []
    if preset is not None and preset != meta.get("preset"):
        out.append(f"--preset {preset} differs from the run's preset {meta.get('preset')}")
    saved_demos = meta.get("demos")
    if demos is not None and (saved_demos is None or Path(demos).resolve() != Path(saved_demos)):
        out.append(f"--demos {demos} differs from the run's demo file {saved_demos}")
    saved = meta["config"]
    for name, value in (options or {}).items():
        if name == "precision":
            if value == "auto":  # what `auto` picks here, against what the run picked
                frames = EnvSettings.from_json(meta["settings"]).kind == "atari"
                value = resolve_precision("auto", torch.device(device), frames)[0]
            if value != saved.get("precision", "fp32"):
                out.append(
                    f"--precision {value}: this run trains in {saved.get('precision')} "
                    "and resumes only in the precision it started with (leave --precision out)"
                )
        elif name not in RESUME_CHANGES and saved.get(name) != value:
            flag = "--" + name.replace("_", "-")
            out.append(f"{flag} {value} differs from the run's {name}={saved.get(name)}")
    return out


def _refuse_conflicts(
    out: str | os.PathLike,
    meta: dict[str, Any],
    device: str | torch.device,
    preset: str | None,
    demos: str | os.PathLike | None,
    options: dict[str, Any] | None,
) -> None:
    conflicts = resume_conflicts(meta, device, preset, demos, options)
    if conflicts:
        raise ValueError(f"--resume {out}: {conflicts[0]}")


def check_resume(
    out: str | os.PathLike,
    device: str | torch.device = "cpu",
    preset: str | None = None,
    demos: str | os.PathLike | None = None,
    options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The config.json of the run in `out` when `resume` with these arguments would start it;
    else the ValueError `resume` would raise (see `resume_conflicts`). Writes nothing."""
    run = RunDir(out, resume=True)  # refused here if another process trains in it
    try:
        meta = read_run_config(run)
    finally:
        run.unlock()
    _refuse_conflicts(out, meta, device, preset, demos, options)
    return meta


def resume(
    out: str | os.PathLike,
    device: str | torch.device = "cpu",
    progress: bool = True,
    hook: Callable[[Trainer], None] | None = None,
    changes: dict[str, Any] | None = None,
    *,
    preset: str | None = None,
    demos: str | os.PathLike | None = None,
    options: dict[str, Any] | None = None,
    verdict: bool = False,
) -> TrainResult:
    """Continue the run in `out` from its checkpoint (a planned run, its plan; `verdict` as
    for `train`).

    `changes` may set the fields in RESUME_CHANGES, e.g. a larger `steps` to train longer.
    `preset`, `demos` and `options` (config fields, as `dqfd train` flags give them) are what
    the caller expects of the run: those in RESUME_CHANGES are changes, anything else that
    differs from the run is a ValueError (`resume_conflicts`), before anything is written.
    """
    changes = dict(changes or {})
    bad = sorted(set(changes) - set(RESUME_CHANGES))
    if bad:
        raise ValueError(
            f"a resumed run can change only {', '.join(RESUME_CHANGES)}, not {', '.join(bad)}"
        )
    options = dict(options or {})
    changes = {**{k: v for k, v in options.items() if k in RESUME_CHANGES}, **changes}
    run = RunDir(out, resume=True)  # holds the run's lock from here
    try:
        with disk_full_named(run.path):
            meta = read_run_config(run)
            _refuse_conflicts(out, meta, device, preset, demos, options)
            return _resume(run, meta, device, progress, hook, changes, verdict)
    finally:
        run.unlock()  # (the run released it already when it ran)


@contextlib.contextmanager
def disk_full_named(path: Path) -> Iterator[None]:
    """A write that fails for lack of space (OSError ENOSPC, or torch's and HDF5's
    RuntimeErrors that say so) raised as DiskFullError naming the file, else `path`."""
    try:
        yield
    except (OSError, RuntimeError) as e:
        full = disk_error(e, getattr(e, "filename", None) or path)
        if full is None:
            raise
        raise full from None


class _Snapshot:
    """The bytes of a run's config.json and CSV files before a resume writes, put back if the
    resume stops for lack of space: a failed resume leaves them as they were."""

    def __init__(self, run: RunDir):
        paths = (run.config_path, run.metrics_path, run.episodes_path, run.evals_path)
        self.saved = {p: p.read_bytes() for p in paths if p.exists()}

    def restore(self) -> None:
        for path, data in self.saved.items():
            now = path.read_bytes() if path.exists() else None
            if now == data:
                continue
            if now is not None and now.startswith(data):  # rows appended: cut them (no space)
                os.truncate(path, len(data))
                continue
            tmp = path.with_name(path.name + ".restore")
            try:
                tmp.write_bytes(data)
                os.replace(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)


def check_space(run: RunDir) -> None:
    """DiskFullError before a resume writes anything when the run's folder has less room than
    a new checkpoint and model need beside the old ones (they are replaced atomically)."""
    need = sum(p.stat().st_size for p in (run.checkpoint_path, run.model_path) if p.exists())
    need += SPACE_MARGIN
    free = shutil.disk_usage(run.path).free
    if free < need:
        raise DiskFullError(
            run.path,
            f"a checkpoint needs about {need / 2**20:.1f} MiB, {free / 2**20:.1f} MiB free",
        )


def _resume(
    run: RunDir,
    meta: dict[str, Any],
    device: str | torch.device,
    progress: bool,
    hook: Callable[[Trainer], None] | None,
    changes: dict[str, Any],
    verdict: bool = False,
) -> TrainResult:
    check_logs(run)  # before anything is written
    saved = Config.from_dict(meta["config"])
    settings = EnvSettings.from_json(meta["settings"])
    data = read_checkpoint(run.checkpoint_path)
    check_checkpoint(data, run.checkpoint_path)
    require_finite(data["agent"], run.checkpoint_path, "the network or optimizer state")
    cfg = Config.from_dict(data["config"])  # the config the saved state was trained with
    planned = data["trainer"].get("plan") is not None
    if planned:  # the plan's schedule is the checkpoint's (config.json may be a step ahead)
        saved = saved.replace(pretrain_updates=cfg.pretrain_updates, steps=cfg.steps)
    if saved.replace(**{k: getattr(cfg, k) for k in RESUME_CHANGES}) != cfg:
        raise ValueError(f"{run.checkpoint_path}: config differs from {run.config_path}")
    # changes made by an earlier resume that stopped before its first checkpoint, then these
    changes = {**{k: getattr(saved, k) for k in RESUME_CHANGES}, **changes}
    new = cfg.replace(**changes)
    done = int(data["trainer"]["steps"])
    if new.steps < done:
        raise ValueError(f"--steps {new.steps} is below the {done} steps this run has taken")
    episodes: list[Any] = []
    if cfg.use_demos:
        if not meta.get("demos") or not Path(meta["demos"]).exists():
            raise ValueError(f"{run.path}: the run's demo file {meta.get('demos')} is missing")
        demo_settings, episodes = load_demos(meta["demos"])
        if demo_settings != settings:
            raise ValueError(f"{meta['demos']}: settings differ from the run's")
    scores = [float(ep.score) for ep in episodes]
    holdout = None
    if planned:  # the same held-out states and training pieces as the run began with
        pieces, pairs, actions = split_demos(episodes, HOLDOUT, seed=cfg.seed)
        stack = cfg.frame_stack if settings.kind == "atari" else 1
        holdout = (stacked_states(episodes, pairs, stack), actions)
        episodes = pieces
    display = ProgressDisplay(progress)
    trainer = Trainer(new, run, settings, episodes, torch.device(device), display)
    trainer.load_checkpoint(data)
    trainer.holdout, trainer.meta = holdout, meta
    trainer.demo_scores = scores if verdict else []
    del data  # its tensors map the checkpoint file: unmap it before it is replaced
    check_space(run)
    snapshot = _Snapshot(run)
    try:
        return _resume_writing(run, trainer, meta, saved, cfg, new, hook, verdict)
    except (OSError, RuntimeError) as e:
        if disk_error(e, run.path) is not None:
            snapshot.restore()
        raise


def _resume_writing(
    run: RunDir,
    trainer: Trainer,
    meta: dict[str, Any],
    saved: Config,
    cfg: Config,
    new: Config,
    hook: Callable[[Trainer], None] | None,
    verdict: bool = False,
) -> TrainResult:
    """The part of a resume that writes to the run's folder."""
    if new.steps != cfg.steps:  # beta goes on from where it is to 1 at the new end
        u = trainer.updates
        trainer.beta_start = (u, beta_at(u, cfg.total_updates, trainer.beta_start))
    if new != saved:
        diff = {k: v for k, v in new.to_dict().items() if v != meta["config"][k]}
        meta["config"] = new.to_dict()
        meta.setdefault("resumed_with", []).append(
            {"update": trainer.updates, "step": trainer.steps, **diff}
        )
        run.write_config(meta)
    if trainer.plan is not None:  # config.json's plan as the checkpoint has it
        trainer.write_meta()
    trainer.hook = hook
    run.open_logs(
        purge_update=trainer.updates,
        purge_step=trainer.steps,
        purge_eval=-1 if trainer.last_eval is None else trainer.last_eval,
    )
    trainer.progress.print(
        f"resuming {run.path} at update {trainer.updates}, step {trainer.steps} "
        f"({meta.get('preset', 'custom')})"
        + (f", now to {new.steps} steps" if new.steps != cfg.steps else "")
    )
    title = f"{meta.get('preset', 'custom')} on {trainer.settings.display_name}"
    return _run(trainer, title, verdict)


def _describe(cfg: Config, settings: EnvSettings, preset: str, demos: Any, why: str) -> str:
    fields = " ".join(f"{k}={v}" for k, v in cfg.to_dict().items())
    src = f"demos {demos}" if demos is not None else "no demos"
    m = machine_record(torch.get_num_threads())
    return (
        f"dqfd train: preset {preset}, {settings.display_name}, {src}\n"
        f"machine: {m['cpu']}, {m['machine']}, {m['torch_threads']} torch threads\n"
        f"precision: {cfg.precision} ({why})\nconfig: {fields}"
    )
