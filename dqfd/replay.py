"""DQfD's prioritized replay: permanent demo slots plus a ring of agent transitions.

Storage holds one *record* per frame: record r keeps frame f_r and, unless f_r is the last
frame of its episode, the transition (f_r, a_r, r_r -> f_{r+1}). An episode of N steps takes
N+1 records; its last record is never sampled. Slot ids: [0, D) are the D demo records
(`demo_permanent=True`), [D, D+capacity) the agent ring. With `demo_permanent=False` (the RBS
baseline) D is 0 and demos are written into the ring like agent data.

Frame stacks and n-step targets are built by index at sample time and stop at episode
boundaries (the first frame of an episode is repeated). The n-step return and its length m
are computed once, when a transition becomes sampleable. An agent transition becomes
sampleable only when its n later steps exist or its episode has ended, so it is never
sampled with a partial target; that delays it by up to n steps. When the ring overwrites the
oldest records, the few transitions whose frame stacks would reach into overwritten frames
stop being sampleable.

Priorities (`dqfd.priorities`): new agent transitions and demos enter at the largest priority
seen so far (demos at least eps_demo + 1). Sampling draws each of the B slots independently
with P(i) = p_i^a / sum p^a. Importance weights are (N P(i))^-beta normalized by the largest
weight any sampleable transition could get (the smallest P over the buffer), as in Schaul et al.

Memory: one frame plus a 16-byte record per stored frame (`dqfd.replay_kernels`), plus the
sum/min tree (about 17 bytes per slot): 7089 B per Atari transition at 1M capacity. The
compiled (numba) loops do the tree walks and index arithmetic. Copying the 2*stack+1 frames
per sample is most of a sample's time and is bound by one core's memory bandwidth: numpy's
`take` does it on one thread, or, with `gather_threads=k > 1`, a compiled loop splits the
batch over k threads. The first use compiles the loops (a few seconds, cached on disk
afterwards).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from datasets.env import log_reward
from datasets.format import Episode
from dqfd.priorities import Priorities
from dqfd.replay_kernels import (
    DEMO,
    NTERM,
    READY,
    RECORD,
    TERM,
    TRUNC,
    copy_rows_par,
    index_jit,
    index_numpy,
    max_copy_threads,
    start_numba_threads,
)
from dqfd.sumtree import SumTree, resolve_backend

STATE_VERSION = 1


@dataclass
class Batch:
    """A sampled minibatch, numpy arrays in sampled order (never shuffled).

    `obs`, `next_obs` and `n_next_obs` may be views of one gathered block (they share memory).
    """

    obs: np.ndarray  # (B, stack, *frame) for frames; (B, d) for vectors
    actions: np.ndarray  # (B,) int64
    rewards: np.ndarray  # (B,) float32, 1-step reward as stored
    next_obs: np.ndarray  # like obs: s_{t+1}
    discounts: np.ndarray  # (B,) float32: gamma, or 0 if s_{t+1} is terminal
    n_returns: np.ndarray  # (B,) float32: sum_{k<m} gamma^k r_{t+k}
    n_next_obs: np.ndarray  # like obs: s_{t+m}
    n_discounts: np.ndarray  # (B,) float32: gamma^m, or 0 if terminated within m steps
    is_demo: np.ndarray  # (B,) bool
    weights: np.ndarray  # (B,) float32 importance weights
    indices: np.ndarray  # (B,) int64 slot ids, for update_priorities


class PrioritizedReplay:
    """Proportional prioritized replay over demo and agent transitions (see the module doc)."""

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        obs_dtype: np.dtype,
        frame_stack: int = 4,
        n_step: int = 10,
        gamma: float = 0.99,
        alpha: float = 0.4,
        eps_demo: float = 1.0,
        eps_agent: float = 0.001,
        demo_permanent: bool = True,
        seed: int = 0,
        backend: str = "auto",
        gather_threads: int = 1,
    ):
        """`backend`: "auto" (numba when installed), "numba" or "numpy".

        `gather_threads`: threads that copy a batch's frames (numba only; more than the
        machine's cores are capped). Two halve the copy on an idle 2-core machine, but a
        thread that has to wait for a busy core makes a sample slower, not faster.
        """
        obs_shape = tuple(int(s) for s in obs_shape)
        if not 1 <= n_step <= 255:
            raise ValueError(f"n_step must be in 1..255, got {n_step}")
        if not 1 <= frame_stack <= 255:
            raise ValueError(f"frame_stack must be in 1..255, got {frame_stack}")
        if len(obs_shape) == 1 and frame_stack != 1:
            raise ValueError(f"vector observations need frame_stack 1, got {frame_stack}")
        if capacity < n_step + frame_stack + 1:
            raise ValueError(
                f"capacity {capacity} is too small: it must be at least "
                f"n_step + frame_stack + 1 = {n_step + frame_stack + 1}"
            )
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        if alpha < 0 or eps_demo < 0 or eps_agent < 0:
            raise ValueError("alpha, eps_demo and eps_agent must be non-negative")
        self.capacity = int(capacity)
        self.obs_shape = obs_shape
        self.obs_dtype = np.dtype(obs_dtype)
        self.frame_stack = int(frame_stack)
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        self.alpha = float(alpha)
        self.eps_demo = float(eps_demo)
        self.eps_agent = float(eps_agent)
        self.demo_permanent = bool(demo_permanent)
        self.seed = int(seed)
        self.backend = resolve_backend(backend)
        self.gather_threads = gather_threads
        self._prio = Priorities(self.alpha, self.eps_demo, self.eps_agent, self.backend)
        self._rng = np.random.default_rng(seed)
        self._stacked = len(obs_shape) >= 2
        self._gpow = self.gamma ** np.arange(self.n_step + 1, dtype=np.float64)
        self._steps = np.arange(self.n_step)
        self._D = 0  # permanent demo records
        self._t = 0  # records ever written into the ring (monotone)
        self._n_ready = 0
        self._n_demo = 0
        self._open = False  # an agent episode is running
        self._e0 = 0  # monotone index of the running episode's first record
        self._len = 0  # steps of the running episode
        self._frames: np.ndarray | None = None

    @property
    def tree(self) -> SumTree | None:
        """The priorities' sum tree of p^alpha per slot (None before any data)."""
        return self._prio.tree

    @property
    def gather_threads(self) -> int:
        """Threads that copy a batch's frames (1 with the numpy backend)."""
        return self._gather_threads

    @gather_threads.setter
    def gather_threads(self, k: int) -> None:
        if int(k) < 1:
            raise ValueError(f"gather_threads must be at least 1, got {k}")
        self._gather_threads = min(int(k), max_copy_threads(self.backend))
        if self._gather_threads > 1:
            start_numba_threads()

    # ----------------------------------------------------------------- storage
    def _config(self) -> dict[str, Any]:
        return {
            "capacity": self.capacity,
            "obs_shape": list(self.obs_shape),
            "obs_dtype": self.obs_dtype.str,
            "frame_stack": self.frame_stack,
            "n_step": self.n_step,
            "gamma": self.gamma,
            "alpha": self.alpha,
            "eps_demo": self.eps_demo,
            "eps_agent": self.eps_agent,
            "demo_permanent": self.demo_permanent,
        }

    def _alloc(self, demo_records: int) -> None:
        """Allocate storage for `demo_records` demo records plus the agent ring (zeros, lazy)."""
        n = demo_records + self.capacity
        self._D = demo_records
        self._frames = np.zeros((n, *self.obs_shape), self.obs_dtype)
        self._frames2d = self._frames.reshape(n, -1)
        self._bytes2d = self._frames2d.view(np.uint8)  # rows of bytes, for the threaded copy
        self._rec = np.zeros(n, RECORD)
        self._act = self._rec["act"]  # field views
        self._rew = self._rec["rew"]
        self._nret = self._rec["nret"]
        self._nstep = self._rec["nstep"]
        self._back = self._rec["back"]
        self._flags = self._rec["flags"]
        self._prio.reset(n)

    def _arrays(self) -> dict[str, np.ndarray]:
        return {
            "frames": self._frames,
            "actions": self._act,
            "rewards": self._rew,
            "n_returns": self._nret,
            "n_steps": self._nstep,
            "back": self._back,
            "flags": self._flags,
        }

    @property
    def nbytes(self) -> int:
        """Bytes of every array the buffer holds (frames, per-record fields, tree)."""
        if self._frames is None:
            return 0
        return int(self._frames.nbytes + self._rec.nbytes + self._prio.nbytes)

    def _slot(self, k: np.ndarray | int) -> np.ndarray | int:
        """Slot id of monotone ring record k."""
        return self._D + k % self.capacity

    # ------------------------------------------------------------------- demos
    def _episode_records(
        self, ep: Episode, index: int, reward_fn: Callable[[np.ndarray], np.ndarray]
    ) -> dict[str, np.ndarray]:
        """The N+1 demo records of one episode, targets computed."""
        where = f"demo episode {index}"
        actions = np.asarray(ep.actions)
        n = int(actions.shape[0]) if actions.ndim == 1 else -1
        if n < 1:
            raise ValueError(f"{where}: needs a 1-D array of at least one action")
        obs = np.asarray(ep.observations)
        if obs.shape != (n + 1, *self.obs_shape):
            raise ValueError(
                f"{where}: observations have shape {obs.shape}, expected {(n + 1, *self.obs_shape)}"
            )
        if not np.can_cast(obs.dtype, self.obs_dtype, "same_kind"):
            raise ValueError(f"{where}: observations are {obs.dtype}, expected {self.obs_dtype}")
        term = np.asarray(ep.terminations, bool)
        trunc = np.asarray(ep.truncations, bool)
        raw = np.asarray(ep.rewards, np.float64)
        for name, arr in (("terminations", term), ("truncations", trunc), ("rewards", raw)):
            if arr.shape != (n,):
                raise ValueError(f"{where}: {name} has shape {arr.shape}, expected ({n},)")
        early = np.flatnonzero(term[:-1] | trunc[:-1])
        if early.size:
            raise ValueError(f"{where}: episode ends at step {early[0]} before its last step")
        if actions.min() < 0:
            raise ValueError(f"{where}: negative action at step {int(np.argmin(actions))}")
        r = np.asarray(reward_fn(raw), np.float64)
        if not np.all(np.isfinite(r)):
            raise ValueError(f"{where}: non-finite reward")
        nst = self.n_step
        k = np.arange(n)
        m = np.minimum(nst, n - k)
        windows = np.lib.stride_tricks.sliding_window_view(
            np.concatenate([r, np.zeros(nst - 1)]), nst
        )
        flags = np.full(n + 1, DEMO, np.uint8)
        flags[:n] |= READY
        if term[-1]:
            flags[n - 1] |= TERM
            flags[:n][k + m == n] |= NTERM
        else:  # a truncated (or unmarked) end bootstraps from the last frame
            flags[n - 1] |= TRUNC
        pad = np.zeros(1)
        return {
            "frames": obs,
            "actions": np.concatenate([actions, [0]]).astype(np.int32),
            "rewards": np.concatenate([r, pad]).astype(np.float32),
            "n_returns": np.concatenate([windows @ self._gpow[:nst], pad]).astype(np.float32),
            "n_steps": np.concatenate([m, [0]]).astype(np.uint8),
            "back": np.minimum(np.arange(n + 1), 255).astype(np.uint8),
            "flags": flags,
        }

    def add_demos(
        self, episodes: Iterable[Episode], reward_fn: Callable[[Any], Any] = log_reward
    ) -> None:
        """Add demonstration episodes (raw rewards, transformed by `reward_fn`).

        Must come before any agent data. Each frame is stored once; every demo transition
        enters at priority max(largest seen, eps_demo + 1).
        """
        if self._t > 0:
            raise ValueError("add_demos() must be called before any agent data is added")
        recs = [self._episode_records(ep, i, reward_fn) for i, ep in enumerate(episodes)]
        if not recs:
            return
        self._prio.admit_demos()
        if not self.demo_permanent:
            if self._frames is None:
                self._alloc(0)
            for rec in recs:
                t0 = self._t
                self._ring_write(rec)
                ks = t0 + np.flatnonzero(rec["flags"] & READY)
                self._make_ready(ks)
            return
        d_old = self._D
        total = d_old + sum(len(r["flags"]) for r in recs)
        old_arrays = None
        old_leaves = np.zeros(0)
        if d_old:  # demos added by an earlier call keep their records and priorities
            old_arrays = {k: v[:d_old].copy() for k, v in self._arrays().items()}
            old_leaves = self.tree.leaves[:d_old].copy()
        self._frames = None
        self._alloc(total)
        arrays = self._arrays()
        pos = 0
        if old_arrays is not None:
            for name, a in old_arrays.items():
                arrays[name][:d_old] = a
            pos = d_old
        for rec in recs:
            n1 = len(rec["flags"])
            for name, a in rec.items():
                arrays[name][pos : pos + n1] = a
            pos += n1
        ready = (self._flags[:total] & READY) != 0
        self._prio.rebuild(old_leaves, enter=np.flatnonzero(ready))
        self._n_ready = self._n_demo = int(ready.sum())

    # ------------------------------------------------------------------- agent
    def _ensure_storage(self) -> None:
        if self._frames is None:
            self._alloc(0)

    def _check_obs(self, obs: np.ndarray, what: str) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.shape != self.obs_shape:
            raise ValueError(f"{what}: observation shape {obs.shape}, expected {self.obs_shape}")
        return obs

    def _clear(self, slots: np.ndarray) -> None:
        """Make `slots` unsampleable (their priority goes to 0)."""
        fl = self._flags[slots]
        ready = (fl & READY) != 0
        if ready.any():
            s = slots[ready]
            self._n_ready -= int(ready.sum())
            self._n_demo -= int(((fl[ready] & DEMO) != 0).sum())
            self._flags[s] &= ~np.uint8(READY)
            self._prio.clear(s)

    def _lookback_ok(self, ks: np.ndarray) -> np.ndarray:
        """Whether the frames that transitions `ks` (monotone) stack are still in the ring."""
        oldest = max(0, self._t - self.capacity)
        s1 = self.frame_stack - 1
        g = self._slot(ks)
        ok = ks - np.minimum(self._back[g], s1) >= oldest
        r = ks + self._nstep[g]
        ok &= r - np.minimum(self._back[self._slot(r)], s1) >= oldest
        ok &= r < self._t
        return ok

    def _ring_write(self, rec: dict[str, np.ndarray]) -> None:
        """Write records at the ring's head, overwriting the oldest ones."""
        c = self.capacity
        n = len(rec["flags"])
        keep = min(n, c)
        start = self._t + n - keep
        slots = self._slot(start + np.arange(keep))
        self._clear(slots)
        arrays = self._arrays()
        for name, a in rec.items():
            arrays[name][slots] = a[n - keep :]
        self._flags[slots] &= ~np.uint8(READY)  # `_make_ready` sets it, and counts
        self._t += n
        oldest = self._t - c
        if oldest > 0:  # transitions whose stacks now reach into overwritten frames
            ks = oldest + np.arange(self.frame_stack - 1)
            ks = ks[ks < self._t]
            bad = ks[~self._lookback_ok(ks)]
            if bad.size:
                self._clear(self._slot(bad))

    def _make_ready(self, ks: np.ndarray) -> None:
        """Make ring transitions `ks` (monotone) sampleable at the entry priority."""
        ks = ks[self._lookback_ok(ks)]
        if ks.size == 0:
            return
        g = self._slot(ks)
        fl = self._flags[g]
        self._flags[g] = fl | READY
        self._n_ready += ks.size
        self._n_demo += int(((fl & DEMO) != 0).sum())
        self._prio.enter(g)

    def _finalize(self, lo: int, hi: int, end: int, terminated: bool) -> None:
        """Compute n-step targets of ring transitions lo..hi-1 of an episode that ended.

        `end` is the monotone index of the episode's last record.
        """
        if hi <= lo:
            return
        nst = self.n_step
        ks = np.arange(lo, hi)
        m = np.minimum(nst, end - ks)
        steps = np.arange(nst)
        r = self._rew[self._slot(ks[:, None] + steps)].astype(np.float64)
        nret = np.where(steps < m[:, None], r, 0.0) @ self._gpow[:nst]
        g = self._slot(ks)
        self._nret[g] = nret
        self._nstep[g] = m
        if terminated:
            self._flags[g[ks + m == end]] |= NTERM
        self._make_ready(ks)

    def _unready_one(self, g: int, flags: int) -> None:
        """`_clear` for one slot whose flags are `flags` (READY set)."""
        self._n_ready -= 1
        self._n_demo -= 1 if flags & DEMO else 0
        self._flags[g] = flags & ~READY
        self._prio.clear_one(g)

    def _write_one(self, frame: np.ndarray, back: int) -> None:
        """Write one record at the ring's head (the per-step agent path)."""
        c, t, d = self.capacity, self._t, self._D
        g = d + t % c
        f = int(self._flags[g])
        if f & READY:
            self._unready_one(g, f)
        self._frames[g] = frame
        self._rec[g] = (0, 0.0, 0.0, 0, min(back, 255), 0)
        self._t = t = t + 1
        oldest = t - c
        if oldest > 0:  # transitions whose stacks now reach into the overwritten frame
            s1 = self.frame_stack - 1
            for dd in range(s1):
                gk = d + (oldest + dd) % c
                f = int(self._flags[gk])
                if f & READY and min(int(self._back[gk]), s1) > dd:
                    self._unready_one(gk, f)

    def _finalize_one(self, k: int) -> None:
        """Make running-episode transition k (monotone), whose n later steps exist, sampleable."""
        nst, c, d = self.n_step, self.capacity, self._D
        g = d + k % c
        r = self._rew[d + (k + self._steps) % c]
        self._nret[g] = float(r @ self._gpow[:nst])
        self._nstep[g] = nst
        if k - min(int(self._back[g]), self.frame_stack - 1) < self._t - c:
            return  # its stack already reaches into overwritten frames
        self._flags[g] |= READY
        self._n_ready += 1
        self._prio.enter_one(g)

    def _close_truncated(self) -> None:
        """End the running episode as truncated (bootstrap from its last frame)."""
        cur = self._t - 2  # its last transition
        self._flags[self._slot(cur)] |= TRUNC
        lo = max(self._e0, cur - self.n_step + 2)
        self._finalize(lo, cur + 1, end=cur + 1, terminated=False)

    def begin_episode(self, obs: np.ndarray) -> None:
        """Start an agent episode with its reset frame.

        A still running episode is closed as truncated (it bootstraps from its last frame).
        """
        obs = self._check_obs(obs, "begin_episode")
        self._ensure_storage()
        if self._open and self._len == 0:
            self._frames[self._slot(self._t - 1)] = obs
            return
        if self._open:
            self._close_truncated()
        self._write_one(obs, 0)
        self._e0 = self._t - 1
        self._len = 0
        self._open = True

    def add(
        self, action: int, reward: float, next_obs: np.ndarray, terminated: bool, truncated: bool
    ) -> None:
        """Store one agent step from the current frame (reward already transformed)."""
        if not self._open:
            raise ValueError("add() needs begin_episode() first (or after the episode ended)")
        next_obs = self._check_obs(next_obs, "add")
        if not np.isfinite(reward):
            raise ValueError(f"add: non-finite reward {reward}")
        if int(action) < 0:
            raise ValueError(f"add: negative action {action}")
        cur = self._t - 1
        g = self._slot(cur)
        self._act[g] = int(action)
        self._rew[g] = float(reward)
        self._flags[g] |= (TERM if terminated else 0) | (TRUNC if truncated else 0)
        self._write_one(next_obs, self._len + 1)
        self._len += 1
        if terminated or truncated:
            lo = max(self._e0, cur - self.n_step + 1)
            self._finalize(lo, cur + 1, end=cur + 1, terminated=bool(terminated))
            self._open = False
        else:
            k = cur - self.n_step + 1
            if k >= self._e0:
                self._finalize_one(k)

    # ---------------------------------------------------------------- sampling
    def __len__(self) -> int:
        return self._n_ready

    @property
    def num_demo(self) -> int:
        """Demo transitions that can be sampled."""
        return self._n_demo

    def demo_fraction(self) -> float:
        """Demo transitions / all sampleable transitions."""
        return self._n_demo / self._n_ready if self._n_ready else 0.0

    def sample(self, batch_size: int, beta: float, demo_count: int | None = None) -> Batch:
        """Draw `batch_size` transitions with probability proportional to priority^alpha.

        `demo_count=k` draws exactly k from the demo slots and the rest from the agent slots
        (each part proportional within its region); the weights use each draw's real
        probability (k/B) p_i^a / sum_demo or ((B-k)/B) p_i^a / sum_agent.
        """
        b = int(batch_size)
        if b < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        if self._n_ready == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if self._prio.total <= 0:
            raise ValueError("every priority is zero (eps_agent=0 and zero TD errors?)")
        if demo_count is None:
            slots, weights = self._prio.sample(self._rng, b, float(beta))
        else:
            if not self.demo_permanent:
                raise ValueError("demo_count needs demo_permanent=True (demos in their own slots)")
            slots, weights = self._prio.sample_split(
                self._rng, b, int(demo_count), self._D, float(beta)
            )
        return self._gather(slots, weights.astype(np.float32))

    def _gather(self, g: np.ndarray, weights: np.ndarray | None = None) -> Batch:
        """The batch for slots `g` with importance weights `weights` (float32; ones if None)."""
        s = self.frame_stack
        b = g.shape[0]
        if weights is None:
            weights = np.ones(b, np.float32)
        idx = np.empty((b, 2 * s + 1), np.int64)
        actions = np.empty(b, np.int64)
        rewards, n_returns = np.empty(b, np.float32), np.empty(b, np.float32)
        discounts, n_discounts = np.empty(b, np.float32), np.empty(b, np.float32)
        is_demo = np.empty(b, bool)
        outs = (idx, actions, rewards, n_returns, discounts, n_discounts, is_demo)
        index = index_jit if self.backend == "numba" else index_numpy
        index(g, self._D, self.capacity, s, self._rec, self._gpow, self.gamma, *outs)
        block = self._copy_frames(idx.ravel()).reshape(b, 2 * s + 1, *self.obs_shape)
        if self._stacked:
            obs, next_obs, n_next = block[:, :s], block[:, 1 : s + 1], block[:, s + 1 :]
        else:
            obs, next_obs, n_next = block[:, 0], block[:, 1], block[:, 2]
        return Batch(
            obs=obs,
            actions=actions,
            rewards=rewards,
            next_obs=next_obs,
            discounts=discounts,
            n_returns=n_returns,
            n_next_obs=n_next,
            n_discounts=n_discounts,
            is_demo=is_demo,
            weights=weights,
            indices=g,
        )

    def _copy_frames(self, rows: np.ndarray) -> np.ndarray:
        """The frames at record ids `rows`, copied: shape (len(rows), *obs_shape)."""
        if self.gather_threads == 1:
            return self._frames2d.take(rows, axis=0)
        out = np.empty((rows.size, *self.obs_shape), self.obs_dtype)
        flat = out.reshape(rows.size, -1).view(np.uint8)
        copy_rows_par(self._bytes2d, rows, flat, self.gather_threads)
        return out

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set p = |delta| + (eps_demo if the slot holds a demo else eps_agent).

        Slots that stopped being sampleable since they were drawn are left alone.
        """
        idx = np.ascontiguousarray(indices, np.int64).ravel()
        td = np.ascontiguousarray(td_errors, np.float64).ravel()
        if idx.shape != td.shape:
            raise ValueError(f"update_priorities: {idx.size} indices but {td.size} TD errors")
        kinds = None if self._frames is None else self._flags
        self._prio.update(idx, td, kinds, DEMO, READY)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue identically, RNG included.

        `frames` is a view of the live storage: save it before adding more data.
        """
        used = 0 if self._frames is None else self._D + min(self._t, self.capacity)
        arrays = {} if self._frames is None else self._arrays()
        out: dict[str, Any] = {
            "version": STATE_VERSION,
            "config": self._config(),
            "demo_records": self._D,
            "t": self._t,
            "n_ready": self._n_ready,
            "n_demo": self._n_demo,
            "max_priority": self._prio.max_priority,
            "episode": {"open": self._open, "e0": self._e0, "len": self._len},
            "rng": self._rng.bit_generator.state,
            "allocated": self._frames is not None,
        }
        for name, a in arrays.items():
            out[name] = a[:used] if name == "frames" else a[:used].copy()
        if self._frames is not None:
            out["leaves"] = self.tree.leaves[:used].copy()
        return out

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore what `state_dict` returned; the configuration must match."""
        if d.get("version") != STATE_VERSION:
            raise ValueError(f"replay state version {d.get('version')!r} is not {STATE_VERSION}")
        mine, theirs = self._config(), d["config"]
        diff = [
            f"{k} is {theirs.get(k)!r} in the state but {mine[k]!r} here"
            for k in mine
            if mine[k] != theirs.get(k)
        ]
        if diff:
            raise ValueError("replay state does not match this buffer: " + "; ".join(diff))
        self._frames = None
        self._prio = Priorities(self.alpha, self.eps_demo, self.eps_agent, self.backend)
        if d["allocated"]:
            self._alloc(int(d["demo_records"]))
            arrays = self._arrays()
            used = self._D + min(int(d["t"]), self.capacity)
            for name, a in arrays.items():
                a[:used] = d[name]
            leaves = np.zeros(used)
            leaves[:] = d["leaves"]  # the same shape check as the arrays above
            self._prio.rebuild(leaves)
        else:
            self._D = 0
        self._t = int(d["t"])
        self._n_ready = int(d["n_ready"])
        self._n_demo = int(d["n_demo"])
        self._prio.max_priority = float(d["max_priority"])
        ep = d["episode"]
        self._open, self._e0, self._len = bool(ep["open"]), int(ep["e0"]), int(ep["len"])
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = d["rng"]
