"""Replay check: re-run every episode's actions from its seed through the environment factory
and report the first step where the file and the environment disagree.

A file passes when, for every episode, the reset observation, each reward, each observation,
each lives count and each terminal flag are the ones the environment produces. The file is
opened read-only and frames are read a block at a time, so any file size works; a part of the
file that cannot be read fails its episode, naming the file, the dataset and the rows.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from datasets.env import make_env
from datasets.reader import DemoFile
from datasets.text import escape_controls
from datasets.validate import read_error

BLOCK_ROWS = 512  # observation rows read from the file at a time


@dataclass(frozen=True)
class ReplayResult:
    """Outcome of replaying one episode.

    On a mismatch, `step` is the action index whose outcome differs (-1: the reset
    observation), `field` the dataset and `index` its row (observations row = step + 1).
    When part of the episode cannot be read, `ok` is False, `step` None and `detail` names the
    file and rows. `ok` is None for an episode that cannot be replayed (no seed: imported),
    with `detail` saying why.
    """

    episode: str
    steps: int
    checked: int  # steps replayed before the first difference (all of them when ok)
    ok: bool | None
    step: int | None = None
    field: str | None = None
    index: int | None = None
    detail: str = ""

    def __str__(self) -> str:
        return escape_controls(self._text())

    def _text(self) -> str:
        if self.ok:
            return f"{self.episode}: replay matches ({self.steps} steps)"
        if self.ok is None:
            return f"{self.episode}: not replayed: {self.detail}"
        if self.step is None:
            return f"{self.episode}: {self.field}: {self.detail}"
        where = f"{self.field}[{self.index}]"
        return f"{self.episode}: replay differs at step {self.step}: {where} {self.detail}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _frame_diff(stored: np.ndarray, actual: np.ndarray) -> str | None:
    if stored.shape != actual.shape:
        return f"shape {stored.shape} in the file, {actual.shape} from the environment"
    differ = stored != actual
    if not differ.any():
        return None
    return f"{int(differ.sum())} of {differ.size} values differ"


class _Unreadable(Exception):
    """Part of an episode that cannot be read: `field` and, for frames, the first row."""

    def __init__(self, field: str, rows: str, cause: BaseException):
        super().__init__(f"{field} {rows}: {read_error(cause)}")
        self.field, self.rows, self.cause = field, rows, cause


def _column(g: Any, name: str) -> np.ndarray:
    try:
        return g[name][()]
    except (KeyError, OSError, RuntimeError) as e:
        raise _Unreadable(name, "", e) from e


class _Rows:
    """Sequential reader of a frame dataset in blocks."""

    def __init__(self, dataset: Any, name: str):
        self.d, self.name = dataset, name
        self.start = 0
        self.block = dataset[0:0]

    def __getitem__(self, i: int) -> np.ndarray:
        if not self.start <= i < self.start + len(self.block):
            self.start = i
            try:
                self.block = self.d[i : i + BLOCK_ROWS]
            except (OSError, RuntimeError, ValueError) as e:
                last = min(i + BLOCK_ROWS, self.d.shape[0]) - 1
                raise _Unreadable(self.name, f"rows {i}..{last}", e) from e
        return self.block[i - self.start]


def replay_episode(
    demos: DemoFile, i: int, env: Any = None, progress: Callable[[int], None] | None = None
) -> ReplayResult:
    """Replay the i-th episode (position in `demos.episodes`) and compare step by step."""
    info = demos.episodes[i]
    if info.seed < 0:
        reason = f"no reset seed (source {info.source}), so it cannot be replayed"
        return ReplayResult(info.name, info.length, 0, None, detail=reason)
    try:
        return _replay(demos, i, env, progress)
    except _Unreadable as e:
        where = f" ({e.rows})" if e.rows else ""
        detail = f"cannot be read from {demos.path}{where}: {read_error(e.cause)}"
        return ReplayResult(info.name, info.length, 0, False, None, e.field, None, detail)


def _replay(
    demos: DemoFile, i: int, env: Any, progress: Callable[[int], None] | None
) -> ReplayResult:
    info = demos.episodes[i]
    g = demos.group(i)
    actions, rewards, terms, truncs, lives = (
        _column(g, k) for k in ("actions", "rewards", "terminations", "truncations", "lives")
    )
    n = len(actions)
    screens = _Rows(g["rgb"], "rgb") if info.has_rgb else None
    obs_rows = _Rows(g["observations"], "observations")
    env = env if env is not None else make_env(info.settings, keep_rgb=info.has_rgb)

    def fail(step: int, field: str, index: int, detail: str) -> ReplayResult:
        return ReplayResult(info.name, n, max(step, 0), False, step, field, index, detail)

    obs, env_info = env.reset(seed=info.seed)
    diff = _frame_diff(obs_rows[0], np.asarray(obs))
    if diff:
        return fail(-1, "observations", 0, f"(reset observation): {diff}")
    if screens is not None:
        diff = _frame_diff(screens[0], env_info["rgb"])
        if diff:
            return fail(-1, "rgb", 0, f"(reset screen): {diff}")
    done_every = max(n // 100, 1)
    for t in range(n):
        obs, reward, terminated, truncated, env_info = env.step(int(actions[t]))
        if np.float32(reward) != rewards[t]:
            return fail(
                t, "rewards", t, f"is {rewards[t]:g} in the file, {reward:g} from the environment"
            )
        diff = _frame_diff(obs_rows[t + 1], np.asarray(obs))
        if diff:
            return fail(t, "observations", t + 1, diff)
        if screens is not None:
            diff = _frame_diff(screens[t + 1], env_info["rgb"])
            if diff:
                return fail(t, "rgb", t + 1, diff)
        if int(env_info.get("lives", 0)) != int(lives[t]):
            return fail(
                t,
                "lives",
                t,
                f"is {int(lives[t])} in the file, {int(env_info.get('lives', 0))} "
                "from the environment",
            )
        if bool(terminated) != bool(terms[t]):
            return fail(
                t,
                "terminations",
                t,
                f"is {bool(terms[t])} in the file, {bool(terminated)} from the environment",
            )
        if truncated and not truncs[t]:
            return fail(
                t,
                "truncations",
                t,
                "the environment's time limit ends the episode here, the file does not",
            )
        if (terminated or truncated) and t < n - 1:
            return fail(
                t,
                "actions",
                t + 1,
                f"the environment ended the episode at step {t}; the file goes on to step {n - 1}",
            )
        if progress is not None and (t + 1) % done_every == 0:
            progress(done_every)
    if info.end_reason == "time_limit" and not truncated:
        return fail(
            n - 1,
            "truncations",
            n - 1,
            "the file says time limit, the environment did not truncate",
        )
    if progress is not None:
        progress(n % done_every)
    return ReplayResult(info.name, n, n, True)


def replay_check(
    source: DemoFile | str | os.PathLike,
    episodes: list[int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[ReplayResult]:
    """Replay the given episodes (positions; default all) of a file; one result each.

    `progress`, if given, is called with numbers of steps replayed (they sum to the steps of
    the episodes checked).
    """
    if not isinstance(source, DemoFile):
        with DemoFile(Path(source)) as demos:
            return replay_check(demos, episodes, progress)
    demos = source
    envs: dict[tuple[str, bool], Any] = {}
    results = []
    for i in range(len(demos)) if episodes is None else episodes:
        info = demos.episodes[i]
        key = (info.settings.to_json(), info.has_rgb)
        if key not in envs:
            envs[key] = make_env(info.settings, keep_rgb=info.has_rgb)
        results.append(replay_episode(demos, i, envs[key], progress))
    for env in envs.values():
        env.close()
    return results
