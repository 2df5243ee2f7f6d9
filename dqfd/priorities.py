"""The priorities of DQfD's prioritized replay (proportional PER, Schaul et al. 2016).

Every rule is written once, as a function below. The compiled (numba) loops call it on one
sample at a time; the numpy backend calls the same function on whole arrays.

- `priority`: p = |delta| + eps, eps = eps_demo for a demo transition, eps_agent otherwise.
- `leaf`: the sum tree holds p^alpha, so slot i is drawn with P(i) = p_i^alpha / sum_k p_k^alpha.
- entry (`Priorities.entry_leaf`): a new transition enters at the largest p seen so far;
  demos raise that largest p to at least eps_demo + 1 first (`Priorities.admit_demos`).
- `weight`: w_i = (N P(i))^-beta / max_j (N P(j))^-beta = (P_min / P(i))^beta, normalized by
  the largest weight any sampleable transition could get (the smallest P in the tree). Any
  common scale of P cancels, so the compiled sampler passes leaves instead of probabilities.

The numpy backend applies `leaf` and `weight` element by element (`elementwise`), so every
power is the C library's `pow`, as in the compiled loops: numpy's own array power picks a SIMD
kernel by CPU (on AVX-512 one that differs from `pow` in the last bit for some inputs), which
made the same replay's priorities differ by one ULP between CPUs.

`Priorities` owns the `SumTree` and reaches it through its public interface only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dqfd.sumtree import (
    SumTree,
    TreeArrays,
    find_jit,
    jit,
    resolve_backend,
    set_one_jit,
    top_jit,
)


def priority(td: Any, is_demo: Any, eps_demo: float, eps_agent: float) -> Any:
    """p = |delta| + (eps_demo if a demo transition else eps_agent); scalars or arrays."""
    # The products pick one eps exactly (x * 1 + 0 * y == x for finite x, y); unlike np.where
    # they allocate nothing in a compiled loop.
    return np.abs(td) + (is_demo * eps_demo + (1 - is_demo) * eps_agent)


def leaf(p: float, alpha: float) -> float:
    """The sum tree's value for priority p: p^alpha (one value; `leaves` for arrays)."""
    return p**alpha


def weight(p_min: float, p: float, beta: float) -> float:
    """Importance weight (P_min / P)^beta, i.e. (N P)^-beta / max_j (N P_j)^-beta (one value;
    `weights` for arrays)."""
    return (p_min / p) ** beta


def elementwise(rule: Any, n_args: int) -> Any:
    """`rule` over float64 arrays, one element at a time with Python floats (whose ** is the C
    library's pow on every CPU); the result as a float64 array."""
    ufunc = np.frompyfunc(rule, n_args, 1)
    return lambda *args: np.asarray(ufunc(*args), dtype=np.float64)


leaves = elementwise(leaf, 2)
weights = elementwise(weight, 3)
priority_jit = jit(priority)
leaf_jit = jit(leaf)
weight_jit = jit(weight)


def _draw_loop(u, sums, mins, offs, k, beta, g, w):  # pragma: no cover - compiled
    """Proportional draws for uniforms u in [0, 1) into g, their weights into w."""
    total, low = top_jit(sums, mins, offs)
    for i in range(u.shape[0]):
        u[i] *= total
    find_jit(sums, offs, k, u, g)
    for i in range(g.shape[0]):
        w[i] = weight_jit(low, sums[g[i]], beta)  # leaves for P: 1/total cancels


def _update_loop(idx, td, kinds, demo, live, eps_d, eps_a, alpha, sums, mins, offs,
                 k):  # fmt: skip  # pragma: no cover - compiled
    """`Priorities.update`; returns the largest new p, -1 for a bad index, -2 for a bad error."""
    n = kinds.shape[0]
    for i in range(idx.shape[0]):
        if idx[i] < 0 or idx[i] >= n:
            return -1.0
        if not np.isfinite(td[i]):
            return -2.0
    max_p = 0.0
    for i in range(idx.shape[0]):
        f = kinds[idx[i]]
        if f & live:
            p = priority_jit(td[i], (f & demo) != 0, eps_d, eps_a)
            max_p = max(max_p, p)
            set_one_jit(sums, mins, offs, k, idx[i], leaf_jit(p, alpha))
    return max_p


