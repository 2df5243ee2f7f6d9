"""Every DQfD hyperparameter in one typed record, at the paper's defaults, and the presets.

A preset is a set of overrides of `Config`, never a code path of its own: the trainer reads
only the fields. `Config.to_json`/`from_json` round-trip the record through the run
directory's `config.json`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, fields
from typing import Any

# The values of each string field with a fixed set of them, checked by `Config.problems` and
# dispatched on by one function each, which raises on any other value (tests/test_kinds.py).
SUPERVISED_KINDS = ("margin", "cross_entropy")  # dqfd.loss.supervised_loss
TD_KINDS = ("huber", "mse")  # dqfd.loss.td_loss
PRECISIONS = ("auto", "fp32", "bf16")  # dqfd.precision.resolve_precision, dqfd.memory
INITS = ("auto", "he", "torch")  # dqfd.network.resolve_init, then initialize
AUGMENTS = ("none", "shift")  # dqfd.train.Trainer.augmenter
FIELD_KINDS = {"supervised": SUPERVISED_KINDS, "td_loss": TD_KINDS, "init": INITS,
               "precision": PRECISIONS, "augment": AUGMENTS}  # fmt: skip
UPDATES_PER_STEP_MAX = 64.0  # --updates-per-step above this would starve the environment
LOSS_WEIGHTS = ("lambda_dq", "lambda_nstep", "lambda_supervised", "lambda_l2")
# --seed of train: seeds torch.manual_seed and numpy's SeedSequence, which take any seed up to
# here (the reset seeds of games, which files store, are bounded by cli_support.RESET_SEED_MAX)
TRAIN_SEED_MAX = 2**63 - 1


def flag(name: str) -> str:
    """The command-line flag of a Config field: lambda_l2 -> --lambda-l2."""
    return "--" + name.replace("_", "-")


@dataclass(frozen=True)
class Config:
    """DQfD hyperparameters (Hester et al. 2018, defaults from its appendix and the notes)."""

    # --- schedule --------------------------------------------------------------------------
    pretrain_updates: int = 750_000  # k: updates on demo data only, before any interaction
    steps: int = 50_000_000  # environment steps of the interaction phase (200 x 250k)
    learning_starts: int = 0  # interaction steps before the first update (PDD DQN warm-up)
    updates_per_step: float = 1.0  # R: floor(t*R) updates by step t; 0.25: 1 per 4 steps (DQN)
    seed: int = 0  # seeds the network, exploration, replay sampling and episode resets
    # --- losses: J = lambda_dq*J_DQ + lambda_nstep*J_n + lambda_supervised*J_E + l2*J_L2 ----
    n_step: int = 10  # n of the n-step return
    gamma: float = 0.99  # discount
    lambda_dq: float = 1.0  # weight of J_DQ, the 1-step double-DQN TD loss
    lambda_nstep: float = 1.0  # l1: weight of J_n, the n-step double-DQN TD loss
    lambda_supervised: float = 1.0  # l2: weight of J_E, the supervised loss on demos
    lambda_l2: float = 1e-5  # l3: explicit l3 * sum(theta^2) over weights and biases
    supervised: str = "margin"  # "margin" (DQfD) or "cross_entropy" (ADET, imitation)
    margin: float = 0.8  # l(a_E, a): the large-margin loss's margin for a != a_E
    td_loss: str = "huber"  # "huber" (delta 1) or "mse"
    # --- replay ----------------------------------------------------------------------------
    use_demos: bool = True  # load the demo file into the buffer
    demo_permanent: bool = True  # demo slots are never overwritten (False: RBS)
    demo_per_batch: int = 0  # >0: exactly this many demo samples in every minibatch (HER)
    replay_capacity: int = 1_000_000  # agent transitions; demos are extra
    alpha: float = 0.4  # priority exponent: P(i) = p_i^alpha / sum_k p_k^alpha
    beta0: float = 0.6  # importance-weight exponent, annealed linearly to 1 over the run
    eps_demo: float = 1.0  # priority bonus of demo transitions
    eps_agent: float = 0.001  # priority bonus of agent transitions
    batch_size: int = 32  # transitions per update
    augment: str = "none"  # "shift": DrQ's random shift of sampled frames (pad 4, edge)
    frame_stack: int = 4  # frames per Atari state; vector observations are not stacked
    replay_threads: int = 1  # threads copying a batch's frames; 2 halve it on an idle machine
    # --- optimisation ----------------------------------------------------------------------
    lr: float = 6.25e-5  # Adam learning rate
    adam_eps: float = 1.5e-4  # Adam epsilon, paired with lr 6.25e-5 as in Rainbow
    grad_clip: float = 0.0  # max global grad norm; 0 disables (the paper does not clip)
    target_update: int = 10_000  # hard copy of the online net every this many updates
    # --- acting ----------------------------------------------------------------------------
    explore_eps: float = 0.01  # epsilon-greedy while interacting
    eval_eps: float = 0.001  # epsilon-greedy in dqfd eval
    eval_every: int = 0  # updates (then steps) between greedy evaluations in a run; 0: none
    eval_games: int = 3  # games per scheduled evaluation
    eval_max_steps: int = 0  # step limit of each evaluation game; 0: the settings' limit
    # --- network ---------------------------------------------------------------------------
    dueling: bool = True  # dueling heads (value + advantage)
    init: str = "auto"  # weight init: he (N(0, 2/fan_in)), torch (its defaults); auto: he for
    # the Atari network (it ends the supervised-loss plateau), torch for the vector MLP
    mlp_hidden: int = 128  # width of the vector-observation MLP
    mlp_layers: int = 2  # hidden layers of the vector-observation MLP
    channels_last: bool = True  # Atari network memory format (about 8% faster on CPU)
    precision: str = "auto"  # auto (bf16 where the CPU/GPU has bf16 matrix units), fp32, bf16
    # --- run -------------------------------------------------------------------------------
    log_every: int = 100  # updates between metric rows
    checkpoint_every: int = 50_000  # updates between checkpoints (and one at the end)
    game: str = ""  # environment when no demo file is given (PDD DQN)

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise ValueError("invalid config: " + "; ".join(problems))

    def problems(self) -> list[str]:
        """Every field out of its range, each named as its flag (`--lambda-l2 must be >= 0`),
        so that the command line, a preset and a config.json are checked alike."""
        problems = [
            f"{flag(f.name)} must be a finite number, got {getattr(self, f.name)}"
            for f in fields(self)
            if isinstance(getattr(self, f.name), float) and not math.isfinite(getattr(self, f.name))
        ]
        if problems:
            return problems  # the range checks below assume finite numbers
        for name, kinds in FIELD_KINDS.items():
            if getattr(self, name) not in kinds:
                problems.append(f"{flag(name)} must be one of {', '.join(kinds)}")
        for name in (
            "n_step",
            "batch_size",
            "frame_stack",
            "target_update",
            "log_every",
            "replay_threads",
            "eval_games",
            "replay_capacity",
            "mlp_hidden",
            "mlp_layers",
        ):
            if getattr(self, name) < 1:
                problems.append(f"{flag(name)} must be >= 1, got {getattr(self, name)}")
        for name in ("pretrain_updates", "steps", "learning_starts", "checkpoint_every",
                     "eval_every", "eval_max_steps", *LOSS_WEIGHTS, "margin", "grad_clip",
                     "alpha", "eps_demo", "eps_agent"):  # fmt: skip
            if getattr(self, name) < 0:
                problems.append(f"{flag(name)} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.seed <= TRAIN_SEED_MAX:
            problems.append(f"{flag('seed')} must be in 0..{TRAIN_SEED_MAX}, got {self.seed}")
        for name in ("lr", "adam_eps"):
            if getattr(self, name) <= 0:
                problems.append(f"{flag(name)} must be > 0, got {getattr(self, name)}")
        if all(getattr(self, name) == 0 for name in LOSS_WEIGHTS):
            problems.append(
                f"{', '.join(map(flag, LOSS_WEIGHTS))} are all 0: the loss would be 0 and "
                "nothing would be learned"
            )
        if not 0.0 < self.gamma <= 1.0:  # the replay's n-step returns need gamma > 0
            problems.append(f"{flag('gamma')} must be in (0, 1]")
        if not 0.0 <= self.beta0 <= 1.0:
            problems.append(f"{flag('beta0')} must be in [0, 1]")
        for name in ("explore_eps", "eval_eps"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                problems.append(f"{flag(name)} must be in [0, 1]")
        if not 0 < self.updates_per_step <= UPDATES_PER_STEP_MAX:
            problems.append(
                f"{flag('updates_per_step')} must be in (0, {UPDATES_PER_STEP_MAX:g}], "
                f"got {self.updates_per_step}"
            )
        if not 0 <= self.demo_per_batch <= self.batch_size:
            problems.append(f"{flag('demo_per_batch')} must be in [0, --batch-size]")
        return problems

    @property
    def needs_demos(self) -> bool:
        """Whether a run of this config needs a demo file."""
        return self.use_demos

    @property
    def total_updates(self) -> int:
        """Updates of a full run: pre-training plus `interaction_updates(steps)`."""
        return self.pretrain_updates + self.interaction_updates(self.steps)

    def interaction_updates(self, steps: int) -> int:
        """Updates due by interaction step `steps`: floor(steps * R), R = updates_per_step."""
        return math.floor(steps * self.updates_per_step)

    def replace(self, **changes: Any) -> Config:
        """A copy with `changes`; unknown names are a ValueError naming them."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(f"unknown config fields: {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Parse a dict written by `to_dict`; unknown keys and wrong types are errors."""
        if not isinstance(data, dict):
            raise ValueError(f"config is not an object (got {type(data).__name__})")
        hints = {f.name: f.type for f in fields(cls)}
        if "bf16" in data and "precision" not in data:  # written before `precision` existed
            data = {**data, "precision": "bf16" if data["bf16"] else "fp32"}
            del data["bf16"]
        unknown = sorted(set(data) - set(hints))
        if unknown:
            raise ValueError(f"unknown config fields: {', '.join(unknown)}")
        out = {}
        for name, value in data.items():
            kind = FIELD_TYPES[name]
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
                raise ValueError(f"config field {name} must be {kind.__name__}, got {value!r}")
            out[name] = value
        return cls(**out)

    @classmethod
    def from_json(cls, text: str) -> Config:
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("config is not a JSON object")
        return cls.from_dict(data)


def field_help() -> dict[str, str]:
    """Each field's trailing comment in this module's source ({} when the source is missing)."""
    import inspect
    import io
    import tokenize

    try:
        source = inspect.getsource(Config)
    except (OSError, TypeError):  # pragma: no cover - frozen or source-less installs
        return {}
    out = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT and (m := re.match(r"\s+(\w+):", tok.line)):
            out[m.group(1)] = tok.string.lstrip("#").strip()
    return out


# Python type of every field (the annotations are strings under `from __future__`).
FIELD_TYPES: dict[str, type] = {
    f.name: {"int": int, "float": float, "bool": bool, "str": str}[str(f.type)]
    for f in fields(Config)
}

# Each comparison of the paper as overrides of the DQfD defaults.
PRESETS: dict[str, dict[str, Any]] = {
    "dqfd": {},
    # Prioritized dueling double DQN with n-step returns: no demos at all.
    "pdd-dqn": {
        "use_demos": False,
        "pretrain_updates": 0,
        "lambda_supervised": 0.0,
        "lambda_l2": 0.0,
    },
    # Supervised imitation: cross-entropy on demo actions, same network and L2, no TD, no
    # interaction.
    "imitation": {
        "supervised": "cross_entropy",
        "lambda_dq": 0.0,
        "lambda_nstep": 0.0,
        "steps": 0,
    },
    # Replay buffer spiking: buffer starts full of demos that agent data overwrites.
    "rbs": {"demo_permanent": False, "pretrain_updates": 0, "lambda_supervised": 0.0},
    # Human experience replay: demos kept and a fixed share of every minibatch.
    "her": {"demo_per_batch": 8, "pretrain_updates": 0, "lambda_supervised": 0.0},
    # ADET: DQfD with cross-entropy in place of the large-margin loss.
    "adet": {"supervised": "cross_entropy"},
    "dqfd-no-supervised": {"lambda_supervised": 0.0},
    "dqfd-no-nstep": {"lambda_nstep": 0.0},
}


def preset(name: str, budget: dict[str, Any] | None = None, **overrides: Any) -> Config:
    """The config of preset `name`; ValueError names the presets.

    The one precedence rule, lowest first: the DQfD defaults, then `budget` (what every preset
    of a comparison gets alike, e.g. a testbed's steps and pretrain_updates), then what defines
    the preset (PDD DQN keeps pretrain_updates=0 and imitation steps=0 under any budget), then
    `overrides` (what the caller asks for this one run: `dqfd train`'s flags)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return Config().replace(**{**(budget or {}), **PRESETS[name], **overrides})
