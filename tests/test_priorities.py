"""The priority rules of dqfd.priorities against numbers worked out by hand or brute force.

Entry priority, the update p = |delta| + eps (eps_demo for demo transitions), sampling with
P(i) = p_i^alpha / sum_k p_k^alpha, importance weights (N P(i))^-beta / max_j (N P(j))^-beta,
and the compiled (numba) and numpy paths agreeing.
"""

from __future__ import annotations

import numpy as np
import pytest

from dqfd.priorities import (
    Priorities,
    leaf,
    leaf_jit,
    leaves,
    priority,
    priority_jit,
    weight,
    weight_jit,
    weights,
)
from dqfd.sumtree import HAVE_NUMBA, find_jit, top_jit

BACKENDS = [
    "numpy",
    pytest.param("numba", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")),
]
needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
DEMO, LIVE = 4, 16  # flag bits, as the replay's records use them


def filled(backend: str, alpha: float, p: np.ndarray, demo: np.ndarray) -> Priorities:
    """Priorities over len(p) live slots (eps 0), slot i at priority p[i] by an update."""
    pr = Priorities(alpha, 0.0, 0.0, backend)
    pr.reset(len(p))
    kinds = np.where(demo, DEMO | LIVE, LIVE).astype(np.uint8)
    pr.update(np.arange(len(p), dtype=np.int64), np.asarray(p, np.float64), kinds, DEMO, LIVE)
    return pr


def test_priority_rule_by_hand() -> None:
    td = np.array([-2.0, 0.5, 0.0, 0.0, -0.25])
    demo = np.array([True, False, False, True, False])
    np.testing.assert_array_equal(priority(td, demo, 1.0, 0.001), [3.0, 0.501, 0.001, 1.0, 0.251])
    assert priority(-2.0, True, 1.0, 0.001) == 3.0
    assert priority(0.5, False, 1.0, 0.001) == 0.501
    # picks exactly one eps: the same bits as a plain select
    rng = np.random.default_rng(0)
    td = rng.normal(size=1000) * 10.0 ** rng.integers(-8, 4, 1000)
    demo = rng.random(1000) < 0.3
    for eps_d, eps_a in ((1.0, 0.001), (0.3, 1e-6), (0.0, 0.0), (7.5, 2.25)):
        want = np.abs(td) + np.where(demo, eps_d, eps_a)
        np.testing.assert_array_equal(priority(td, demo, eps_d, eps_a), want)
    assert leaf(4.0, 0.5) == 2.0 and leaves(np.array([8.0]), 1 / 3)[0] == pytest.approx(2.0)
    assert weight(0.1, 0.4, 0.5) == pytest.approx(0.5) and weight(0.2, 0.2, 0.7) == 1.0
    w = weights(0.1, np.array([0.4, 0.1]), 0.5)
    assert w.dtype == np.float64 and w.tolist() == [pytest.approx(0.5), 1.0]


def test_array_powers_are_the_c_librarys_on_every_cpu() -> None:
    """The numpy backend's powers are those of Python's float ** (the C library's pow), bit for
    bit: numpy's array power differs from it in the last bit on AVX-512 CPUs, and a replay
    state computed on one CPU must equal the same state computed on another."""
    rng = np.random.default_rng(3)
    p = np.abs(rng.normal(size=2000)) * 10.0 ** rng.integers(-6, 4, 2000) + 0.001
    got = leaves(p, 0.4)
    assert got.tolist() == [float(x) ** 0.4 for x in p]
    assert weights(p.min(), p, 0.6).tolist() == [(float(p.min()) / float(x)) ** 0.6 for x in p]


@needs_numba
def test_compiled_rules_are_the_same_functions() -> None:
    rng = np.random.default_rng(1)
    td, demo = rng.normal(size=200), rng.random(200) < 0.5
    p = priority(td, demo, 1.0, 0.001)
    assert [priority_jit(t, bool(d), 1.0, 0.001) for t, d in zip(td, demo, strict=True)] == list(p)
    # Powers: numba's pow and the numpy backend's are both the C library's, bit for bit.
    assert [leaf_jit(x, 0.4) for x in p] == leaves(p, 0.4).tolist()
    w = weights(p.min(), p, 0.6)
    assert [weight_jit(p.min(), x, 0.6) for x in p] == w.tolist()


@pytest.mark.parametrize("backend", BACKENDS)
def test_entry_priority_is_the_largest_seen_demos_at_least_eps_demo_plus_one(backend) -> None:
    alpha = 0.5
    pr = Priorities(alpha, eps_demo=1.0, eps_agent=0.001, backend=backend)
    pr.reset(8)
    assert pr.max_priority == 1.0 and pr.entry_leaf == 1.0  # nothing seen yet: p = 1
    pr.admit_demos()
    assert pr.max_priority == 2.0 and pr.entry_leaf == pytest.approx(np.sqrt(2.0), rel=1e-15)
    pr.enter(np.arange(4, dtype=np.int64))
    kinds = np.array([DEMO | LIVE] * 4 + [LIVE] * 4, np.uint8)
    pr.update(np.array([0, 1]), np.array([-7.0, 0.5]), kinds, DEMO, LIVE)
    assert pr.max_priority == 8.0  # |-7| + eps_demo
    pr.enter_one(5)
    assert pr.tree.get(np.array([5]))[0] == pytest.approx(np.sqrt(8.0), rel=1e-15)
    pr.update(np.array([1]), np.array([0.0]), kinds, DEMO, LIVE)
    assert pr.max_priority == 8.0  # a smaller priority does not lower it
    pr.admit_demos()
    assert pr.max_priority == 8.0  # already above eps_demo + 1
    pr.clear_one(5)
    pr.clear(np.array([0], np.int64))
    assert pr.tree.get(np.array([0, 5])).tolist() == [0.0, 0.0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_update_by_each_slots_own_flag_skipping_dead_slots(backend: str) -> None:
    alpha = 0.4
    pr = Priorities(alpha, eps_demo=1.0, eps_agent=0.001, backend=backend)
    pr.reset(6)
    pr.enter(np.arange(6, dtype=np.int64))
    kinds = np.array([DEMO | LIVE, LIVE, DEMO, 0, LIVE, DEMO | LIVE], np.uint8)
    before = pr.tree.leaves.copy()
    slots = np.array([5, 1, 2, 3, 4, 1], np.int64)  # slot 1 twice: its last update wins
    td = np.array([-0.5, 2.0, 9.0, 9.0, 0.0, -3.0])
    pr.update(slots, td, kinds, DEMO, LIVE)
    want = before.copy()
    want[5] = (0.5 + 1.0) ** alpha
    want[1] = (3.0 + 0.001) ** alpha
    want[4] = 0.001**alpha
    np.testing.assert_array_equal(pr.tree.leaves, want)  # slots 2, 3 are not live: unchanged
    assert pr.max_priority == 3.001  # the largest live p (not slot 2's 10.0)
    assert pr.total == pytest.approx(want.sum(), rel=1e-14)
    with pytest.raises(ValueError, match="out of range"):
        pr.update(np.array([6], np.int64), np.array([1.0]), kinds, DEMO, LIVE)
    with pytest.raises(ValueError, match="out of range"):
        pr.update(np.array([-1], np.int64), np.array([1.0]), kinds, DEMO, LIVE)
    with pytest.raises(ValueError, match="non-finite"):
        pr.update(np.array([0], np.int64), np.array([np.inf]), kinds, DEMO, LIVE)
    np.testing.assert_array_equal(pr.tree.leaves, want)  # a refused update changes nothing


def test_update_before_any_tree_is_out_of_range() -> None:
    pr = Priorities(0.4, 1.0, 0.001)
    with pytest.raises(ValueError, match="out of range"):
        pr.update(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.uint8), DEMO, LIVE)
    assert pr.nbytes == 0


def brute_weights(leaves: np.ndarray, slots: np.ndarray, beta: float) -> np.ndarray:
    """(N P(i))^-beta / max_j (N P(j))^-beta over the N slots with a positive leaf."""
    live = leaves > 0
    n = live.sum()
    prob = leaves / leaves.sum()
    w = (n * prob[slots]) ** -beta
    return w / ((n * prob[live]) ** -beta).max()


@pytest.mark.parametrize("backend", BACKENDS)
def test_draws_are_prefix_sum_search_and_weights_are_normalized(backend: str) -> None:
    # alpha 1 and whole-number priorities: every leaf and sum is exact, so the slots drawn for
    # given uniforms are exactly the brute-force prefix-sum search's.
    p = np.array([3.0, 0.0, 1.0, 5.0, 0.0, 2.0, 7.0, 1.0, 4.0, 0.0, 6.0])
    demo = np.arange(p.size) < 4
    pr = filled(backend, 1.0, p, demo)
    np.testing.assert_array_equal(pr.tree.leaves, p)
    u = np.random.default_rng(3).random(400)  # the uniforms `sample` draws from this seed
    want = np.searchsorted(np.cumsum(p), u * p.sum(), side="right")
    for beta in (0.0, 0.6, 1.0):
        slots, w = pr.sample(np.random.default_rng(3), 400, beta)
        np.testing.assert_array_equal(slots, want)
        np.testing.assert_allclose(w, brute_weights(p, slots, beta), rtol=1e-12)
        assert w.max() <= 1.0 and np.all(p[slots] > 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sampling_frequency_is_proportional_to_p_alpha(backend: str) -> None:
    alpha = 0.7
    p = np.array([0.2, 1.0, 3.0, 0.05, 2.5, 6.0, 0.7, 1.5])
    pr = filled(backend, alpha, p, np.zeros(p.size, bool))
    rng = np.random.default_rng(4)
    draws = np.concatenate([pr.sample(rng, 1000, 1.0)[0] for _ in range(100)])
    counts = np.bincount(draws, minlength=p.size)
    expected = draws.size * p**alpha / (p**alpha).sum()
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 24.3  # chi-square, 7 degrees of freedom, p = 0.001
    uniform = np.full(p.size, draws.size / p.size)
    assert ((counts - uniform) ** 2 / uniform).sum() > 1000  # far from uniform


@pytest.mark.parametrize("backend", BACKENDS)
def test_split_draws_exactly_k_demos_with_their_real_probabilities(backend: str) -> None:
    p = np.array([2.0, 5.0, 0.0, 1.0, 3.0, 4.0, 0.0, 8.0, 1.0])
    d = 4  # slots [0, 4) are the demos
    pr = filled(backend, 1.0, p, np.arange(p.size) < d)
    b, k, beta = 20, 7, 0.8
    slots, w = pr.sample_split(np.random.default_rng(5), b, k, d, beta)
    assert np.all(slots[:k] < d) and np.all(slots[k:] >= d) and np.all(p[slots] > 0)
    sd, sa = p[:d].sum(), p[d:].sum()
    prob = np.where(np.arange(b) < k, k / b * p[slots] / sd, (b - k) / b * p[slots] / sa)
    p_min = min(k / b * p[:d][p[:d] > 0].min() / sd, (b - k) / b * p[d:][p[d:] > 0].min() / sa)
    np.testing.assert_allclose(w, (p_min / prob) ** beta, rtol=1e-12)
    # the same uniforms as a brute-force search within each region
    u = np.random.default_rng(5).random(b)
    want = np.where(
        np.arange(b) < k,
        np.searchsorted(np.cumsum(p[:d]), u * sd, side="right"),
        d + np.searchsorted(np.cumsum(p[d:]), u * sa, side="right"),
    )
    np.testing.assert_array_equal(slots, want)
    for bad in (-1, b + 1):
        with pytest.raises(ValueError, match=f"demo_count must be in 0..{b}"):
            pr.sample_split(np.random.default_rng(0), b, bad, d, beta)
    empty = filled(backend, 1.0, np.r_[np.zeros(d), p[d:]], np.arange(p.size) < d)
    with pytest.raises(ValueError, match="no demo transitions"):
        empty.sample_split(np.random.default_rng(0), b, k, d, beta)


@needs_numba
@pytest.mark.parametrize("alpha", [0.4, 1.0])
def test_numba_and_numpy_paths_agree(alpha: float) -> None:
    rng = np.random.default_rng(6)
    n = 5000
    kinds = np.where(rng.random(n) < 0.2, DEMO | LIVE, LIVE).astype(np.uint8)
    kinds[rng.random(n) < 0.1] &= ~np.uint8(LIVE)
    both = {}
    for backend in ("numba", "numpy"):
        pr = Priorities(alpha, 1.0, 0.001, backend)
        pr.reset(n)
        pr.admit_demos()
        pr.enter(np.flatnonzero(kinds & LIVE).astype(np.int64))
        r = np.random.default_rng(7)
        out = []
        for _ in range(30):
            slots, w = pr.sample(r, 64, 0.6)
            out.append((slots, w))
            pr.update(slots, r.normal(size=64) * 3, kinds, DEMO, LIVE)
        both[backend] = (pr.tree.leaves.copy(), pr.max_priority, out)
    (la, ma, oa), (lb, mb, ob) = both["numba"], both["numpy"]
    np.testing.assert_array_equal(la, lb)  # p^alpha: the C library's pow in both
    assert ma == mb  # p itself is exact
    for (sa, wa), (sb, wb) in zip(oa, ob, strict=True):
        np.testing.assert_array_equal(sa, sb)
        np.testing.assert_allclose(wa, wb, rtol=1e-12)


@needs_numba
def test_the_trees_public_arrays_drive_the_compiled_search() -> None:
    pr = filled("numba", 1.0, np.array([1.0, 0.0, 2.0, 4.0]), np.zeros(4, bool))
    a = pr.tree.arrays
    assert top_jit(a.sums, a.mins, a.offs) == (7.0, 1.0)
    u = np.array([0.0, 0.99, 1.0, 2.999, 3.0, 6.999])
    out = np.empty(u.size, np.int64)
    find_jit(a.sums, a.offs, a.fanout, u, out)
    np.testing.assert_array_equal(out, [0, 0, 2, 2, 3, 3])
    np.testing.assert_array_equal(out, pr.tree.find(u))
