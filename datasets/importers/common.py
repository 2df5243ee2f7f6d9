"""What the Atari importers share: per-frame rows to agent steps, PNG screens, atomic output.

Frame convention (both human datasets): row i holds the screen S_i the player saw, the action
a_i taken on it and the reward r_i that action earned. Agent step k repeats a_{4k} over the four
emulator frames S_{4k+1}..S_{4k+4}, as the environment factory does with frame_skip 4: its
reward is r_{4k} + ... + r_{4k+3} and its observation pool_and_resize(S_{4k+3}, S_{4k+4}), the
max of the last two frames of the step. Observation 0 is S_0 alone (the factory pools the reset
screen with a black frame). The last row of an episode only supplies the final screen; when the
rows do not divide into fours, the last step repeats its action 1-3 times, as the environment
does when a game ends mid-step. The last row's reward is added to the last step so that an
episode's score equals the file's.

Rows whose action is null are dropped; their reward moves onto the nearest earlier kept row of
the same episode (or the first kept row when none comes before). A null reward counts as 0.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from datasets.env import ATARI_ACTIONS, FRAMES_PER_SECOND, EnvSettings, resolve_game, settings_for
from datasets.format import Episode
from datasets.frames import pool_and_resize, rgb_to_grey
from datasets.locks import WriterLock
from datasets.writer import DemoWriter

UNKNOWN_SEED = -1  # stored as the seed of every imported episode: it was never played by us
ATARI_SCREEN = (210, 160)  # rows, columns of an Atari 2600 screen as ALE renders it
NULL = "null"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# The largest screen PNG read: a 160x210 RGBA screen stored without compression is 135 kB; a
# larger file is refused before it is read (a tar member or file of gigabytes).
MAX_SCREEN_BYTES = 2**20
FLOAT32_MAX = float(np.finfo(np.float32).max)  # rewards are stored as float32


IMPORT_TEMP = "importing"  # an import is built in temp_path(out, IMPORT_TEMP), then renamed


class ImportFormatError(ValueError):
    """Input that cannot be imported; the message names the file and, where it can, the row."""


def import_settings(game: str) -> EnvSettings:
    """Settings stored with imported Atari episodes.

    The paper's preprocessing (84x84 grey, max-pooled, frame_skip 4, full action set, no sticky
    actions) with noop_max=0: the human started playing at once, no no-op starts were drawn.
    """
    settings = settings_for(game, noop_max=0)
    if settings.kind != "atari":
        raise ImportFormatError(f"{game!r} is not an Atari game; these datasets hold Atari play")
    return settings


def other_atari_game(name: str, settings: EnvSettings) -> str | None:
    """The display name of the ALE game `name` names, if that is a game other than `settings`'."""
    try:
        kind, canonical = resolve_game(name)
    except ValueError:
        return None
    if kind != "atari" or canonical == settings.game:
        return None
    return EnvSettings(game=canonical).display_name


# --- parsing fields --------------------------------------------------------------------------
def parse_number(text: str, where: str, name: str) -> float:
    """A numeric field, NaN for `null`."""
    t = text.strip()
    if t == NULL:
        return float("nan")
    try:
        value = float(t)
    except ValueError:
        raise ImportFormatError(f"{where}: {name} {t!r} is not a number or null") from None
    if not np.isfinite(value):
        raise ImportFormatError(f"{where}: {name} {t!r} is not finite")
    return value


def parse_reward(text: str, where: str, name: str) -> float:
    """A reward field (NaN for `null`): a number a float32 can hold, as the format stores it."""
    value = parse_number(text, where, name)
    if abs(value) > FLOAT32_MAX:
        raise ImportFormatError(
            f"{where}: {name} {text.strip()!r} is beyond a float32 (largest {FLOAT32_MAX:.3g})"
        )
    return value


def parse_action(text: str, where: str) -> int:
    """An 18-action ALE enum value, -1 for `null`."""
    t = text.strip()
    if t == NULL:
        return -1
    try:
        action = int(t)
    except ValueError:
        raise ImportFormatError(f"{where}: action {t!r} is not an integer or null") from None
    if not 0 <= action < len(ATARI_ACTIONS):
        raise ImportFormatError(f"{where}: action {action} is not one of the 18 ALE actions (0-17)")
    return action


