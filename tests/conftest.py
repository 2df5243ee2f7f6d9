"""Shared test set-up: no screen, no sound, and small demo files made on the fly."""

from __future__ import annotations

import os
import signal
import sys

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
# A shell starts background jobs (`make test &`, nohup) with Ctrl-C ignored, and children
# inherit that: the Ctrl-C tests need SIGINT to work here and in the processes they start.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from datasets.env import make_env, settings_for  # noqa: E402
from datasets.episode import rollout  # noqa: E402
from datasets.writer import DemoWriter  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample_demos.h5"


def rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file of a run directory (metrics.csv, episodes.csv, evals.csv)."""
    import csv

    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def tiny_cartpole_run(root: Path, steps: int) -> Path:
    """A finished DQfD run on CartPole in root/run (5 pre-training updates, `steps` steps)."""
    from dqfd.config import preset
    from dqfd.train import train

    demos = write_demos(root / "cp.h5", "CartPole-v1", 1, max_steps=40, scripted="cartpole")
    cfg = preset("dqfd", pretrain_updates=5, steps=steps, log_every=5, checkpoint_every=0,
                 mlp_hidden=8, batch_size=4)  # fmt: skip
    train(cfg, root / "run", demos, progress=False)
    return root / "run"


def tiny_atari_run(root: Path) -> Path:
    """A Breakout run in root/run after 2 pre-training updates: an untrained but real 18-action
    network on 4 stacked 84x84 frames."""
    from dqfd.config import preset
    from dqfd.train import train

    demos = write_demos(root / "b.h5", "breakout", 1, max_steps=40)
    cfg = preset("dqfd", pretrain_updates=2, steps=0, batch_size=4, log_every=1,
                 checkpoint_every=0, replay_capacity=100)  # fmt: skip
    train(cfg, root / "run", demos, progress=False)
    return root / "run"


def write_demos(
    path: Path,
    game: str = "breakout",
    episodes: int = 2,
    max_steps: int | None = 60,
    seed: int = 0,
    scripted: str | None = None,
) -> Path:
    """A small demo file: a uniformly random policy, or the `scripted` demonstrator.

    Episode k is reset with seed `seed + k`; `max_steps` cuts each episode (None: play on).
    """
    from recorder.scripted import make_scripted

    settings = settings_for(game)
    env = make_env(settings)
    rng = np.random.default_rng(seed)
    if scripted is None:
        policy, source = lambda obs, info: int(rng.integers(env.action_space.n)), "policy:random"
    else:
        policy, source = make_scripted(scripted, env), f"policy:scripted:{scripted}"
    writer = DemoWriter(path, settings)
    for k in range(episodes):
        ep = rollout(settings, policy, seed=seed + k, source=source, max_steps=max_steps, env=env)
        writer.write(ep)
    return path


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One torch thread in every test that uses torch: the machine is shared."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


@pytest.fixture
def atari_demos(tmp_path: Path) -> Path:
    """Two 60-step random Breakout episodes."""
    return write_demos(tmp_path / "breakout.h5")
