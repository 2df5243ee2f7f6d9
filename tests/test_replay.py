"""The prioritized replay against brute-force references.

Every frame is tagged with a unique id (and its episode), so each sampled stack, next state and
n-step state can be traced back to (episode, step) and compared with a direct computation.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from datasets.env import log_reward
from datasets.format import Episode
from dqfd.replay import Batch, PrioritizedReplay
from dqfd.sumtree import HAVE_NUMBA

BACKENDS = [
    "numpy",
    pytest.param("numba", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")),
]
BACKEND = "numpy"  # set per test by the fixture below
GAMMA = 0.9
SHAPE = (1, 2)  # frame[0, 0] = frame id, frame[0, 1] = episode id


@pytest.fixture(autouse=True, params=BACKENDS)
def backend(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Every test runs on both backends."""
    monkeypatch.setattr(sys.modules[__name__], "BACKEND", request.param)
    return request.param


@dataclass
class Ep:
    ids: np.ndarray  # N+1 frame ids
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool  # at the last step; otherwise truncated
    index: int

    @property
    def n(self) -> int:
        return len(self.actions)

    def frame(self, t: int) -> np.ndarray:
        return np.array([[self.ids[t], self.index]], np.float32)

    def frames(self) -> np.ndarray:
        return np.stack([self.frame(t) for t in range(self.n + 1)])

    def episode(self) -> Episode:
        n = self.n
        term = np.zeros(n, bool)
        trunc = np.zeros(n, bool)
        (term if self.terminated else trunc)[-1] = True
        return Episode(
            observations=self.frames(),
            actions=self.actions.astype(np.int32),
            rewards=self.rewards.astype(np.float32),
            terminations=term,
            truncations=trunc,
            lives=np.zeros(n, np.int32),
            seed=0,
            source="policy:test",
            end_reason="game_over" if self.terminated else "time_limit",
        )


def make_episodes(lengths: list[int], seed: int, first_id: int = 0) -> list[Ep]:
    rng = np.random.default_rng(seed)
    out, next_id = [], first_id
    for i, n in enumerate(lengths):
        ids = np.arange(next_id, next_id + n + 1)
        next_id += n + 1
        # rewards are distinct per episode (offset 100*i) so a leak across episodes shows
        rewards = np.round(rng.normal(size=n), 2) + 100.0 * (i + 1)
        actions = rng.integers(0, 18, n)
        out.append(Ep(ids, actions, rewards, bool(rng.random() < 0.5), i))
    return out


def feed_agent(replay: PrioritizedReplay, eps: list[Ep]) -> None:
    for ep in eps:
        replay.begin_episode(ep.frame(0))
        for t in range(ep.n):
            last = t == ep.n - 1
            replay.add(
                int(ep.actions[t]),
                float(ep.rewards[t]),
                ep.frame(t + 1),
                last and ep.terminated,
                last and not ep.terminated,
            )


def reference(ep: Ep, t: int, n: int, stack: int) -> dict:
    """Brute-force targets of transition t of an episode."""
    m = min(n, ep.n - t)
    ret = sum(GAMMA**k * ep.rewards[t + k] for k in range(m))
    terminal_in_m = ep.terminated and t + m == ep.n

    def stack_ids(s: int) -> list[int]:
        return [int(ep.ids[max(s - j, 0)]) for j in range(stack - 1, -1, -1)]

    return {
        "obs": stack_ids(t),
        "next": stack_ids(t + 1),
        "n_next": stack_ids(t + m),
        "action": int(ep.actions[t]),
        "reward": float(ep.rewards[t]),
        "discount": 0.0 if (ep.terminated and t == ep.n - 1) else GAMMA,
        "n_return": ret,
        "n_discount": 0.0 if terminal_in_m else GAMMA**m,
    }


def lookup(eps: list[Ep]) -> dict[int, tuple[Ep, int]]:
    return {int(ep.ids[t]): (ep, t) for ep in eps for t in range(ep.n + 1)}