_draw_jit = jit(_draw_loop)
_update_jit = jit(_update_loop)


class Priorities:
    """The priority of every replay slot: entry, update, proportional sampling, weights.

    Slots are the replay's slot ids [0, size). The caller says which slots hold demo
    transitions and which are sampleable through a per-slot array of flag bits (`kinds`).
    """

    def __init__(
        self, alpha: float, eps_demo: float, eps_agent: float, backend: str = "auto"
    ) -> None:
        """`backend`: "auto" (numba when installed), "numba" or "numpy"."""
        self.alpha = float(alpha)
        self.eps_demo = float(eps_demo)
        self.eps_agent = float(eps_agent)
        self.backend = resolve_backend(backend)
        self.max_priority = 1.0  # the largest p seen (new transitions enter at it)
        self.tree: SumTree | None = None  # none until `reset`
        self._arrays: TreeArrays | None = None  # the tree's arrays, for the compiled loops

    # ------------------------------------------------------------------ storage
    def reset(self, size: int) -> None:
        """A new tree of `size` zero leaves (the largest p seen is kept)."""
        self.tree = SumTree(size, backend=self.backend)
        self._arrays = self.tree.arrays

    def rebuild(self, keep: np.ndarray, enter: np.ndarray | None = None) -> None:
        """Set every leaf in one pass: slots `enter` at the entry priority, then `keep` as the
        first leaves, zero elsewhere."""
        leaves = np.zeros(self.tree.size)
        if enter is not None:
            leaves[enter] = self.entry_leaf
        leaves[: len(keep)] = keep
        self.tree.build(leaves)

    @property
    def nbytes(self) -> int:
        """Bytes of the tree (0 before `reset`)."""
        return 0 if self.tree is None else self.tree.nbytes

    @property
    def total(self) -> float:
        """Sum of p^alpha over all slots."""
        return self.tree.total

    # -------------------------------------------------------------------- entry
    @property
    def entry_leaf(self) -> float:
        """The leaf a new transition enters at: (largest p seen)^alpha."""
        return leaf(self.max_priority, self.alpha)

    def admit_demos(self) -> None:
        """Demos enter at max(largest p seen, eps_demo + 1): raise the largest p to that."""
        self.max_priority = max(self.max_priority, self.eps_demo + 1.0)

    def enter(self, slots: np.ndarray) -> None:
        """Make `slots` (valid 1-D int64 ids) sampleable at the entry priority."""
        self.tree.set(slots, np.full(slots.shape[0], self.entry_leaf), validate=False)

    def enter_one(self, slot: int) -> None:
        """`enter` for one slot (the per-step path)."""
        self.tree.set(np.array([slot], np.int64), np.array([self.entry_leaf]), validate=False)

    def clear(self, slots: np.ndarray) -> None:
        """Make `slots` (valid 1-D int64 ids) unsampleable: their leaves go to 0."""
        self.tree.set(slots, np.zeros(slots.shape[0]), validate=False)

    def clear_one(self, slot: int) -> None:
        """`clear` for one slot (the per-step path)."""
        self.tree.set(np.array([slot], np.int64), np.zeros(1), validate=False)

    # ------------------------------------------------------------------- update
    def update(
        self, slots: np.ndarray, td_errors: np.ndarray, kinds: np.ndarray, demo: int, live: int
    ) -> None:
        """Set p = `priority`(delta) for each of `slots` (int64) with TD error `td_errors`
        (float64, same length).

        `kinds[s] & demo` marks slot s as a demo transition; slots without `kinds[s] & live`
        are left alone (they stopped being sampleable since they were drawn).
        """
        tree = self.tree
        if self.backend == "numba" and tree is not None:
            a = self._arrays
            args = (self.eps_demo, self.eps_agent, self.alpha, a.sums, a.mins, a.offs, a.fanout)
            max_p = _update_jit(slots, td_errors, kinds, demo, live, *args)
            if max_p == -1.0:
                raise ValueError("update_priorities: slot index out of range")
            if max_p == -2.0:
                raise ValueError("update_priorities: non-finite TD error")
            self.max_priority = max(self.max_priority, max_p)
            return
        if tree is None or (slots.size and (slots.min() < 0 or slots.max() >= tree.size)):
            raise ValueError("update_priorities: slot index out of range")
        if not np.all(np.isfinite(td_errors)):
            raise ValueError("update_priorities: non-finite TD error")
        fl = kinds[slots]
        ready = (fl & live) != 0
        if not ready.any():
            return
        if not ready.all():
            fl, slots, td_errors = fl[ready], slots[ready], td_errors[ready]
        p = priority(td_errors, (fl & demo) != 0, self.eps_demo, self.eps_agent)
        self.max_priority = max(self.max_priority, float(p.max()))
        tree.set(slots, leaves(p, self.alpha), validate=False)

    # ----------------------------------------------------------------- sampling
    def sample(
        self, rng: np.random.Generator, batch_size: int, beta: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """`batch_size` slots drawn independently with P(i) = p_i^alpha / sum p^alpha, and
        their importance weights (float64). The tree's total must be positive."""
        tree = self.tree
        u = rng.random(batch_size)
        if self.backend == "numba":
            g, w = np.empty(batch_size, np.int64), np.empty(batch_size, np.float64)
            a = self._arrays
            _draw_jit(u, a.sums, a.mins, a.offs, a.fanout, float(beta), g, w)
            return g, w
        total = tree.total
        slots = tree.find(u * total)
        return slots, weights(tree.min / total, tree.get(slots) / total, float(beta))

    def sample_split(
        self, rng: np.random.Generator, batch_size: int, demo_count: int, split: int, beta: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exactly `demo_count` slots from [0, split) (the demos), then the rest from
        [split, size), each part proportional within its region, and their weights.

        The weights use each draw's real probability: (k/B) p_i^a / sum_demo for the k demo
        draws, ((B-k)/B) p_i^a / sum_agent for the others.
        """
        b, k = batch_size, demo_count
        if not 0 <= k <= b:
            raise ValueError(f"demo_count must be in 0..{b}, got {k}")
        tree, d = self.tree, split
        s_demo, s_agent = tree.sum_range(0, d), tree.sum_range(d, tree.size)
        if k > 0 and s_demo <= 0:
            raise ValueError("demo_count > 0 but the buffer holds no demo transitions")
        if k < b and s_agent <= 0:
            raise ValueError("demo_count < batch_size but the buffer holds no agent transitions")
        want_demo = np.arange(b) < k
        u = np.where(want_demo, 0.0, s_demo) + rng.random(b) * np.where(want_demo, s_demo, s_agent)
        slots = tree.find(u)
        wrong = (slots < d) != want_demo  # rounding at the region boundary: draw again
        while wrong.any():
            i = np.flatnonzero(wrong)
            u[i] = np.where(want_demo[i], 0.0, s_demo) + rng.random(i.size) * np.where(
                want_demo[i], s_demo, s_agent
            )
            slots[i] = tree.find(u[i])
            wrong = (slots < d) != want_demo
        frac = np.where(want_demo, k / b, (b - k) / b)
        prob = frac * tree.get(slots) / np.where(want_demo, s_demo, s_agent)
        cands = []
        if k > 0:
            cands.append(k / b * tree.min_range(0, d) / s_demo)
        if k < b:
            cands.append((b - k) / b * tree.min_range(d, tree.size) / s_agent)
        return slots, weights(min(cands), prob, float(beta))
