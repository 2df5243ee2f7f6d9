"""Whether one update of a configuration fits in memory, checked before anything is allocated.

The floor counted here is the minibatch's states alone: each sample gathers three stacks
(s, s' and s_{t+n}) of uint8 frames and the network reads them in its compute dtype (float32,
or bfloat16 with `precision` bf16), so an update holds at least 3 x (1 + 4) bytes per stacked
value (3 x (1 + 2) in bf16). Activations, gradients and the replay buffer come
on top, so a configuration refused here could never have run.
"""

from __future__ import annotations

from datasets.preflight import available_bytes
from dqfd.config import PRECISIONS, Config

STATES_PER_SAMPLE = 3  # s, s' and s_{t+n}
BYTES_PER_VALUE = {"fp32": 1 + 4, "bf16": 1 + 2}  # the uint8 gather and its converted copy


def batch_bytes(cfg: Config, state_values: int) -> int:
    """The floor of one update's memory for states of `state_values` numbers each."""
    match cfg.precision:
        case "fp32" | "auto":  # auto: the larger
            per_value = BYTES_PER_VALUE["fp32"]
        case "bf16":
            per_value = BYTES_PER_VALUE["bf16"]
        case _:
            known = ", ".join(PRECISIONS)
            raise ValueError(f"unknown precision {cfg.precision!r}; known: {known}")
    return cfg.batch_size * STATES_PER_SAMPLE * state_values * per_value


def check_batch_memory(cfg: Config, state_values: int) -> None:
    """ValueError naming --batch-size and the memory an update needs when it cannot fit."""
    need = batch_bytes(cfg, state_values)
    have = available_bytes()
    if have is not None and need > have:
        raise ValueError(
            f"--batch-size {cfg.batch_size}: one update needs at least {need / 1e9:.1f} GB of "
            f"memory for its states alone, and {have / 1e9:.1f} GB is available"
        )