def check_batch(batch: Batch, eps: list[Ep], n: int, stack: int) -> set[int]:
    """Assert every sample equals its brute-force reference; return the frame ids seen."""
    where = lookup(eps)
    seen = set()
    for i in range(len(batch.indices)):
        fid = int(batch.obs[i, -1, 0, 0])
        ep, t = where[fid]
        ref = reference(ep, t, n, stack)
        seen.add(fid)
        assert batch.obs[i, :, 0, 0].tolist() == ref["obs"], (ep.index, t)
        assert np.all(batch.obs[i, :, 0, 1] == ep.index)  # no frame from another episode
        assert batch.next_obs[i, :, 0, 0].tolist() == ref["next"], (ep.index, t)
        assert batch.n_next_obs[i, :, 0, 0].tolist() == ref["n_next"], (ep.index, t)
        assert batch.actions[i] == ref["action"]
        assert batch.rewards[i] == pytest.approx(ref["reward"], rel=1e-6)
        assert batch.discounts[i] == pytest.approx(ref["discount"])
        assert batch.n_returns[i] == pytest.approx(ref["n_return"], rel=1e-5)
        assert batch.n_discounts[i] == pytest.approx(ref["n_discount"], rel=1e-6)
    return seen


def make(capacity: int = 10_000, n: int = 4, stack: int = 3, **kw) -> PrioritizedReplay:
    return PrioritizedReplay(capacity, SHAPE, np.float32, stack, n, GAMMA, backend=BACKEND, **kw)


LENGTHS = [1, 2, 3, 4, 5, 9, 17, 1, 6]  # shorter than n, equal to n, longer


def test_agent_nstep_and_stacks_match_brute_force() -> None:
    eps = make_episodes(LENGTHS, seed=0)
    replay = make()
    feed_agent(replay, eps)
    assert len(replay) == sum(LENGTHS) and replay.num_demo == 0
    batch = replay.sample(3000, beta=0.5)
    seen = check_batch(batch, eps, 4, 3)
    # every transition was drawn (and no final frame was ever sampled as a transition)
    assert seen == {int(ep.ids[t]) for ep in eps for t in range(ep.n)}
    assert batch.obs.shape == (3000, 3, 1, 2) and batch.actions.dtype == np.int64
    assert not batch.is_demo.any()


def test_demo_nstep_and_stacks_match_brute_force() -> None:
    eps = make_episodes(LENGTHS, seed=1)
    replay = make()
    replay.add_demos([ep.episode() for ep in eps], reward_fn=lambda r: r)
    assert len(replay) == replay.num_demo == sum(LENGTHS)
    assert replay.demo_fraction() == 1.0
    batch = replay.sample(3000, beta=0.5)
    seen = check_batch(batch, eps, 4, 3)
    assert seen == {int(ep.ids[t]) for ep in eps for t in range(ep.n)}
    assert batch.is_demo.all()


def test_demo_rewards_are_log_scaled_by_default() -> None:
    eps = make_episodes([3], seed=2)
    eps[0].rewards[:] = [0.0, 10.0, -3.0]
    replay = make(n=2)
    replay.add_demos([eps[0].episode()])
    batch = replay.sample(200, beta=0.0)
    t = (batch.obs[:, -1, 0, 0] - eps[0].ids[0]).astype(int)
    expect = log_reward(eps[0].rewards)[t]
    np.testing.assert_allclose(batch.rewards, expect, rtol=1e-6)


def test_running_episode_waits_for_n_later_steps() -> None:
    n = 4
    ep = make_episodes([10], seed=3)[0]
    replay = make(n=n)
    replay.begin_episode(ep.frame(0))
    for t in range(ep.n - 1):
        replay.add(int(ep.actions[t]), float(ep.rewards[t]), ep.frame(t + 1), False, False)
        steps = t + 1
        assert len(replay) == max(0, steps - n + 1)
        if len(replay):
            batch = replay.sample(200, beta=1.0)
            t_seen = batch.obs[:, -1, 0, 0] - ep.ids[0]
            assert t_seen.max() == steps - n  # only transitions with n later steps
            # full n-step targets, no bootstrap cut yet
            np.testing.assert_allclose(batch.n_discounts, GAMMA**n, rtol=1e-6)
    # the last step ends the episode: the tail becomes sampleable with short targets
    replay.add(int(ep.actions[-1]), float(ep.rewards[-1]), ep.frame(ep.n), ep.terminated, True)
    assert len(replay) == ep.n
    check_batch(replay.sample(500, beta=1.0), [ep], n, 3)


def test_begin_episode_closes_a_running_episode_as_truncated() -> None:
    eps = make_episodes([6, 5], seed=4)
    replay = make(n=4)
    replay.begin_episode(eps[0].frame(0))
    for t in range(eps[0].n):
        replay.add(int(eps[0].actions[t]), float(eps[0].rewards[t]), eps[0].frame(t + 1), 0, 0)
    eps[0].terminated = False
    feed_agent(replay, eps[1:])
    assert len(replay) == 11
    check_batch(replay.sample(1000, beta=1.0), eps, 4, 3)


