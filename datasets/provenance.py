"""What made a demo file: the versions of the packages that decide its bytes, stored at the root
of every file, and the warnings a reader prints when the running ones differ.

ale-py runs the game, gymnasium wraps it, OpenCV resizes the frames (INTER_AREA), and the ROM
is the game itself: a different version of any of them may replay an episode differently.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from functools import lru_cache

from datasets.env import EnvSettings
from datasets.text import escape_controls

# Root attribute -> the package it records, as a warning names it.
VERSION_ATTRS: dict[str, str] = {
    "ale_version": "ale-py",
    "gymnasium_version": "gymnasium",
    "opencv_version": "opencv",
}
ROM_ATTR = "rom_md5"


def _version(distribution: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(distribution)
    except PackageNotFoundError:
        return "unknown"


@lru_cache(maxsize=1)
def _opencv_version() -> str:
    import cv2

    return str(cv2.__version__)


@lru_cache(maxsize=64)
def rom_md5(game: str) -> str:
    """MD5 of the installed ROM of an ALE game (`""` when ale-py has no ROM of that name)."""
    from ale_py import roms

    try:
        path = roms.get_rom_path(game)
    except Exception:  # noqa: BLE001 - ale-py raises several kinds for an unknown ROM
        return ""
    if path is None:
        return ""
    with open(path, "rb") as f:
        return hashlib.md5(f.read()).hexdigest()


def tool_versions(settings: EnvSettings | None = None) -> dict[str, str]:
    """Root attributes of a new file: this tool's, ale-py's, gymnasium's and OpenCV's versions,
    and for an Atari game the MD5 of its ROM."""
    out = {
        "created_by": f"dqfd {_version('dqfd')}",
        "ale_version": _version("ale-py"),
        "gymnasium_version": _version("gymnasium"),
        "opencv_version": _opencv_version(),
    }
    if settings is not None and settings.kind == "atari":
        out[ROM_ATTR] = rom_md5(settings.game)
    return out


def version_warnings(path: str, attrs: Mapping[str, str], settings: EnvSettings) -> list[str]:
    """One line per package whose recorded version differs from the running one (and for a
    different ROM). Attributes a file does not have (older files) are not compared. Control
    characters in the file's text are escaped."""
    running = tool_versions(settings)
    out: list[str] = []
    for key, package in VERSION_ATTRS.items():
        stored = attrs.get(key)
        if stored and stored != "unknown" and running[key] != stored:
            out.append(
                f"{path}: written with {package} {stored}, running {package} {running[key]}; "
                "replays may differ"
            )
    stored_rom = attrs.get(ROM_ATTR)
    if stored_rom and running.get(ROM_ATTR) and running[ROM_ATTR] != stored_rom:
        out.append(
            f"{path}: written with the {settings.game} ROM of MD5 {stored_rom}, the installed "
            f"ROM's MD5 is {running[ROM_ATTR]}; replays may differ"
        )
    return [escape_controls(line) for line in out]  # the stored values are the file's text