# --- rows and episodes -----------------------------------------------------------------------
@dataclass
class LabelRows:
    """The per-frame rows of one label file, in file order."""

    path: Path
    frames: list[str]  # the key of each row's screen (a file name without .png)
    lines: np.ndarray  # 1-based line number of each row in the file
    actions: np.ndarray  # int64; -1 where null
    rewards: np.ndarray  # float64; NaN where null
    episodes: np.ndarray  # int64 episode marker; a change of value starts a new episode
    game_over: np.ndarray  # bool; True on the last row of an episode that ended in a game over

    def where(self, row: int) -> str:
        return f"{self.path}:{int(self.lines[row])}"


@dataclass
class Segment:
    """The rows of one episode that carry an action, with the rewards of dropped rows moved on."""

    first: int  # first and last row of the episode (null rows included), indices into LabelRows
    last: int
    rows: np.ndarray  # indices of the kept rows
    rewards: np.ndarray  # float64, one per kept row
    game_over: bool
    null_rows: int


def split_episodes(rows: LabelRows) -> tuple[list[Segment], int]:
    """Episodes of a label file as segments, and how many episodes had fewer than two kept rows."""
    n = len(rows.frames)
    if n == 0:
        return [], 0
    change = np.flatnonzero(np.diff(rows.episodes) != 0) + 1
    bounds = np.concatenate([[0], change, [n]])
    segments, too_short = [], 0
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        kept = rows.actions[a:b] >= 0
        idx = np.flatnonzero(kept)
        if len(idx) < 2:
            too_short += 1
            continue
        owner = np.maximum(np.cumsum(kept) - 1, 0)  # the last kept row at or before each row
        rewards = np.bincount(owner, weights=np.nan_to_num(rows.rewards[a:b]), minlength=len(idx))
        segments.append(
            Segment(
                first=int(a),
                last=int(b - 1),
                rows=idx + a,
                rewards=rewards,
                game_over=bool(rows.game_over[b - 1]),
                null_rows=int((~kept).sum()),
            )
        )
    return segments, too_short