def expected_sampleable(eps: list[Ep], capacity: int, n: int, stack: int) -> set[int]:
    """Frame ids of transitions a ring of `capacity` records can still sample, by brute force."""
    records = [(ep, t) for ep in eps for t in range(ep.n + 1)]
    oldest = max(0, len(records) - capacity)
    out = set()
    for k, (ep, t) in enumerate(records):
        if t < ep.n and k - min(t, stack - 1) >= oldest:
            out.add(int(ep.ids[t]))
    return out


@pytest.mark.parametrize("capacity", [9, 23, 64])
def test_agent_ring_wraps_match_brute_force(capacity: int) -> None:
    n, stack = 4, 3
    eps = make_episodes(list(np.random.default_rng(capacity).integers(1, 15, 40)), seed=5)
    replay = make(capacity=capacity, n=n, stack=stack)
    fed = []
    for ep in eps:
        feed_agent(replay, [ep])
        fed.append(ep)
        expect = expected_sampleable(fed, capacity, n, stack)
        assert len(replay) == len(expect)
        if len(replay):
            seen = check_batch(replay.sample(400, beta=1.0), fed, n, stack)
            assert seen <= expect
    assert seen == expect


def test_demos_survive_many_ring_wraps() -> None:
    demos = make_episodes([7, 12, 3], seed=6)
    agent = make_episodes([5] * 200, seed=7, first_id=10_000)
    replay = make(capacity=20, n=3, stack=3)
    replay.add_demos([ep.episode() for ep in demos], reward_fn=lambda r: r)
    num_demo = replay.num_demo
    d = sum(ep.n + 1 for ep in demos)  # demo slots come first
    demo_leaves = replay.tree.leaves[:d].copy()
    for ep in agent:  # 1200 records through a ring of 20: 60 wraps
        feed_agent(replay, [ep])
        batch = replay.sample(16, beta=1.0)
        # agent priorities change every step, and never land on a demo slot
        replay.update_priorities(batch.indices, np.where(batch.is_demo, 0.0, 5.0))
        assert np.all(batch.indices[~batch.is_demo] >= d)
        demo_leaves = np.where(
            np.isin(np.arange(d), batch.indices), replay.tree.leaves[:d], demo_leaves
        )
        np.testing.assert_array_equal(replay.tree.leaves[:d], demo_leaves)
    assert replay.num_demo == num_demo == sum(ep.n for ep in demos)
    batch = replay.sample(2000, beta=1.0, demo_count=1000)
    seen = check_batch(batch, demos + agent, 3, 3)
    assert {int(ep.ids[t]) for ep in demos for t in range(ep.n)} <= seen


def test_rbs_demos_are_overwritten_by_agent_data() -> None:
    demos = make_episodes([10, 10, 10], seed=8)
    replay = make(capacity=25, n=3, stack=2, demo_permanent=False)
    replay.add_demos([ep.episode() for ep in demos], reward_fn=lambda r: r)
    expect = expected_sampleable(demos, 25, 3, 2)  # the ring keeps only the newest 25 records
    assert replay.num_demo == len(replay) == len(expect)
    assert check_batch(replay.sample(500, beta=1.0), demos, 3, 2) == expect
    with pytest.raises(ValueError, match="demo_permanent"):
        replay.sample(4, beta=1.0, demo_count=2)
    agent = make_episodes([4] * 3, seed=9, first_id=1000)
    feed_agent(replay, agent)  # 15 records: 15 demo records are gone
    assert 0 < replay.num_demo < len(expect)
    assert replay.num_demo == len(expected_sampleable(demos + agent, 25, 3, 2) & set(expect))
    feed_agent(replay, make_episodes([4] * 5, seed=10, first_id=2000))
    assert replay.num_demo == 0 and replay.demo_fraction() == 0.0


def chi_square_ok(counts: np.ndarray, expected: np.ndarray) -> tuple[float, float]:
    """(statistic, 99.9% critical value by the Wilson-Hilferty approximation)."""
    stat = float(((counts - expected) ** 2 / expected).sum())
    df = len(counts) - 1
    z = 3.09
    crit = df * (1 - 2 / (9 * df) + z * np.sqrt(2 / (9 * df))) ** 3
    return stat, crit


