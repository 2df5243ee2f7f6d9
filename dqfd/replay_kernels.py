"""The replay's record layout and the compiled loops that build a batch from it.

One 16-byte record per stored frame (see `dqfd.replay`), and two batch steps:

- `index_jit` / `index_numpy` (the same computation, numba loop or vectorized numpy, with the
  same arguments): each sample's frame ids for its s_t stack, s_{t+1} and s_{t+m} stack, and
  its scalars (action, rewards, discounts, demo flag);
- `copy_rows_par`: the threaded copy of those frames (numba only).

The first use compiles the loops (a few seconds, cached on disk afterwards).
"""

from __future__ import annotations

import sys

import numpy as np

from dqfd.sumtree import HAVE_NUMBA, jit, numba

# Record flag bits.
TERM = 1  # the step from this record terminated the episode
TRUNC = 2  # the step from this record truncated the episode (time limit, or cut by the caller)
DEMO = 4  # a demonstration record
NTERM = 8  # the episode terminated within this transition's n-step window
READY = 16  # this record is a sampleable transition

# Everything but the frame, one 16-byte record per frame: a sample touches one cache line.
RECORD = np.dtype(
    [
        ("act", np.int32),
        ("rew", np.float32),  # 1-step reward as stored
        ("nret", np.float32),  # n-step return
        ("nstep", np.uint8),  # m, the steps the n-step return covers
        ("back", np.uint8),  # steps since the episode's first frame, capped at 255
        ("flags", np.uint8),
    ],
    align=True,
)


def _index_loop(g, d, c, s, rec, gpow, gamma, idx, out_act, out_rew, out_nret, out_disc,
                out_ndisc, out_demo):  # fmt: skip  # pragma: no cover - compiled
    """Frame ids of each sample's s_t stack, s_{t+1} and s_{t+m} stack, and its scalars.

    Slots `g` of records `rec`: [0, d) hold demos, [d, d + c) the agent ring (wrapping);
    `s` frames per stack, `gpow[m]` = gamma^m. Results go into `idx` (B, 2s+1) and `out_*`.
    """
    for i in range(g.shape[0]):
        gi = g[i]
        x = rec[gi]
        b = np.int64(x.back)
        for j in range(s + 1):
            off = max(j - (s - 1), -b)
            idx[i, j] = d + (gi - d + off) % c if gi >= d else gi + off
        m = np.int64(x.nstep)
        r = d + (gi - d + m) % c if gi >= d else gi + m
        br = np.int64(rec[r].back)
        for j in range(s):
            off = max(j - (s - 1), -br)
            idx[i, s + 1 + j] = d + (r - d + off) % c if r >= d else r + off
        f = x.flags
        out_act[i] = x.act
        out_rew[i] = x.rew
        out_nret[i] = x.nret
        out_disc[i] = 0.0 if f & TERM else gamma
        out_ndisc[i] = 0.0 if f & NTERM else gpow[m]
        out_demo[i] = (f & DEMO) != 0


index_jit = jit(_index_loop)


def _wrap(g: np.ndarray, off: np.ndarray, d: int, c: int) -> np.ndarray:
    """Slot `off` records after slot g, within g's region (ring slots wrap)."""
    return np.where(g >= d, d + (g - d + off) % c, g + off)


def index_numpy(
    g: np.ndarray,
    d: int,
    c: int,
    s: int,
    rec: np.ndarray,
    gpow: np.ndarray,
    gamma: float,
    idx: np.ndarray,
    out_act: np.ndarray,
    out_rew: np.ndarray,
    out_nret: np.ndarray,
    out_disc: np.ndarray,
    out_ndisc: np.ndarray,
    out_demo: np.ndarray,
) -> None:
    """`index_jit`, vectorized over the batch (same arguments, same results)."""
    back = rec["back"][g].astype(np.int64)
    m = rec["nstep"][g].astype(np.int64)
    offs = np.maximum(np.arange(-(s - 1), 2)[None, :], -back[:, None])
    idx[:, : s + 1] = _wrap(g[:, None], offs, d, c)
    r = _wrap(g, m, d, c)
    offs_n = np.maximum(np.arange(-(s - 1), 1)[None, :], -rec["back"][r].astype(np.int64)[:, None])
    idx[:, s + 1 :] = _wrap(r[:, None], offs_n, d, c)
    fl = rec["flags"][g]
    out_act[:] = rec["act"][g]
    out_rew[:] = rec["rew"][g]
    out_nret[:] = rec["nret"][g]
    out_disc[:] = np.where(fl & TERM, 0.0, gamma)
    out_ndisc[:] = np.where(fl & NTERM, 0.0, gpow[m])
    out_demo[:] = (fl & DEMO) != 0


def _copy_rows_loop(src, idx, out, parts):  # pragma: no cover - compiled
    """out[i] = src[idx[i]] for rows of bytes, in `parts` contiguous chunks run in parallel.

    The chunk count picks the threads: numba.set_num_threads would also change torch's
    thread count, since both use the same OpenMP runtime.
    """
    n, w = idx.shape[0], src.shape[1]
    for p in numba.prange(parts):
        for i in range(p * n // parts, (p + 1) * n // parts):
            a, o = src[idx[i]], out[i]
            for q in range(w):
                o[q] = a[q]


copy_rows_par = (
    numba.njit(cache=True, nogil=True, parallel=True)(_copy_rows_loop) if HAVE_NUMBA else None
)


def max_copy_threads(backend: str) -> int:
    """The most threads `copy_rows_par` can use with `backend` (1 for numpy)."""
    return numba.config.NUMBA_NUM_THREADS if backend == "numba" else 1


def start_numba_threads() -> None:
    """Start numba's thread pool, keeping torch's thread count.

    Starting the pool sets OpenMP's thread count to numba's, and torch reads that same count.
    """
    from numba.np.ufunc import parallel

    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    parallel._launch_threads()
    if before is not None:
        torch.set_num_threads(before)
