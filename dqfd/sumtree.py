"""A proportional sum tree (with a min tree beside it) for prioritized replay.

The tree is K-ary: level 0 holds the leaves, level l+1 holds the sums (and minima) of K
consecutive entries of level l, and the top level has K entries. All levels live in one flat
float64 array. Two backends share that layout:

- "numba": compiled loops over the batch (the default when numba imports);
- "numpy": the whole batch walks down (or up) one level at a time, vectorized, no per-sample
  Python loop. It is the fallback and the reference the tests compare against.

The min tree ignores zero leaves (a zero leaf is never sampled), so `min` is the smallest
positive leaf, or +inf when there is none.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

try:
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a dependency; this keeps numpy working
    numba = None
    HAVE_NUMBA = False

FANOUT = {"numba": 16, "numpy": 128}  # measured best per backend at 1M leaves


def jit(fn: Callable[..., Any]) -> Callable[..., Any] | None:
    """`numba.njit(cache=True)` of `fn`, or None without numba."""
    return numba.njit(cache=True, nogil=True)(fn) if HAVE_NUMBA else None


def resolve_backend(backend: str) -> str:
    """ "auto" -> "numba" if available else "numpy"; checks the name."""
    if backend == "auto":
        return "numba" if HAVE_NUMBA else "numpy"
    if backend not in FANOUT:
        raise ValueError(f"unknown backend {backend!r}: use auto, numba or numpy")
    if backend == "numba" and not HAVE_NUMBA:
        raise ValueError("backend 'numba' needs the numba package")
    return backend


def _find_loop(sums, offs, k, u, out):  # pragma: no cover - compiled
    top = offs.shape[0] - 2
    for i in range(u.shape[0]):
        x = u[i]
        node = 0
        for lvl in range(top, -1, -1):
            base = offs[lvl] + node * k
            acc = 0.0
            chosen = -1
            last = 0
            for c in range(k):
                v = sums[base + c]
                if v > 0.0:
                    last = c
                    if x < acc + v:
                        chosen = c
                        break
                acc += v
            if chosen < 0:  # x at or past this node's total (rounding): its last positive leaf
                chosen = last
                x = np.inf
            else:
                x -= acc
            node = node * k + chosen
        out[i] = node


def _set_one(sums, mins, offs, k, node, v):  # pragma: no cover - compiled
    sums[node] = v
    mins[node] = v if v > 0.0 else np.inf
    for lvl in range(1, offs.shape[0] - 1):
        node //= k
        base = offs[lvl - 1] + node * k
        s = 0.0
        m = np.inf
        for c in range(k):
            s += sums[base + c]
            if mins[base + c] < m:
                m = mins[base + c]
        sums[offs[lvl] + node] = s
        mins[offs[lvl] + node] = m


set_one_jit = jit(_set_one)  # for other compiled loops that update a tree


def _set_loop(sums, mins, offs, k, idx, vals):  # pragma: no cover - compiled
    for i in range(idx.shape[0]):
        set_one_jit(sums, mins, offs, k, idx[i], vals[i])


def _top_loop(sums, mins, offs):  # pragma: no cover - compiled
    """(sum, min) of the top level: the total of all leaves and the smallest positive one."""
    total = 0.0
    low = np.inf
    for j in range(offs[-2], offs[-1]):
        total += sums[j]
        low = min(low, mins[j])
    return total, low


find_jit = jit(_find_loop)  # also called from other compiled loops (the priority sampler)
top_jit = jit(_top_loop)
_set_jit = jit(_set_loop)


class TreeArrays(NamedTuple):
    """The flat arrays of a tree, for compiled loops: pass them to `find_jit`, `top_jit` and
    `set_one_jit`, and change them only through `set_one_jit`."""

    sums: np.ndarray  # float64, every level's sums, level 0 (the leaves) first
    mins: np.ndarray  # float64, the same layout, +inf for zero leaves
    offs: np.ndarray  # int64, where each level starts (one more entry than levels)
    fanout: int


class SumTree:
    """`size` non-negative leaves with batched prefix-sum search and batched updates."""

    def __init__(self, size: int, fanout: int | None = None, backend: str = "auto"):
        if size < 1:
            raise ValueError(f"sum tree size must be at least 1, got {size}")
        self.backend = resolve_backend(backend)
        k = FANOUT[self.backend] if fanout is None else int(fanout)
        if k < 2:
            raise ValueError(f"sum tree fanout must be at least 2, got {fanout}")
        self.size = int(size)
        self.fanout = k
        lengths = []
        n = self.size
        while True:
            padded = -(-n // k) * k
            lengths.append(padded)
            if padded == k:
                break
            n = padded // k
        self._offs = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self._sums = np.zeros(self._offs[-1], np.float64)
        self._mins = np.full(self._offs[-1], np.inf, np.float64)
        o = self._offs
        self._sum = [self._sums[o[i] : o[i + 1]] for i in range(len(lengths))]
        self._min = [self._mins[o[i] : o[i + 1]] for i in range(len(lengths))]
        # (rows, K) views: row j of level l holds the K children of entry j of level l+1.
        self._sum2d = [a.reshape(-1, k) for a in self._sum]
        self._min2d = [a.reshape(-1, k) for a in self._min]

    @property
    def arrays(self) -> TreeArrays:
        """The flat arrays compiled loops walk (see `TreeArrays`)."""
        return TreeArrays(self._sums, self._mins, self._offs, self.fanout)

    @property
    def nbytes(self) -> int:
        """Bytes of the sum and min levels."""
        return int(self._sums.nbytes + self._mins.nbytes)

    @property
    def leaves(self) -> np.ndarray:
        """The leaf values (a read-only view)."""
        v = self._sum[0][: self.size].view()
        v.flags.writeable = False
        return v

    @property
    def total(self) -> float:
        """Sum of all leaves."""
        return float(self._sum[-1].sum())

    @property
    def min(self) -> float:
        """Smallest positive leaf, +inf if every leaf is zero."""
        return float(self._min[-1].min())

    def get(self, indices: np.ndarray) -> np.ndarray:
        """Leaf values at `indices`."""
        return self._sums[np.asarray(indices, np.int64)]

    def _check(self, indices: np.ndarray, values: np.ndarray) -> None:
        if indices.shape != values.shape:
            raise ValueError(
                f"sum tree update: {indices.shape[0]} indices but {values.shape[0]} values"
            )
        if indices.size and (indices.min() < 0 or indices.max() >= self.size):
            raise ValueError(f"sum tree update: index out of range [0, {self.size})")
        if not np.all(np.isfinite(values)) or (values.size and values.min() < 0):
            raise ValueError("sum tree update: values must be finite and non-negative")

    def set(self, indices: np.ndarray, values: np.ndarray, validate: bool = True) -> None:
        """Set leaves `indices` to `values` (>= 0) and refresh their ancestors.

        With repeated indices the last value wins. `validate=False` converts and checks
        nothing: for 1-D int64 `indices` and float64 `values` that are valid by construction.
        """
        if not validate:
            self._set_unchecked(indices, values)
            return
        idx = np.ascontiguousarray(indices, np.int64).ravel()
        vals = np.ascontiguousarray(values, np.float64).ravel()
        self._check(idx, vals)
        self._set_unchecked(idx, vals)

    def _set_unchecked(self, idx: np.ndarray, vals: np.ndarray) -> None:
        """`set` for int64/float64 arrays already known to be valid."""
        if idx.size == 0:
            return
        if idx.size * 4 > self.size:
            leaves = self._sum[0][: self.size].copy()
            leaves[idx] = vals
            self.build(leaves)
        elif self.backend == "numba":
            _set_jit(self._sums, self._mins, self._offs, self.fanout, idx, vals)
        else:
            self._set_numpy(idx, vals)

    def _set_numpy(self, idx: np.ndarray, vals: np.ndarray) -> None:
        # Assign one at a time only where an index repeats, so the last value wins.
        if np.unique(idx).size != idx.size:
            _, last = np.unique(idx[::-1], return_index=True)
            keep = idx.size - 1 - last
            idx, vals = idx[keep], vals[keep]
        self._sum[0][idx] = vals
        self._min[0][idx] = np.where(vals > 0, vals, np.inf)
        node = idx
        for lvl in range(1, len(self._sum)):
            node = node // self.fanout
            self._sum[lvl][node] = self._sum2d[lvl - 1][node].sum(axis=1)
            self._min[lvl][node] = self._min2d[lvl - 1][node].min(axis=1)

    def build(self, leaves: np.ndarray) -> None:
        """Replace all leaves at once (length `size`) and rebuild every level."""
        leaves = np.asarray(leaves, np.float64).ravel()
        if leaves.shape[0] != self.size:
            raise ValueError(f"sum tree build: expected {self.size} leaves, got {leaves.shape[0]}")
        if not np.all(np.isfinite(leaves)) or (leaves.size and leaves.min() < 0):
            raise ValueError("sum tree build: values must be finite and non-negative")
        self._sum[0][:] = 0.0
        self._sum[0][: self.size] = leaves
        self._min[0][:] = np.where(self._sum[0] > 0, self._sum[0], np.inf)
        for lvl in range(1, len(self._sum)):
            self._sum[lvl][:] = 0.0
            self._min[lvl][:] = np.inf
            rows = self._sum2d[lvl - 1].shape[0]
            self._sum[lvl][:rows] = self._sum2d[lvl - 1].sum(axis=1)
            self._min[lvl][:rows] = self._min2d[lvl - 1].min(axis=1)

    def find(self, u: np.ndarray) -> np.ndarray:
        """For each u in [0, total): the leaf i with prefix(i) <= u < prefix(i) + leaf(i).

        Always returns a leaf with a positive value (when total > 0): u at or past the end
        (rounding) gives the last positive leaf.
        """
        u = np.array(u, np.float64).ravel()
        if self.backend == "numba":
            out = np.empty(u.shape[0], np.int64)
            find_jit(self._sums, self._offs, self.fanout, u, out)
            return out
        return self._find_numpy(u)

    def _find_numpy(self, u: np.ndarray) -> np.ndarray:
        b = u.shape[0]
        k = self.fanout
        node = np.zeros(b, np.int64)
        row_base = np.arange(b, dtype=np.int64) * k
        for lvl in range(len(self._sum) - 1, -1, -1):
            ch = self._sum2d[lvl][node]  # (B, K)
            cs = np.cumsum(ch, axis=1)
            j = np.count_nonzero(cs <= u[:, None], axis=1)
            over = j == k
            if over.any():
                # u at or past this node's total (rounding): take its last positive leaf.
                j[over] = k - 1 - np.argmax(ch[over, ::-1] > 0, axis=1)
                u[over] = np.inf
            prev = np.where(j > 0, cs.ravel()[row_base + np.maximum(j - 1, 0)], 0.0)
            u = u - prev
            node = node * k + j
        return node

    def sum_range(self, lo: int, hi: int) -> float:
        """Sum of leaves lo..hi-1."""
        return self._reduce(self._sum, lo, hi, np.sum, 0.0)

    def min_range(self, lo: int, hi: int) -> float:
        """Smallest positive leaf in lo..hi-1 (+inf if none)."""
        return self._reduce(self._min, lo, hi, np.min, np.inf)

    def _reduce(self, levels: list[np.ndarray], lo: int, hi: int, op, identity: float) -> float:
        lo, hi = max(int(lo), 0), min(int(hi), self.size)
        k = self.fanout
        parts = [identity]
        for lvl, level in enumerate(levels):
            if lo >= hi:
                break
            lo_up, hi_up = -(-lo // k), hi // k
            if lo_up >= hi_up or lvl == len(levels) - 1:
                parts.append(op(level[lo:hi]))
                break
            if lo < lo_up * k:
                parts.append(op(level[lo : lo_up * k]))
            if hi_up * k < hi:
                parts.append(op(level[hi_up * k : hi]))
            lo, hi = lo_up, hi_up
        return float(op(np.asarray(parts, np.float64)))
