"""The statistics of the sweep's tables: means with 95% Student t intervals over seeds."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dqfd.verdict import t95


def t975(df: int) -> float:
    """The 97.5% quantile of Student's t with `df` degrees of freedom (nan below 1): the one
    table, `dqfd.verdict.t95`'s."""
    return math.nan if df < 1 else t95(df)


def mean_ci(values: Any) -> tuple[float, float]:
    """Mean and the half-width of its 95% t-interval (nan half-width for one value)."""
    v = np.asarray([x for x in values if x == x], dtype=float)  # drop nan
    if len(v) == 0:
        return math.nan, math.nan
    if len(v) == 1:
        return float(v[0]), math.nan
    return float(v.mean()), float(t975(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


def fmt_ci(m: float, h: float, digits: int = 1) -> str:
    """`m ± h` to `digits` decimals (`m` alone when there is no interval; n/a for nan)."""
    if m != m:
        return "n/a"
    return f"{m:.{digits}f}" if h != h else f"{m:.{digits}f} ± {h:.{digits}f}"