def test_sampling_frequency_is_proportional_to_priority_alpha() -> None:
    alpha = 0.6
    replay = make(n=2, alpha=alpha, eps_agent=0.01, seed=3)
    feed_agent(replay, make_episodes([8, 8, 8], seed=11))
    slots = replay.sample(2000, beta=1.0).indices
    slots = np.unique(slots)
    assert slots.size == 24
    td = np.linspace(0.0, 3.0, slots.size)
    replay.update_priorities(slots, td)
    draws = np.concatenate([replay.sample(1000, beta=1.0).indices for _ in range(60)])
    counts = np.array([(draws == s).sum() for s in slots])
    prio = (td + 0.01) ** alpha
    expected = draws.size * prio / prio.sum()
    stat, crit = chi_square_ok(counts, expected)
    assert stat < crit, (stat, crit)
    # the same counts are far from uniform (a PER that silently went uniform fails here)
    stat_u, _ = chi_square_ok(counts, np.full(slots.size, draws.size / slots.size))
    assert stat_u > 20 * crit


def test_demo_bonus_lands_by_flag_not_batch_position() -> None:
    alpha = 0.5
    replay = make(n=2, alpha=alpha, eps_demo=1.0, eps_agent=0.001)
    replay.add_demos([ep.episode() for ep in make_episodes([6, 6], seed=12)], reward_fn=lambda r: r)
    feed_agent(replay, make_episodes([6, 6], seed=13, first_id=500))
    batch = replay.sample(32, beta=1.0, demo_count=16)
    assert batch.is_demo[:16].all() and not batch.is_demo[16:].any()
    rng = np.random.default_rng(0)
    order = rng.permutation(32)  # hand the slots back in another order
    td = rng.normal(size=32)
    replay.update_priorities(batch.indices[order], td)
    is_demo = batch.is_demo[order]
    eps = np.where(is_demo, 1.0, 0.001)
    last = {}  # a slot drawn twice keeps its last update
    for s, v in zip(batch.indices[order], (np.abs(td) + eps) ** alpha, strict=True):
        last[int(s)] = v
    for s, v in last.items():
        assert replay.tree.get(np.array([s]))[0] == pytest.approx(v, rel=1e-12)


def recompute_weights(replay: PrioritizedReplay, batch: Batch, beta: float) -> np.ndarray:
    leaves = replay.tree.leaves
    positive = leaves[leaves > 0]
    n = len(replay)
    p = leaves[batch.indices] / leaves.sum()
    w = (n * p) ** -beta
    return w / (n * positive.min() / leaves.sum()) ** -beta


def test_importance_weights_match_their_samples() -> None:
    replay = make(n=2, seed=5)
    replay.add_demos([ep.episode() for ep in make_episodes([9], seed=14)], reward_fn=lambda r: r)
    feed_agent(replay, make_episodes([7, 8], seed=15, first_id=500))
    b = replay.sample(64, beta=1.0)
    replay.update_priorities(b.indices, np.random.default_rng(1).exponential(size=64))
    for beta in (0.0, 0.4, 1.0):
        batch = replay.sample(64, beta=beta)
        np.testing.assert_allclose(batch.weights, recompute_weights(replay, batch, beta), rtol=1e-5)
        assert batch.weights.max() <= 1.0
    assert len(np.unique(batch.weights)) > 3  # weights differ, so a mismatch would show


def test_demo_count_draws_exactly_k_with_correct_weights() -> None:
    replay = make(n=2, alpha=1.0, seed=6)
    demos = make_episodes([5, 5], seed=16)
    replay.add_demos([ep.episode() for ep in demos], reward_fn=lambda r: r)
    feed_agent(replay, make_episodes([10, 10], seed=17, first_id=500))
    d = sum(ep.n + 1 for ep in demos)
    b = replay.sample(200, beta=1.0)
    replay.update_priorities(b.indices, np.random.default_rng(2).exponential(size=200))
    k, bsz, beta = 5, 32, 0.7
    batch = replay.sample(bsz, beta=beta, demo_count=k)
    assert batch.is_demo[:k].all() and not batch.is_demo[k:].any()
    leaves = replay.tree.leaves
    sd, sa = leaves[:d].sum(), leaves[d:].sum()
    prob = np.where(batch.is_demo, k / bsz / sd, (bsz - k) / bsz / sa) * leaves[batch.indices]
    pmin = min(
        k / bsz * leaves[:d][leaves[:d] > 0].min() / sd,
        (bsz - k) / bsz * leaves[d:][leaves[d:] > 0].min() / sa,
    )
    np.testing.assert_allclose(batch.weights, (pmin / prob) ** beta, rtol=1e-5)
    # within the demo part, frequencies follow priority
    draws = np.concatenate([replay.sample(40, 1.0, demo_count=20).indices[:20] for _ in range(500)])
    demo_slots = np.flatnonzero(leaves[:d] > 0)
    counts = np.array([(draws == s).sum() for s in demo_slots])
    stat, crit = chi_square_ok(counts, draws.size * leaves[demo_slots] / sd)
    assert stat < crit
    for bad in (-1, 33):
        with pytest.raises(ValueError, match="demo_count"):
            replay.sample(32, 1.0, demo_count=bad)


