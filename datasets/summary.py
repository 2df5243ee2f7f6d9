"""Summarize a demo file as JSON-ready dicts: one row per episode, totals, the action
histogram with action names, and reward statistics.

Only the attributes and the small per-step columns (actions, rewards) are read; frames stay
on disk, so summarizing a file larger than memory is cheap.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from datasets.format import EPISODE_ATTRS, FORMAT_VERSION, EpisodeInfo, record_value
from datasets.reader import DemoFile
from datasets.text import escape_controls
from datasets.validate import Report


def _num(x: float) -> float | None:
    """A float for JSON: NaN and infinity become None."""
    x = float(x)
    return x if math.isfinite(x) else None


SLOW_RATE = 0.9  # an achieved rate under 90% of the target is flagged


def _rate(value: Any) -> float | None:
    """A rate from an episode's meta: a finite number >= 0 (not a bool), else None."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    return float(value) if ok and math.isfinite(value) and value >= 0 else None


def play_rate(meta: dict[str, Any]) -> dict[str, Any]:
    """The keyboard recorder's rates of an episode (its meta's `steps_per_second`, the target,
    and `achieved_steps_per_second`), and `slow` when it achieved under 90% of the target;
    empty when the episode did not record an achieved rate."""
    achieved = _rate(meta.get("achieved_steps_per_second")) if isinstance(meta, dict) else None
    if achieved is None:
        return {}
    target = _rate(meta.get("steps_per_second")) or None
    slow = target is not None and achieved < SLOW_RATE * target
    return {"steps_per_second": target, "achieved_steps_per_second": achieved, "slow": slow}


def episode_row(info: EpisodeInfo, valid: bool = True) -> dict[str, Any]:
    """The table row of one episode: its attributes (datasets/format.py's EPISODE_ATTRS, under
    their `shown_as` keys), and `play_rate`'s keys where the episode has them."""
    attrs = {a.shown_as: record_value(info, a) for a in EPISODE_ATTRS if a.shown_as is not None}
    return {
        "id": info.index,
        "name": info.name,
        "game": info.settings.display_name,
        **{k: _num(v) if isinstance(v, float) else v for k, v in attrs.items()},
        "valid": bool(valid),
        "has_rgb": info.has_rgb,
        **play_rate(info.meta),
    }


def _stats(x: np.ndarray) -> dict[str, float | None]:
    if x.size == 0:
        return {k: None for k in ("mean", "std", "min", "median", "max")}
    return {
        "mean": _num(np.mean(x)),
        "std": _num(np.std(x)),
        "min": _num(np.min(x)),
        "median": _num(np.median(x)),
        "max": _num(np.max(x)),
    }


