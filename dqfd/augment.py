"""DrQ's random shift of sampled frames (Kostrikov et al. 2020; `--augment shift`).

Each state of a minibatch (s_t, and independently s_{t+1} and s_{t+m}) is padded by `pad`
pixels on every side, the border replicating the edge pixels, and cropped back to its size
at an offset drawn uniformly from 0..2*pad on each axis, the same offset for the frames of
one state. Only what the learner samples is shifted; the agent acts on, and evaluations and
the held-out agreement score, the frames as they are.

Fast path (numba): each shifted frame is one contiguous window of a flat copy of the frames,
read at the offset dy*W + dx (numpy, one gather), whose border rows and columns, which that
read takes from the wrong place, are then set to the edge pixels (a compiled loop over the
border only). `shift_reference` is the same result by np.pad, for tests and installs without
numba.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from dqfd.replay import Batch
from dqfd.sumtree import HAVE_NUMBA, jit

SHIFT_PAD = 4  # DrQ's pad for 84x84 frames


def draw_offsets(rng: np.random.Generator, n: int, pad: int = SHIFT_PAD) -> np.ndarray:
    """(n, 2) int64 crop offsets (rows, columns), each uniform in 0..2*pad."""
    return rng.integers(0, 2 * pad + 1, size=(n, 2))


def shift_reference(states: np.ndarray, offsets: np.ndarray, pad: int = SHIFT_PAD) -> np.ndarray:
    """States (n, stack, H, W) padded by `pad` (edge replicate), each cropped at its offset."""
    n, _, h, w = states.shape
    padded = np.pad(states, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="edge")
    windows = sliding_window_view(padded, (h, w), axis=(2, 3))  # (n, stack, 2p+1, 2p+1, H, W)
    return windows[np.arange(n), :, offsets[:, 0], offsets[:, 1]]


def _fix_edges(out: np.ndarray, offsets: np.ndarray, pad: int) -> None:
    """Set each shifted frame's border, outside the part read from inside the frame, to the
    nearest pixel of that part (what edge padding gives)."""
    n, stack, h, w = out.shape
    for i in range(n):
        dy, dx = offsets[i, 0] - pad, offsets[i, 1] - pad
        y_lo, y_hi = max(0, -dy), min(h, h - dy)  # rows whose source row is in the frame
        x_lo, x_hi = max(0, -dx), min(w, w - dx)
        for c in range(stack):
            f = out[i, c]
            for y in range(y_lo, y_hi):
                v = f[y, x_lo]
                for x in range(x_lo):
                    f[y, x] = v
                v = f[y, x_hi - 1]
                for x in range(x_hi, w):
                    f[y, x] = v
            for y in range(y_lo):
                for x in range(w):
                    f[y, x] = f[y_lo, x]
            for y in range(y_hi, h):
                for x in range(w):
                    f[y, x] = f[y_hi - 1, x]


_fix_edges_jit = jit(_fix_edges)


def shift_states(
    parts: tuple[np.ndarray, ...], offsets: np.ndarray, pad: int = SHIFT_PAD
) -> np.ndarray:
    """The states of `parts` (each (B, stack, H, W) uint8), one after the other, each shifted
    at its row of `offsets` ((sum of B, 2)): (sum of B, stack, H, W), a new array."""
    n = sum(len(p) for p in parts)
    _, stack, h, w = parts[0].shape
    if not HAVE_NUMBA:  # pragma: no cover - numba is a dependency; the same result, slower
        return shift_reference(np.concatenate(parts), offsets, pad)
    hw = h * w
    margin = pad * w + pad  # the farthest a window reads before or after its frame
    flat = np.empty(n * stack * hw + 2 * margin, parts[0].dtype)
    frames = flat[margin : margin + n * stack * hw].reshape(n, stack, h, w)
    at = 0
    for p in parts:  # one copy of each part, not a loop over samples
        frames[at : at + len(p)] = p
        at += len(p)
    shift = (offsets[:, 0] - pad) * w + (offsets[:, 1] - pad)  # flat offset of each state
    starts = margin + np.arange(n * stack) * hw + np.repeat(shift, stack)
    out = sliding_window_view(flat, hw)[starts].reshape(n, stack, h, w)
    _fix_edges_jit(out, offsets, pad)
    return out


@dataclasses.dataclass
class StackedBatch(Batch):
    """A batch whose obs, next_obs and n_next_obs are the thirds of one block, `stacked`
    ((3B, ...), in the order the learner stacks them), which it then reads without a copy."""

    stacked: np.ndarray | None = None


def shift_batch(batch: Batch, rng: np.random.Generator, pad: int = SHIFT_PAD) -> StackedBatch:
    """A copy of `batch` (of frame stacks) whose obs, next_obs and n_next_obs are each shifted
    at offsets of their own."""
    parts = (batch.obs, batch.next_obs, batch.n_next_obs)
    b = len(batch.obs)
    out = shift_states(parts, draw_offsets(rng, 3 * b, pad), pad)
    fields = {**vars(batch), "obs": out[:b], "next_obs": out[b : 2 * b], "n_next_obs": out[2 * b :]}
    return StackedBatch(**fields, stacked=out)
