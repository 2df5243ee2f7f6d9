"""One line naming the machine a benchmark ran on, and how loaded it was."""

from __future__ import annotations

import os
import platform

from dqfd.machine import cpu_model


def describe(*extra: str) -> str:
    """Platform, Python, CPU, logical CPUs, load average, then `extra` items."""
    load = f"load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    parts = [
        platform.platform(),
        f"Python {platform.python_version()}",
        cpu_model(),
        f"{os.cpu_count()} logical CPUs",
        load,
        *extra,
    ]
    return ", ".join(p for p in parts if p)
