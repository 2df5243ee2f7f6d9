"""Whether a run fits in memory, checked before anything is allocated: one update
(`check_batch_memory`) and the full replay buffer (`check_replay_memory`).

The floor counted here is the minibatch's states alone: each sample gathers three stacks
(s, s' and s_{t+n}) of uint8 frames and the network reads them in its compute dtype (float32,
or bfloat16 with `precision` bf16), so an update holds at least 3 x (1 + 4) bytes per stacked
value (3 x (1 + 2) in bf16). Activations, gradients and the replay buffer come
on top, so a configuration refused here could never have run.
"""

from __future__ import annotations

from datasets.preflight import available_bytes
from dqfd.config import PRECISIONS, Config

REPLAY_SLOT_OVERHEAD = 16 + 17  # bytes per replay slot besides its frame: record and trees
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


def total_memory() -> int | None:
    """This machine's memory and swap (MemTotal + SwapTotal), or None when unknown."""
    try:
        with open("/proc/meminfo") as f:
            kb = {k: int(v.split()[0]) for k, v in (line.split(":", 1) for line in f)}
        return (kb["MemTotal"] + kb.get("SwapTotal", 0)) * 1024
    except (OSError, ValueError, IndexError, KeyError):
        return None


def check_replay_memory(cfg: Config, frame_bytes: int, demo_rows: int) -> None:
    """ValueError naming --replay-capacity when the full buffer could never fit this machine's
    memory (it is allocated lazily, so a smaller excess is found only as it fills)."""
    need = (cfg.replay_capacity + demo_rows) * (frame_bytes + REPLAY_SLOT_OVERHEAD)
    have = total_memory()
    if have is not None and need > have:
        raise ValueError(
            f"--replay-capacity {cfg.replay_capacity}: the replay buffer needs "
            f"{need / 1e9:.4g} GB when full, more than this machine's {have / 1e9:.1f} GB of "
            "memory and swap"
        )