def assert_batches_equal(a: Batch, b: Batch) -> None:
    for name in a.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_state_dict_round_trip_gives_identical_samples() -> None:
    demos = make_episodes([6, 4], seed=18)
    agent = make_episodes([7, 5, 9, 3], seed=19, first_id=500)
    later = make_episodes([6, 6], seed=20, first_id=900)
    a = make(capacity=25, n=3)
    a.add_demos([ep.episode() for ep in demos], reward_fn=lambda r: r)
    feed_agent(a, agent)
    a.begin_episode(later[0].frame(0))  # an episode still running at the checkpoint
    a.add(1, 0.5, later[0].frame(1), False, False)
    b = a.sample(16, beta=1.0)
    a.update_priorities(b.indices, np.arange(16.0))
    state = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in a.state_dict().items()}
    c = make(capacity=25, n=3, seed=123)
    c.load_state_dict(state)
    assert len(c) == len(a) and c.num_demo == a.num_demo
    for _ in range(3):
        assert_batches_equal(a.sample(32, beta=0.6), c.sample(32, beta=0.6))
    for r in (a, c):
        r.add(2, 0.25, later[0].frame(2), True, False)
        feed_agent(r, later[1:])
    assert_batches_equal(a.sample(32, beta=0.6, demo_count=8), c.sample(32, beta=0.6, demo_count=8))
    with pytest.raises(ValueError, match="n_step is 3 in the state but 5 here"):
        make(capacity=25, n=5).load_state_dict(state)


def test_vector_observations_have_no_stack_axis() -> None:
    replay = PrioritizedReplay(
        100, (3,), np.float32, frame_stack=1, n_step=2, gamma=GAMMA, backend=BACKEND
    )
    replay.begin_episode(np.zeros(3, np.float32))
    for t in range(3):
        replay.add(t, 1.0, np.full(3, t + 1, np.float32), t == 2, False)
    batch = replay.sample(50, beta=1.0)
    assert batch.obs.shape == (50, 3) and batch.next_obs.shape == (50, 3)
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.obs[:, 0] + 1)
    t = batch.obs[:, 0].astype(int)
    np.testing.assert_allclose(batch.n_returns, np.where(t < 2, 1 + GAMMA, 1.0), rtol=1e-6)
    np.testing.assert_array_equal(batch.n_next_obs[:, 0], np.minimum(t + 2, 3))
    np.testing.assert_allclose(batch.n_discounts, np.where(t < 1, GAMMA**2, 0.0), rtol=1e-6)
    with pytest.raises(ValueError, match="frame_stack 1"):
        PrioritizedReplay(100, (3,), np.float32, frame_stack=4)


def test_bad_input_raises_one_clear_error() -> None:
    replay = make()
    with pytest.raises(ValueError, match="empty"):
        replay.sample(4, beta=1.0)
    with pytest.raises(ValueError, match="begin_episode"):
        replay.add(0, 0.0, np.zeros(SHAPE, np.float32), False, False)
    with pytest.raises(ValueError, match=r"shape \(2,\), expected \(1, 2\)"):
        replay.begin_episode(np.zeros(2, np.float32))
    bad = make_episodes([5], seed=21)[0].episode()
    bad.terminations[2] = True
    with pytest.raises(ValueError, match="demo episode 0: episode ends at step 2"):
        replay.add_demos([bad])
    bad = make_episodes([5], seed=21)[0].episode()
    bad.observations = bad.observations[:-1]
    with pytest.raises(ValueError, match=r"demo episode 0: observations have shape \(5, 1, 2\)"):
        replay.add_demos([bad])
    feed_agent(replay, make_episodes([5], seed=22))
    with pytest.raises(ValueError, match="before any agent data"):
        replay.add_demos([make_episodes([5], seed=21)[0].episode()])
    with pytest.raises(ValueError, match="non-finite"):
        replay.update_priorities(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError, match="out of range"):
        replay.update_priorities(np.array([10**6]), np.array([1.0]))
    with pytest.raises(ValueError, match="capacity 5 is too small"):
        make(capacity=5)