def build_steps(
    load: Callable[[int], np.ndarray],
    segment: Segment,
    actions: np.ndarray,
    settings: EnvSettings,
    where: Callable[[int], str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations (T+1), actions (T) and rewards (T) of a segment; `load(j)` gives the grey
    screen of its j-th kept row, `where(row)` names a row in errors. Only the screens the
    observations need are loaded."""
    n, skip = len(segment.rows), settings.frame_skip
    starts = np.arange(0, n - 1, skip)
    ends = np.minimum(starts + skip, n - 1)  # step k plays rows starts[k]..ends[k]-1
    rewards = np.add.reduceat(segment.rewards[: n - 1], starts)
    rewards[-1] += segment.rewards[n - 1]
    big = np.flatnonzero(np.abs(rewards) > FLOAT32_MAX)
    if big.size:
        k = int(big[0])
        raise ImportFormatError(
            f"{where(int(segment.rows[starts[k]]))}: the rewards of one step (from this row) add "
            f"up to {rewards[k]:.3g}, beyond a float32"
        )
    size, pool = settings.frame_size, settings.max_pool
    first = load(0)
    obs = np.empty((len(starts) + 1, size, size), np.uint8)
    obs[0] = pool_and_resize(np.zeros_like(first), first, size, pool)
    for k, e in enumerate(ends):
        obs[k + 1] = pool_and_resize(load(int(e) - 1), load(int(e)), size, pool)
    return obs, actions[segment.rows[starts]].astype(np.int32), rewards


def make_episode(
    obs: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    game_over: bool,
    source: str,
    frames: int,
    duration_s: float,
    meta: dict[str, Any],
    start_time: str = "",
) -> Episode:
    """An imported episode of `frames` emulator frames: lives unknown (0), seed UNKNOWN_SEED; one
    that did not end in a game over ends as the player's (truncated). `speed` is emulated time
    over the time the player took (1.0 when that is unknown)."""
    n = len(actions)
    terminations = np.zeros(n, bool)
    truncations = np.zeros(n, bool)
    (terminations if game_over else truncations)[-1] = True
    emulated_s = frames / FRAMES_PER_SECOND
    return Episode(
        observations=obs,
        actions=actions,
        rewards=rewards.astype(np.float32),
        terminations=terminations,
        truncations=truncations,
        lives=np.zeros(n, np.int32),
        seed=UNKNOWN_SEED,
        source=source,
        end_reason="game_over" if game_over else "player",
        start_time=start_time,
        duration_s=float(duration_s),
        speed=float(emulated_s / duration_s) if duration_s > 0 else 1.0,
        meta=meta,
    )


# --- screens ---------------------------------------------------------------------------------
def screen_size_problem(size: int) -> str | None:
    """Why a screen file of `size` bytes is not read (None: it is)."""
    if size > MAX_SCREEN_BYTES:
        return (f"{size:,} bytes, more than an Atari screen's PNG can take ({MAX_SCREEN_BYTES:,}); "
                "not read")  # fmt: skip
    return None


def read_screen(path: Path) -> bytes:
    """The bytes of a screen PNG file, refused unread when it is too large to be one."""
    problem = screen_size_problem(path.stat().st_size)
    if problem is not None:
        raise ImportFormatError(f"{path}: {problem}")
    return path.read_bytes()


def decode_screen(data: bytes, where: str) -> np.ndarray:
    """A PNG (bytes) of an Atari screen -> the grey screen ALE would give, (210, 160) uint8.
    The PNG's header is checked first: an image of other dimensions (one that would inflate to
    gigabytes, too) is refused before it is decoded."""
    if len(data) < 24 or data[:8] != PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise ImportFormatError(f"{where}: not a readable PNG image")
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if (h, w) != ATARI_SCREEN:
        raise ImportFormatError(
            f"{where}: screen is {w}x{h}, expected an Atari screen of "
            f"{ATARI_SCREEN[1]}x{ATARI_SCREEN[0]}"
        )
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImportFormatError(f"{where}: not a readable PNG image")
    if img.dtype != np.uint8:
        raise ImportFormatError(f"{where}: {img.dtype} pixels, expected 8-bit colour")
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ImportFormatError(f"{where}: not an RGB image (shape {img.shape})")
    if img.shape[:2] != ATARI_SCREEN:
        h, w = img.shape[:2]
        raise ImportFormatError(
            f"{where}: screen is {w}x{h}, expected an Atari screen of "
            f"{ATARI_SCREEN[1]}x{ATARI_SCREEN[0]}"
        )
    return rgb_to_grey(img[..., 2::-1])  # OpenCV decodes to BGR(A)


# --- output ----------------------------------------------------------------------------------
def imported_line(out: str, indices: list[int]) -> str:
    """The line a `dqfd import` command ends with: how many episodes went into `out`, their ids."""
    return f"{out}: imported {len(indices)} episodes (ids {indices[0]}-{indices[-1]})"


def write_atomically(
    out: str | os.PathLike,
    settings: EnvSettings,
    episodes: Iterable[Episode],
    on_episode: Callable[[int, Episode], None] | None = None,
) -> list[int]:
    """Write `episodes` to `out` (creating it, or appending to it) so that `out` changes only once
    every episode is written: the work happens in a temporary copy beside it, renamed at the end.
    Returns the indices the new episodes got."""
    from datasets.preflight import output_problem, remove_stale, temp_path, temp_prefix

    out = Path(out)
    problem = output_problem(out)  # a link, a FIFO, a read-only file: before anything is made
    if problem is not None:
        raise ImportFormatError(f"{out}: {problem}")
    tmp = temp_path(out, IMPORT_TEMP)
    # The output's lock first, whether or not it exists yet (FileBusyError while another
    # process writes to it), held until the new version is in place; then, for an existing
    # file, refuse other settings or a damaged file before any work.
    out.parent.mkdir(parents=True, exist_ok=True)
    lock = WriterLock(out)
    guard = None
    try:
        remove_stale(out.parent, temp_prefix(out, IMPORT_TEMP))  # what killed imports left
        guard = DemoWriter(out, settings) if out.exists() else None
        if out.exists():
            shutil.copyfile(out, tmp)
        with DemoWriter(tmp, settings) as writer:
            indices = []
            for ep in episodes:
                indices.append(writer.write(ep))
                if on_episode is not None:
                    on_episode(indices[-1], ep)
        if not indices:
            raise ImportFormatError("nothing to import: no episode has two or more frames")
        _check_valid(tmp, out, indices)
        os.replace(tmp, out)
        return indices
    finally:
        tmp.unlink(missing_ok=True)
        if guard is not None:
            guard.close()
        lock.close()


def _check_valid(tmp: Path, out: Path, indices: list[int]) -> None:
    """Refuse to publish new episodes that `datasets.validate` finds fault with."""
    from datasets.format import episode_name
    from datasets.validate import validate

    new = {episode_name(i) for i in indices}
    bad = [p for p in validate(tmp).errors if p.episode in new]
    if bad:
        p = bad[0]
        raise ImportFormatError(
            f"{out}: the imported {p.episode} would not be valid ({p.field}: {p.message})"
        )