def reward_stats(rewards: np.ndarray, scores: np.ndarray, top: int = 10) -> dict[str, Any]:
    """Statistics of per-step raw rewards and per-episode scores.

    `values` lists the `top` most frequent distinct reward values with their counts.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values, counts = np.unique(rewards, return_counts=True)
    order = np.argsort(-counts, kind="stable")[:top]
    return {
        "steps": int(rewards.size),
        "sum": _num(rewards.sum()),
        "positive": int((rewards > 0).sum()),
        "negative": int((rewards < 0).sum()),
        "zero": int((rewards == 0).sum()),
        "per_step": _stats(rewards),
        "per_episode_score": _stats(np.asarray(scores, dtype=np.float64)),
        "values": [{"value": _num(values[i]), "count": int(counts[i])} for i in order],
    }


def action_histogram(actions: np.ndarray, names: tuple[str, ...]) -> list[dict[str, Any]]:
    """Count and fraction of every action id, named."""
    counts = np.bincount(np.asarray(actions, dtype=np.int64), minlength=len(names))
    total = max(int(counts.sum()), 1)
    return [
        {"id": i, "name": names[i], "count": int(c), "fraction": float(c) / total}
        for i, c in enumerate(counts[: len(names)])
    ]


def _column(demos: DemoFile, i: int, key: str) -> np.ndarray:
    """A small column of the i-th episode: as validation read it, else from the file."""
    rows = demos.checked_columns.get((demos.episodes[i].name, key))
    return demos.group(i)[key][()] if rows is None else rows


def summarize(demos: DemoFile, report: Report | None = None) -> dict[str, Any]:
    """The whole summary of an open demo file.

    Episodes with validation errors in `report` are listed (valid = false) but left out of
    the totals, the histogram and the reward statistics.
    """
    invalid = report.invalid_episodes if report is not None else set()
    rows = [episode_row(e, e.name not in invalid) for e in demos.episodes]
    good = [i for i, e in enumerate(demos.episodes) if e.name not in invalid]
    actions = [_column(demos, i, "actions") for i in good]
    rewards = [_column(demos, i, "rewards") for i in good]
    all_actions = np.concatenate(actions) if actions else np.zeros(0, np.int64)
    all_rewards = np.concatenate(rewards) if rewards else np.zeros(0, np.float32)
    scores = np.array([demos.episodes[i].score for i in good], dtype=np.float64)
    infos = [demos.episodes[i] for i in good]
    return {
        "file": str(demos.path),
        "format": demos.attrs.get("format"),
        "format_version": demos.version,
        "checksums": demos.checksums,
        "digests": demos.digests,
        "index": demos.indexed and demos.index_readable,
        "created": demos.attrs.get("created"),
        "created_by": demos.attrs.get("created_by"),
        "ale_version": demos.attrs.get("ale_version"),
        "gymnasium_version": demos.attrs.get("gymnasium_version"),
        "opencv_version": demos.attrs.get("opencv_version"),
        "rom_md5": demos.attrs.get("rom_md5"),
        "game": demos.settings.display_name,
        "settings": json_settings(demos),
        "episodes": rows,
        "totals": {
            "episodes": len(rows),
            "valid_episodes": len(good),
            "steps": int(sum(e.length for e in infos)),
            "score": _num(scores.sum()),
            "duration_s": _num(sum(e.duration_s for e in infos)),
            "sources": dict(Counter(e.source for e in infos)),
            "end_reasons": dict(Counter(e.end_reason for e in infos)),
        },
        "actions": action_histogram(all_actions, demos.settings.action_names),
        "rewards": reward_stats(all_rewards, scores),
    }


def json_settings(demos: DemoFile) -> dict[str, Any]:
    """The file's environment settings as a dict."""
    return json.loads(demos.settings.to_json())


def digest_line(summary: dict[str, Any], quick: bool) -> str:
    """`inspect`'s line on the content digests (format version 3) or on their absence."""
    if summary["digests"] and quick and summary.get("index"):
        return (
            "Digests (--quick, from the episode index): every index row compared with its "
            "digest, actions and rewards read and compared; the groups' attributes, the other "
            "columns and the frames not read"
        )
    if summary["digests"]:
        return "Digests: CRC-32 of the attributes and " + (
            "the small columns compared; frames not read (--quick)"
            if quick
            else "of every dataset's rows compared (they cover the chunk index)"
        )
    return (
        f"Digests: none (format version {summary['format_version']}): damage to the chunk "
        "index (which rows a chunk holds) cannot be detected; `dqfd merge FILE --out NEW` "
        f"copies it into a new file of version {FORMAT_VERSION}, which has them"
    )


def for_display(value: Any, markup: Callable[[str], str] | None = None) -> Any:
    """A summary (or any part of it) with every string's control characters escaped, then
    passed through `markup` (e.g. `rich.markup.escape`, so that text from the file cannot be
    read as markup), for showing on a terminal; `--json` needs neither (JSON escapes them)."""
    if isinstance(value, str):
        text = escape_controls(value)
        return markup(text) if markup is not None else text
    if isinstance(value, dict):
        return {k: for_display(v, markup) for k, v in value.items()}
    if isinstance(value, list):
        return [for_display(v, markup) for v in value]
    return value
