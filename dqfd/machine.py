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


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask; all cores where unknown)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def auto_threads() -> int:
    """`--threads auto`: the cores this process may use that other processes are not using
    (its affinity, less the share of the 1-minute load average that falls on them), at least
    1. On 2 cores with a load average of about 8, 2 threads ran a pre-training update 10-20x
    slower than 1 thread did (threads that wait for each other at every operation, one of them
    off its core)."""
    cores = usable_cores()
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # not available: take the cores as free
        return cores
    busy = load / (os.cpu_count() or cores)  # the share of every core others keep busy
    return max(1, min(cores, round(cores * (1 - busy))))


def parse_threads(value: int | str) -> int | str:
    """A thread count as given: "auto" (kept, resolved by `choose_threads`) or a whole number
    >= 1; ValueError says what is wrong."""
    if isinstance(value, int) or value == "auto":
        n = value
    else:
        try:
            n = int(str(value))
        except ValueError:
            raise ValueError(f"{value!r} is not 'auto' or a whole number of threads") from None
    if n != "auto" and n < 1:
        raise ValueError(f"{value} is not 'auto' or a number of threads >= 1")
    return n


def choose_threads(threads: int | str) -> int:
    """The torch threads for `threads` ("auto": `auto_threads`, silently); ValueError for more
    than the cores this process may use, which only slow every update down."""
    cores = usable_cores()
    n = auto_threads() if threads == "auto" else int(threads)
    if n > cores:
        raise ValueError(
            f"{n} is more than the {cores} CPU core{'s' * (cores != 1)} this process may use"
        )
    return n
