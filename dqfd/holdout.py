"""Held-out demo states: the greedy policy's agreement with the demonstrator on demo steps the
learner never trained on.

`split_demos` holds out blocks of consecutive steps (drawn with a fixed seed) and cuts the rest
into pieces at the held-out blocks (each piece ends as a time-limit truncation, so no TD target
crosses a gap); `stacked_states` builds the held-out states as the buffer and `FrameStack`
stack them; `agreement` is the share of them on which argmax_a Q(s, a) is the demonstrator's
action. `benchmarks/bench_pretrain.py` and the `--hours` plan (`dqfd/plan.py`) use them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch


def split_demos(
    episodes: list[Any], holdout: float = 0.1, block: int = 100, seed: int = 0
) -> tuple[list[Any], np.ndarray, np.ndarray]:
    """(training pieces, held-out (episode, step) pairs as an (N, 2) array, their actions)."""
    rng = np.random.default_rng(seed)
    pieces, held = [], []
    for e, ep in enumerate(episodes):
        n = ep.length
        blocks = np.arange(0, n, block)
        k = max(1, int(round(holdout * len(blocks)))) if len(blocks) > 1 else 0
        out = np.zeros(len(blocks), bool)
        out[rng.choice(len(blocks), k, replace=False)] = True
        keep = np.ones(n, bool)
        for b in blocks[out]:
            keep[b : b + block] = False
            steps = np.arange(b, min(b + block, n))
            held.append(np.stack([np.full(len(steps), e), steps], 1))
        edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
        for lo, hi in zip(edges[::2], edges[1::2], strict=True):
            pieces.append(_piece(ep, int(lo), int(hi)))
    pairs = np.concatenate(held).astype(np.int64) if held else np.zeros((0, 2), np.int64)
    actions = np.array([episodes[e].actions[t] for e, t in pairs], np.int64)
    return pieces, pairs, actions


def _piece(ep: Any, lo: int, hi: int) -> Any:
    """Steps lo..hi-1 of `ep` as an episode; it ends as the original does only at its end."""
    term = np.asarray(ep.terminations[lo:hi], bool).copy()
    trunc = np.asarray(ep.truncations[lo:hi], bool).copy()
    if hi < ep.length:
        term[-1], trunc[-1] = False, True
    return dataclasses.replace(
        ep,
        observations=ep.observations[lo : hi + 1],
        actions=ep.actions[lo:hi],
        rewards=ep.rewards[lo:hi],
        terminations=term,
        truncations=trunc,
        lives=ep.lives[lo:hi],
        rgb=None,
    )


def stacked_states(episodes: list[Any], pairs: np.ndarray, stack: int) -> np.ndarray:
    """The states at (episode, step) `pairs`: the last `stack` frames up to the step, the
    episode's first frame repeated before its start (as the buffer and `FrameStack` do);
    vector observations (never stacked) as they are."""
    first = episodes[0].observations
    if first.ndim != 3:  # vectors: the state is the observation
        return np.stack([episodes[e].observations[t] for e, t in pairs]).astype(np.float32)
    out = np.empty((len(pairs), stack, *first.shape[1:]), np.uint8)
    for e in np.unique(pairs[:, 0]):
        rows = np.flatnonzero(pairs[:, 0] == e)
        t = pairs[rows, 1][:, None] + np.arange(-(stack - 1), 1)[None, :]
        out[rows] = episodes[e].observations[np.maximum(t, 0)]
    return out


def agreement(agent: Any, states: np.ndarray, actions: np.ndarray, chunk: int = 256) -> float:
    """Share of `states` on which the agent's greedy action is the demonstrator's."""
    hits = 0
    with torch.no_grad():
        for i in range(0, len(states), chunk):
            q = agent.work(agent._states([states[i : i + chunk]])).float()
            hits += int((q.argmax(1).cpu().numpy() == actions[i : i + chunk]).sum())
    return hits / len(states)
