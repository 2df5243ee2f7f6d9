"""`--augment shift` (dqfd/augment.py): DrQ's random shift, by hand on small arrays, against
np.pad at every offset, per state of a batch, and never on what is stored or acted on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import rows, write_demos

from dqfd.augment import SHIFT_PAD, draw_offsets, shift_batch, shift_reference, shift_states
from dqfd.config import AUGMENTS, Config, preset
from dqfd.replay import Batch
from dqfd.train import augmenter, resume, train

GRID = np.arange(1, 10, dtype=np.uint8).reshape(1, 1, 3, 3)  # 1 2 3 / 4 5 6 / 7 8 9


@pytest.mark.parametrize(
    ("offset", "expected"),
    [
        ((1, 1), [[1, 2, 3], [4, 5, 6], [7, 8, 9]]),  # the middle: unchanged
        ((0, 0), [[1, 1, 2], [1, 1, 2], [4, 4, 5]]),  # content moves down and right
        ((2, 2), [[5, 6, 6], [8, 9, 9], [8, 9, 9]]),  # up and left
        ((0, 2), [[2, 3, 3], [2, 3, 3], [5, 6, 6]]),  # down and left
        ((2, 1), [[4, 5, 6], [7, 8, 9], [7, 8, 9]]),  # up only
    ],
)
def test_a_shift_by_hand_pads_with_the_edge_and_crops_at_the_offset(offset, expected):
    offsets = np.array([offset])
    for shift in (shift_reference, lambda s, o, p: shift_states((s,), o, p)):
        out = shift(GRID, offsets, 1)
        assert out.shape == GRID.shape and out.dtype == np.uint8
        assert out[0, 0].tolist() == expected


def test_the_fast_shift_equals_np_pad_at_every_offset_and_keeps_each_stack_together():
    rng = np.random.default_rng(0)
    pad = SHIFT_PAD
    offsets = np.stack(np.meshgrid(np.arange(2 * pad + 1), np.arange(2 * pad + 1)), -1)
    offsets = offsets.reshape(-1, 2)  # all 81 (dy, dx), one per state
    states = rng.integers(0, 256, (len(offsets), 4, 84, 84), dtype=np.uint8)
    out = shift_states((states[:40], states[40:]), offsets, pad)  # two parts, one after the other
    assert np.array_equal(out, shift_reference(states, offsets, pad))
    # the frames of one state move alike: a state of 4 equal frames stays 4 equal frames
    same = np.repeat(states[:, :1], 4, axis=1)
    out = shift_states((same,), offsets, pad)
    assert all(np.array_equal(out[:, 0], out[:, k]) for k in range(1, 4))
    # a shift moves the picture: only the middle offset leaves a random frame as it was
    moved = [not np.array_equal(out[i], same[i]) for i in range(len(offsets))]
    middle = [tuple(o) == (pad, pad) for o in offsets]
    assert moved == [not m for m in middle]


def test_offsets_cover_0_to_2_pad_uniformly():
    d = draw_offsets(np.random.default_rng(1), 90_000)
    assert d.min() == 0 and d.max() == 2 * SHIFT_PAD
    counts = np.bincount(d.ravel(), minlength=9) / d.size
    assert np.allclose(counts, 1 / 9, atol=0.005)


def frame_batch(b: int = 6) -> Batch:
    rng = np.random.default_rng(2)
    block = rng.integers(0, 256, (b, 9, 84, 84), dtype=np.uint8)  # as the replay gathers it
    return Batch(obs=block[:, :4], actions=np.arange(b), rewards=np.ones(b, np.float32),
                 next_obs=block[:, 1:5], discounts=np.full(b, 0.99, np.float32),
                 n_returns=np.ones(b, np.float32), n_next_obs=block[:, 5:],
                 n_discounts=np.full(b, 0.9, np.float32), is_demo=np.ones(b, bool),
                 weights=np.ones(b, np.float32), indices=np.arange(b))  # fmt: skip


def test_a_batch_shifts_its_three_states_independently_and_keeps_the_rest():
    batch = frame_batch()
    before = {k: v.copy() for k, v in vars(batch).items() if v is not None}
    out = shift_batch(batch, np.random.default_rng(3))
    offsets = draw_offsets(np.random.default_rng(3), 18)  # the draws shift_batch makes
    for k, part in enumerate(("obs", "next_obs", "n_next_obs")):
        expected = shift_reference(getattr(batch, part), offsets[6 * k : 6 * (k + 1)])
        assert np.array_equal(getattr(out, part), expected)
    assert not np.array_equal(offsets[:6], offsets[6:12])  # s_t and s_t+1 shift apart
    # one block in the learner's order, which it passes without another copy
    assert np.array_equal(out.stacked, np.concatenate([out.obs, out.next_obs, out.n_next_obs]))
    assert np.shares_memory(out.stacked, out.obs) and np.shares_memory(out.stacked, out.n_next_obs)
    for name, value in before.items():  # the sampled batch itself is left as it was
        assert np.array_equal(getattr(batch, name), value)
    for name in ("actions", "rewards", "discounts", "n_returns", "is_demo", "weights", "indices"):
        assert getattr(out, name) is getattr(batch, name)


def test_augment_none_leaves_the_batch_and_shift_needs_frames():
    rng = np.random.default_rng(0)
    assert augmenter(Config(), True, rng) is None
    assert augmenter(Config(), False, rng) is None
    shift = augmenter(Config().replace(augment="shift"), True, rng)
    assert shift is not None and shift(frame_batch()).obs.shape == (6, 4, 84, 84)
    with pytest.raises(ValueError, match="--augment shift shifts frames; .* vectors"):
        augmenter(Config().replace(augment="shift"), False, rng)
    cfg = Config()
    object.__setattr__(cfg, "augment", "flip")  # past the config's check, as a bug could
    with pytest.raises(ValueError, match=f"unknown augment 'flip'; known: {', '.join(AUGMENTS)}"):
        augmenter(cfg, True, rng)


def test_a_vector_run_refuses_the_shift_in_one_line(tmp_path: Path):
    demos = write_demos(tmp_path / "c.h5", "CartPole-v1", 1, max_steps=20)
    cfg = preset("dqfd", augment="shift", pretrain_updates=2, steps=0, mlp_hidden=8)
    with pytest.raises(ValueError, match="--augment shift shifts frames"):
        train(cfg, tmp_path / "run", demos, progress=False)


TINY_ATARI = dict(precision="fp32", pretrain_updates=6, steps=16, batch_size=4, log_every=2,
                  checkpoint_every=0, replay_capacity=200, target_update=5)  # fmt: skip


def test_shifted_updates_change_the_learning_not_the_buffer_and_resume_exactly(tmp_path: Path):
    torch.set_num_threads(1)
    demos = write_demos(tmp_path / "b.h5", episodes=1, max_steps=30)
    stored: dict[str, list[np.ndarray]] = {"plain": [], "shift": []}

    def keep_frames(name: str):  # the demo frames the buffer holds at updates 1 and 6
        def hook(tr):
            if tr.steps == 0 and tr.updates in (1, 6):
                stored[name].append(tr.replay.state_dict()["frames"].copy())

        return hook

    plain = train(preset("dqfd", **TINY_ATARI), tmp_path / "plain", demos, progress=False,
                  hook=keep_frames("plain"))  # fmt: skip
    cfg = preset("dqfd", augment="shift", **TINY_ATARI)
    full = train(cfg, tmp_path / "full", demos, progress=False, hook=keep_frames("shift"))
    # learning from shifted copies leaves the stored frames (what the agent acted on) alone
    assert len(stored["shift"]) == 2
    assert all(np.array_equal(f, stored["plain"][0]) for f in stored["plain"] + stored["shift"])
    cut = train(cfg, tmp_path / "cut", demos, progress=False,
                hook=lambda tr: setattr(tr, "stop_requested", tr.steps == 7))  # fmt: skip
    assert cut.interrupted
    done = resume(tmp_path / "cut", progress=False)
    assert (done.updates, done.steps) == (full.updates, full.steps) == (22, 16)
    assert plain.updates == full.updates
    ck = {r: torch.load(tmp_path / r / "checkpoint.pt", weights_only=True) for r in
          ("plain", "full", "cut")}  # fmt: skip
    online = {r: ck[r]["agent"]["online"] for r in ck}
    assert all(torch.equal(online["full"][k], online["cut"][k]) for k in online["full"])
    assert not all(torch.equal(online["full"][k], online["plain"][k]) for k in online["full"])
    assert ck["full"]["trainer"]["augment_rng"] == ck["cut"]["trainer"]["augment_rng"]
    assert done.returns == full.returns
    strip = lambda rs: [{k: v for k, v in r.items() if not k.endswith("_per_s")} for r in rs]  # noqa: E731
    assert strip(rows(tmp_path / "cut" / "metrics.csv")) == strip(
        rows(tmp_path / "full" / "metrics.csv")
    )


def test_the_cost_benchmark_runs_and_states_its_bar(monkeypatch, capsys):
    from benchmarks import bench_augment

    monkeypatch.setattr("sys.argv", ["bench_augment", "--iters", "2", "--warmup", "0",
                                     "--precision", "fp32"])  # fmt: skip
    bench_augment.main()
    out = capsys.readouterr().out
    assert "| shift alone |" in out and "machine: " in out
    assert "headline: the shift takes" in out and "the 5% bar" in out
