"""The machine a run trains on, as its config.json records it: CPU model, cores, threads."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, or what platform knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_record(threads: int) -> dict[str, str | int]:
    """config.json's description of this machine, with the torch `threads` the run uses."""
    return {
        "machine": f"{platform.machine()} {os.cpu_count()} cpus",
        "cpu": cpu_model(),
        "torch_threads": threads,
    }
