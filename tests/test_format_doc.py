"""docs/format.md alone lets someone replay an episode: its replayer, run as written, gives the
recorded bytes, for games that end partway through a step and for time limits."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from datasets.env import make_env, settings_for
from datasets.episode import rollout

DOC = REPO / "docs" / "format.md"
V1 = REPO / "tests" / "data" / "v1_demos.h5"


def doc_code(section: str) -> list[str]:
    """The python code blocks of one `## ` section of docs/format.md."""
    text = DOC.read_text()
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", body, flags=re.S)


@pytest.fixture(scope="module")
def replayer() -> dict:
    replay_code, _ = doc_code("Replaying an episode with gymnasium alone")
    namespace: dict = {}
    exec(compile(replay_code, str(DOC), "exec"), namespace)  # noqa: S102 - our own doc
    return namespace


@pytest.mark.parametrize(
    "max_frames, seed, repeats",
    [
        (108_000, 1, 1),  # a game over on the first repeat of the last step
        (108_000, 4, 3),  # ... on the third
        (150, 0, 4),  # the frame limit, counted from the reset (no-ops included), on the fourth
        (150, 1, 1),  # ... on the first
    ],
)
def test_the_documented_replayer_gives_the_recorded_bytes(replayer, max_frames, seed, repeats):
    settings = settings_for("breakout", max_episode_frames=max_frames)
    env = make_env(settings)
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=seed)
    noop_frames = info["frame"]
    policy = lambda obs, info: int(rng.integers(18))  # noqa: E731
    for k in range(seed):  # random play of seeds 0, 1, ... in turn: the rows' cases
        rollout(settings, policy, k, "policy:x", env=env)
    ep = rollout(settings, policy, seed, "policy:random", env=env)
    last_repeats = env.unwrapped._frame - noop_frames - settings.frame_skip * (ep.length - 1)
    assert last_repeats == repeats  # the case this row is about
    out = replayer["replay"](json.loads(settings.to_json()), seed, ep.actions)
    for name in ("observations", "rewards", "terminations", "truncations", "lives"):
        assert np.array_equal(out[name], getattr(ep, name)), name


def test_the_documented_comparison_passes_on_a_version_1_file(replayer, tmp_path, monkeypatch):
    _, compare = doc_code("Replaying an episode with gymnasium alone")
    monkeypatch.chdir(tmp_path)
    Path("demos.h5").write_bytes(V1.read_bytes())
    exec(compile(compare, str(DOC), "exec"), dict(replayer))  # noqa: S102 - our own doc
