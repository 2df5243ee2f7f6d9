"""The replay check passes on an honest file and points at the first tampered step."""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import pytest
from conftest import SAMPLE, write_demos
from synthetic import reseal, write_synthetic

from datasets.env import make_env, settings_for
from datasets.episode import rollout
from datasets.replay_check import replay_check

LEFTWARD = {4, 7, 9, 12, 15, 17}  # actions that move the Breakout paddle left


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_demos(tmp_path_factory.mktemp("rc") / "breakout.h5", max_steps=50)


def tamper(honest: Path, tmp: Path, edit: Callable[[h5py.File], None]) -> Path:
    path = tmp / "tampered.h5"
    shutil.copy(honest, path)
    with h5py.File(path, "a") as f:
        edit(f)
    return reseal(path)  # a forgery consistent enough to pass every check but the replay


def test_honest_file_passes_and_is_not_modified(honest: Path) -> None:
    before = digest(honest)
    done: list[int] = []
    results = replay_check(honest, progress=done.append)
    assert [r.ok for r in results] == [True, True]
    assert [r.checked for r in results] == [50, 50]
    assert sum(done) == 100  # progress covers every step
    assert digest(honest) == before


def test_changed_action_is_found_at_its_step(honest: Path, tmp_path: Path) -> None:
    k = 30

    def edit(f: h5py.File) -> None:
        old = int(f["episode_1/actions"][k])
        f["episode_1/actions"][k] = 3 if old in LEFTWARD else 4  # RIGHT <-> LEFT

    results = replay_check(tamper(honest, tmp_path, edit))
    assert results[0].ok
    r = results[1]
    assert not r.ok
    assert (r.step, r.field, r.index, r.checked) == (k, "observations", k + 1, k)
    assert str(r).startswith(f"episode_1: replay differs at step {k}: observations[{k + 1}]")


def test_changed_reward_is_found_at_its_step(honest: Path, tmp_path: Path) -> None:
    def edit(f: h5py.File) -> None:
        f["episode_0/rewards"][17] += 1.0

    r = replay_check(tamper(honest, tmp_path, edit))[0]
    assert (r.ok, r.step, r.field, r.index) == (False, 17, "rewards", 17)


def test_changed_frame_is_found_at_its_step(honest: Path, tmp_path: Path) -> None:
    def edit(f: h5py.File) -> None:
        f["episode_0/observations"][25, 40, 40] ^= 0xFF

    r = replay_check(tamper(honest, tmp_path, edit))[0]
    assert (r.ok, r.step, r.field, r.index) == (False, 24, "observations", 25)
    assert "1 of 7056 values differ" in r.detail


def test_changed_reset_frame_and_seed(honest: Path, tmp_path: Path) -> None:
    def edit(f: h5py.File) -> None:
        f["episode_0/observations"][0, 0, 0] ^= 1
        f["episode_1"].attrs["seed"] = 1234  # another seed: another number of no-op starts

    r0, r1 = replay_check(tamper(honest, tmp_path, edit))
    assert (r0.ok, r0.step, r0.field, r0.index) == (False, -1, "observations", 0)
    assert not r1.ok and r1.step is not None and r1.step < 50


def test_changed_terminal_flag(honest: Path, tmp_path: Path) -> None:
    def edit(f: h5py.File) -> None:
        f["episode_0/terminations"][10] = True

    r = replay_check(tamper(honest, tmp_path, edit))[0]
    assert (r.ok, r.step, r.field) == (False, 10, "terminations")


def test_rgb_screens_are_checked(tmp_path: Path) -> None:
    settings = settings_for("breakout")
    env = make_env(settings, keep_rgb=True)
    ep = rollout(settings, lambda o, i: 1, seed=5, source="policy:fire", keep_rgb=True,
                 max_steps=15, env=env)  # fmt: skip
    path = write_synthetic(tmp_path / "rgb.h5", [ep], settings)
    assert replay_check(path)[0].ok
    with h5py.File(path, "a") as f:
        f["episode_0/rgb"][9, 100, 80, 1] ^= 0xFF
    r = replay_check(path)[0]
    assert (r.ok, r.step, r.field, r.index) == (False, 8, "rgb", 9)


def test_gym_episode(tmp_path: Path) -> None:
    from recorder.scripted import make_scripted

    settings = settings_for("CartPole-v1")
    env = make_env(settings)
    ep = rollout(settings, make_scripted("cartpole", env), seed=2, source="policy:cartpole",
                 max_steps=80, env=env)  # fmt: skip
    path = write_synthetic(tmp_path / "cp.h5", [ep], settings)
    assert replay_check(path)[0].ok
    with h5py.File(path, "a") as f:
        f["episode_0/actions"][40] = 1 - f["episode_0/actions"][40]
    r = replay_check(path)[0]
    assert (r.ok, r.step, r.field, r.index) == (False, 40, "observations", 41)


@pytest.mark.skipif(not SAMPLE.exists(), reason="the bundled sample file is not there yet")
def test_bundled_sample_replays() -> None:
    before = digest(SAMPLE)
    (r,) = replay_check(SAMPLE, episodes=[0])
    assert r.ok, str(r)
    assert digest(SAMPLE) == before


def test_episode_without_seed_is_reported_not_replayed(honest: Path, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from cli import main

    def edit(f: h5py.File) -> None:
        f["episode_0"].attrs["seed"] = -1  # as importers store an unknown seed
        f["episode_0"].attrs["source"] = "import:atari-head"

    path = tamper(honest, tmp_path, edit)
    r0, r1 = replay_check(path)
    assert (r0.ok, r0.checked) == (None, 0) and "cannot be replayed" in str(r0)
    assert r1.ok
    result = CliRunner().invoke(main, ["inspect", str(path), "--replay"])
    assert result.exit_code == 0, result.output
    assert "episode_0: not replayed" in result.stdout
