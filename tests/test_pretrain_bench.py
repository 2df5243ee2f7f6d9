"""benchmarks/bench_pretrain.py: the held-out split, the stacking it evaluates on (the same as
the buffer's), the synthetic demonstrator, and the data-defect check itself: the trainer must
learn an action painted into the state's last frame within a few hundred updates."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import write_demos

from benchmarks import bench_pretrain as bp
from dqfd.replay import PrioritizedReplay
from dqfd.train import load_demos

# cross-entropy only (one forward pass an update): the cheapest learner that shows alignment
VARIANT, UPDATES = "imitation:lr=0.001", 150


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "breakout.h5"
    return load_demos(write_demos(path, "breakout", 3, max_steps=250))


def test_split_holds_out_whole_blocks_and_keeps_every_other_step(demos):
    settings, episodes = demos
    pieces, pairs, actions = bp.split_demos(episodes, holdout=0.1, block=50, seed=3)
    assert sum(p.length for p in pieces) + len(pairs) == sum(e.length for e in episodes)
    for e, ep in enumerate(episodes):  # at most 5 blocks of 50 steps: 10% is one block
        held = pairs[pairs[:, 0] == e, 1]
        (block,) = set(held // 50)
        assert held.tolist() == list(range(50 * block, min(50 * block + 50, ep.length)))
    assert (actions == [episodes[e].actions[t] for e, t in pairs]).all()
    # a piece cut before the episode's end is a truncation; the episode's own end stays
    for p in pieces:
        assert p.observations.shape[0] == p.length + 1
        assert p.terminations[:-1].sum() == 0 and p.truncations[:-1].sum() == 0
    assert sum(p.terminations[-1] or p.truncations[-1] for p in pieces) == len(pieces)


def test_held_out_states_are_stacked_as_the_buffer_stacks_them(demos):
    settings, episodes = demos
    ep = episodes[0]
    buf = PrioritizedReplay(capacity=10, obs_shape=(84, 84), obs_dtype=np.dtype(np.uint8),
                            frame_stack=4, n_step=3, gamma=0.99, seed=0)  # fmt: skip
    buf.add_demos([ep])
    steps = np.array([0, 1, 2, 3, 4, 100, ep.length - 1])
    got = bp.stacked_states(episodes, np.stack([np.zeros_like(steps), steps], 1), 4)
    batch = buf._gather(steps.astype(np.int64))  # demo slot k is step k of the first episode
    assert np.array_equal(got, batch.obs)
    assert np.array_equal(batch.actions, ep.actions[steps])
    assert np.array_equal(got[0], np.repeat(ep.observations[:1], 4, axis=0))  # reset repeated


def test_synthetic_actions_are_painted_into_the_frame_they_act_on(demos):
    settings, episodes = demos
    syn = bp.synthetic(episodes, seed=1)
    for ep in syn:
        corner = np.array([ep.observations[t, r + 5, c + 5] == 255
                           for t in range(ep.length) for r, c in bp._CORNERS]).reshape(-1, 4)
        k = np.searchsorted(bp.SYNTHETIC_ACTIONS, ep.actions)
        assert (corner[np.arange(ep.length), k]).all()
    assert set(np.concatenate([e.actions for e in syn]).tolist()) == set(bp.SYNTHETIC_ACTIONS)


def test_the_trainer_learns_an_action_painted_into_the_last_frame(demos):
    """The data-defect check: with stacks and actions aligned the learner separates the four
    actions in a few hundred updates (measured with bench_pretrain.py --synthetic on Pong
    frames: 100% held-out agreement by update 75 for DQfD, 175 for imitation at lr 2.5e-4);
    the same network shown each state one frame late is at chance (25%)."""
    torch.set_num_threads(2)
    settings, episodes = demos
    syn = bp.synthetic(episodes, seed=0)
    pieces, pairs, actions = bp.split_demos(syn, seed=0)
    states = bp.stacked_states(syn, pairs, 4)
    late = bp.stacked_states(syn, np.stack([pairs[:, 0], np.maximum(pairs[:, 1] - 1, 0)], 1), 4)
    curve = bp.pretrain_curve(VARIANT, settings, pieces, states, actions, updates=UPDATES,
                              eval_every=UPDATES, base={"precision": "fp32"})  # fmt: skip
    assert curve.agreement[-1] >= 0.95, curve
    # the same network shown each state one frame late is at chance: the check can fail
    assert bp.agreement(curve.agent, late, actions) < 0.45