def test_benchmark_script_runs_small(capsys: pytest.CaptureFixture[str]) -> None:
    from benchmarks import bench_replay as bench

    argv = ["--capacity", "400", "--iters", "5", "--warmup", "1", "--episode-length", "50"]
    argv += ["--backend", BACKEND]
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert "| sample + update, 1 gather thread, median (us) |" in out and "machine: " in out
    per = float(out.split("memory bar (<= 7200 B per transition): ")[1].split(" B")[0])
    replay = PrioritizedReplay(400, (84, 84), np.uint8, backend=BACKEND)
    replay.begin_episode(np.zeros((84, 84), np.uint8))
    assert per == pytest.approx(replay.nbytes / 400, abs=0.5)


def test_rbs_demo_longer_than_the_ring_keeps_its_newest_part() -> None:
    demo = make_episodes([40], seed=23)
    replay = make(capacity=25, n=3, stack=3, demo_permanent=False)
    replay.add_demos([demo[0].episode()], reward_fn=lambda r: r)
    expect = expected_sampleable(demo, 25, 3, 3)
    assert len(replay) == replay.num_demo == len(expect) == 22  # 25 records, 2 lose history
    assert check_batch(replay.sample(600, beta=1.0), demo, 3, 3) == expect


def test_demos_added_in_two_calls_keep_their_priorities() -> None:
    first, second = make_episodes([5, 6], seed=24), make_episodes([4], seed=25, first_id=100)
    replay = make(n=2)
    replay.add_demos([ep.episode() for ep in first], reward_fn=lambda r: r)
    batch = replay.sample(8, beta=1.0)
    replay.update_priorities(batch.indices, np.full(8, 3.0))
    before = replay.tree.leaves[:13].copy()
    replay.add_demos([ep.episode() for ep in second], reward_fn=lambda r: r)
    np.testing.assert_array_equal(replay.tree.leaves[:13], before)
    assert len(replay) == replay.num_demo == 15
    check_batch(replay.sample(500, beta=1.0), first + second, 2, 3)


def test_all_zero_priorities_refuse_to_sample() -> None:
    replay = make(n=2, eps_agent=0.0)
    feed_agent(replay, make_episodes([4], seed=26))
    slots = np.unique(replay.sample(100, beta=1.0).indices)
    replay.update_priorities(slots, np.zeros(slots.size))
    with pytest.raises(ValueError, match="every priority is zero"):
        replay.sample(4, beta=1.0)


@pytest.mark.parametrize("dtype, shape, stack", [(np.float32, SHAPE, 3), (np.uint8, (84, 84), 4)])
def test_threaded_frame_copy_gives_the_same_batch(dtype, shape, stack) -> None:
    rng = np.random.default_rng(31)
    replay = PrioritizedReplay(3000, shape, dtype, stack, 4, GAMMA, backend=BACKEND)
    for _ in range(6):  # episodes of random frames, so a misplaced row cannot match by luck
        replay.begin_episode(rng.integers(0, 256, shape).astype(dtype))
        for t in range(n := int(rng.integers(3, 40))):
            frame = rng.integers(0, 256, shape).astype(dtype)
            replay.add(int(rng.integers(4)), 1.0, frame, t == n - 1, False)
    state = replay._rng.bit_generator.state
    one = replay.sample(500, beta=0.5)
    replay.gather_threads = 2
    assert replay.gather_threads == (2 if BACKEND == "numba" else 1)
    replay._rng.bit_generator.state = state
    torch_threads = torch.get_num_threads()
    two = replay.sample(500, beta=0.5)
    assert torch.get_num_threads() == torch_threads  # numba and torch share OpenMP
    for name in ("obs", "next_obs", "n_next_obs", "indices", "weights", "n_returns"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)
    with pytest.raises(ValueError, match="gather_threads must be at least 1"):
        replay.gather_threads = 0
