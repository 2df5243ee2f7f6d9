"""Import an Atari-HEAD trial (Zhang et al. 2019; Zenodo record 3451402).

A trial is a label file `<trial>.txt` plus its frames: `<trial>.tar.bz2` as distributed (members
`<trial>/<frame_id>.png`) or that archive unpacked into a folder `<trial>/`. Trial names read
`<trial_id>_<subject>_<n>_<date>`, e.g. `100_RZ_3592991_Aug-24-11-44-38`. The label file is
comma-separated with the header `frame_id,episode_id,score,duration(ms),unclipped_reward,action,
gaze_positions`; the gaze positions trail each row as `x0,y0,x1,y1,...` or `null`, and any
other field may be `null`. Actions are the 18-action ALE enum. Frames are full-colour 160x210
PNGs of each emulator frame. A game's zip also holds `meta_data.csv` (GameName, trial_id, ...),
used here, when it lies beside the trial or one folder up, to check the trial's game.

Episodes split where `episode_id` changes (a null `episode_id` continues the episode before it);
every episode but a trial's last ended in a game over, the last one ends when the trial's
recording stopped (end_reason "player", truncated). Gaze is not imported.
"""

from __future__ import annotations

import csv
import itertools
import os
import tarfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from datasets.env import EnvSettings
from datasets.format import Episode
from datasets.importers.common import (
    NULL,
    ImportFormatError,
    LabelRows,
    build_steps,
    decode_screen,
    import_settings,
    imported_line,
    make_episode,
    other_atari_game,
    parse_action,
    parse_number,
    parse_reward,
    read_screen,
    screen_size_problem,
    split_episodes,
    write_atomically,
)

SOURCE = "import:atari-head"
HEADER = ("frame_id", "episode_id", "score", "duration(ms)", "unclipped_reward", "action")
HEADER_LINE = ",".join(HEADER) + ",gaze_positions"
TAR_SUFFIX = ".tar.bz2"


def locate_trial(
    path: str | os.PathLike, frames: str | os.PathLike | None = None
) -> tuple[Path, Path]:
    """(label file, frames) of a trial named by its label file, its archive or its frame folder."""
    p = Path(path)
    if p.name.endswith(TAR_SUFFIX):
        label, found = p.with_name(p.name[: -len(TAR_SUFFIX)] + ".txt"), p
    elif p.is_dir():
        label, found = p.with_name(p.name + ".txt"), p
    else:
        label = p
        stem = p.with_suffix("")
        found = next((c for c in (stem, Path(f"{stem}{TAR_SUFFIX}")) if c.exists()), None)
    if frames is not None:
        found = Path(frames)
    if not label.is_file():
        raise ImportFormatError(f"{label}: no such label file (the trial's .txt)")
    if found is None:
        stem = label.with_suffix("")
        raise ImportFormatError(
            f"{label}: no frames found; expected a folder {stem.name}/ or {stem.name}{TAR_SUFFIX} "
            "beside it (or pass --frames)"
        )
    if not found.exists():
        raise ImportFormatError(f"{found}: no such frames folder or archive")
    return label, found


def parse_trial_name(stem: str) -> dict[str, object]:
    """trial_id, subject and date of an Atari-HEAD trial name, as far as it follows the pattern."""
    parts = stem.split("_")
    out: dict[str, object] = {"trial": stem}
    if parts[0].isdigit():
        out["trial_id"] = int(parts[0])
        if len(parts) > 1:
            out["subject"] = parts[1]
        if len(parts) > 3:
            out["recorded"] = "_".join(parts[3:])  # e.g. Aug-24-11-44-38 (no year in the name)
    return out


def read_labels(path: Path) -> tuple[LabelRows, np.ndarray, np.ndarray]:
    """The rows of a label file, with per-row durations (ms) and scores (NaN where null)."""
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        lines = f.read().lstrip("\ufeff").splitlines()
    if not lines or tuple(h.strip() for h in lines[0].split(",")[:6]) != HEADER:
        first = lines[0][:80] if lines else ""
        raise ImportFormatError(
            f"{path}:1: not an Atari-HEAD label file: the header is {first!r}, expected "
            f"{HEADER_LINE!r}"
        )
    frames, numbers, episodes, actions, line_no = [], [], [], [], []
    seen: dict[str, int] = {}
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        where = f"{path}:{i}"
        parts = line.split(",")
        if len(parts) < 7:
            raise ImportFormatError(
                f"{where}: {len(parts)} fields, expected at least 7 ({HEADER_LINE})"
            )
        frame = parts[0].strip()
        if not frame or frame == NULL:
            raise ImportFormatError(f"{where}: the frame_id is missing")
        if frame in seen:
            raise ImportFormatError(
                f"{where}: frame_id {frame} already appears on line {seen[frame]}"
            )
        seen[frame] = i
        episode = parse_number(parts[1], where, "episode_id")
        numbers.append(
            (
                parse_reward(parts[4], where, "unclipped_reward"),
                parse_number(parts[3], where, "duration(ms)"),
                parse_number(parts[2], where, "score"),
            )
        )
        frames.append(frame)
        episodes.append(episode)
        actions.append(parse_action(parts[5], where))
        line_no.append(i)
    nums = np.array(numbers, np.float64).reshape(-1, 3)
    ep = np.array(episodes, np.float64)
    known = np.flatnonzero(~np.isnan(ep))
    if len(known):  # a null episode_id continues the episode before it (or starts the first one)
        fill = np.maximum.accumulate(np.where(np.isnan(ep), -1, np.arange(len(ep))))
        fill[fill < 0] = known[0]
        ep = ep[fill]
    else:
        ep = np.zeros(len(ep))
    game_over = np.zeros(len(ep), bool)
    game_over[np.flatnonzero(np.diff(ep) != 0)] = True  # an episode followed by another ended
    rows = LabelRows(
        path=path,
        frames=frames,
        lines=np.array(line_no, np.int64),
        actions=np.array(actions, np.int64),
        rewards=nums[:, 0],
        episodes=ep.astype(np.int64),
        game_over=game_over,
    )
    return rows, nums[:, 1], nums[:, 2]


def _key(name: str | None) -> str:
    return "".join(c for c in (name or "").lower() if c.isalnum())


def check_game(label: Path, trial_id: object, settings: EnvSettings) -> dict[str, str]:
    """Refuse a trial that meta_data.csv or its folder name says is of another game; returns
    the trial's meta_data.csv row when there is one."""
    for folder in (label.parent, label.parent.parent):
        meta = folder / "meta_data.csv"
        if isinstance(trial_id, int) and meta.is_file():
            with open(meta, encoding="utf-8", errors="replace", newline="") as f:
                for n, row in enumerate(csv.DictReader(f), start=2):
                    row = {(k or "").strip(): (v or "").strip() for k, v in row.items() if k}
                    keyed = {_key(k): v for k, v in row.items()}
                    if keyed.get("trialid") == str(trial_id) and keyed.get("gamename"):
                        game = keyed["gamename"].removesuffix("_highscore")
                        other = other_atari_game(game, settings)
                        if other:
                            raise ImportFormatError(
                                f"{label}: {meta}:{n} lists trial {trial_id} as {other}, not "
                                f"{settings.display_name}"
                            )
                        return row
    folder = label.parent.parent if label.parent.name == "highscore" else label.parent
    other = other_atari_game(folder.name, settings)
    if other:
        raise ImportFormatError(
            f"{label}: this trial is in the {folder.name}/ folder ({other}), not "
            f"{settings.display_name}; check the path or --game"
        )
    return {}


class _Frames:
    """Screen PNGs by frame_id, from a folder or a tar archive (only the frames asked for)."""

    def __init__(self, source: Path, wanted: set[str]):
        self.source = source
        self.data: dict[str, bytes] = {}
        self.files: dict[str, Path] = {}
        if source.is_dir():
            for entry in os.scandir(source):
                stem, ext = os.path.splitext(entry.name)
                if ext.lower() == ".png" and stem in wanted:
                    self.files[stem] = Path(entry.path)
        else:
            try:
                with tarfile.open(source, "r:*") as tar:
                    for member in tar:
                        stem, ext = os.path.splitext(os.path.basename(member.name))
                        if member.isfile() and ext.lower() == ".png" and stem in wanted:
                            problem = screen_size_problem(member.size)
                            if problem is not None:  # before it is decompressed
                                where = f"{source}: {member.name}"
                                raise ImportFormatError(f"{where}: {problem}")
                            f = tar.extractfile(member)
                            if f is not None:
                                self.data[stem] = f.read()
            except (tarfile.TarError, EOFError, OSError) as e:
                raise ImportFormatError(f"{source}: cannot read the frames archive: {e}") from None

    def __contains__(self, frame: str) -> bool:
        return frame in self.data or frame in self.files

    def grey(self, frame: str) -> np.ndarray:
        if frame in self.data:
            return decode_screen(self.data[frame], f"{self.source}: {frame}.png")
        path = self.files[frame]
        return decode_screen(read_screen(path), str(path))


def read_trial(
    path: str | os.PathLike,
    game: str,
    frames: str | os.PathLike | None = None,
    on_note: Callable[[str], None] | None = None,
) -> tuple[EnvSettings, Iterator[Episode]]:
    """Settings and the episodes (built lazily) of one Atari-HEAD trial.

    The label file and the game are checked before this returns; the frames are read, and
    checked to all be there, when the first episode is asked for.
    """
    settings = import_settings(game)
    label, frame_source = locate_trial(path, frames)
    trial = parse_trial_name(label.stem)
    listed = check_game(label, trial.get("trial_id"), settings)
    rows, durations, scores = read_labels(label)
    segments, too_short = split_episodes(rows)
    if not segments:
        raise ImportFormatError(f"{label}: no episode with two or more frames that have an action")
    if too_short and on_note is not None:
        on_note(f"{label}: skipped {too_short} episode(s) with fewer than two frames")

    def episodes() -> Iterator[Episode]:
        wanted = {rows.frames[r] for s in segments for r in s.rows}
        if on_note is not None:
            on_note(f"reading {len(wanted)} frames from {frame_source}")
        store = _Frames(frame_source, wanted)
        missing = [r for s in segments for r in s.rows if rows.frames[r] not in store]
        if missing:
            raise ImportFormatError(
                f"{frame_source}: {len(missing)} of {len(wanted)} frames are missing, the first "
                f"{rows.frames[missing[0]]}.png ({rows.where(missing[0])})"
            )
        for s in segments:
            if on_note is not None:
                on_note(f"{label.name} lines {rows.lines[s.first]}-{rows.lines[s.last]}: building")
            obs, actions, rewards = build_steps(
                lambda j, s=s: store.grey(rows.frames[s.rows[j]]), s, rows.actions, settings,
                rows.where,
            )
            span = slice(s.first, s.last + 1)
            score = scores[span][~np.isnan(scores[span])]
            meta = {
                "dataset": "Atari-HEAD",
                **trial,
                "label_file": label.name,
                "episode_id": int(rows.episodes[s.first]),
                "first_frame_id": rows.frames[s.first],
                "last_frame_id": rows.frames[s.last],
                "lines": [int(rows.lines[s.first]), int(rows.lines[s.last])],
                "rows": s.last - s.first + 1,
                "null_action_rows": s.null_rows,
                "score_column_last": float(score[-1]) if len(score) else None,
            }
            if listed:
                meta["meta_data_csv"] = listed
            yield make_episode(
                obs,
                actions,
                rewards,
                s.game_over,
                SOURCE,
                frames=len(s.rows) - 1,
                duration_s=float(np.nansum(durations[span])) / 1000.0,
                meta=meta,
            )

    return settings, episodes()


def import_trials(
    paths: Sequence[str | os.PathLike],
    game: str,
    out: str | os.PathLike,
    frames: str | os.PathLike | None = None,
    on_note: Callable[[str], None] | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> list[int]:
    """Import trials into the demo file `out` (created, or appended to); returns the new
    episodes' indices. Every label file is checked first; `out` changes only if all of them
    import. `frames` (a folder or archive) goes with a single trial."""
    if frames is not None and len(paths) != 1:
        raise ImportFormatError("--frames names the frames of one trial; give one PATH with it")
    if not paths:
        raise ImportFormatError("no trial given")
    trials = [read_trial(p, game, frames, on_note) for p in paths]
    settings = trials[0][0]
    return write_atomically(out, settings, itertools.chain(*(t[1] for t in trials)), on_episode)


def run_import(
    paths: Sequence[str],
    game: str,
    out: str,
    frames: str | None = None,
    on_note: Callable[[str], None] | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> str:
    """`dqfd import atari-head`: `out` refused first, naming --out (before a trial is read),
    then `import_trials`; the line that sums it up."""
    from datasets.preflight import refuse_output

    refuse_output("--out", out)
    return imported_line(out, import_trials(paths, game, out, frames, on_note, on_episode))


def import_trial(
    path: str | os.PathLike,
    game: str,
    out: str | os.PathLike,
    frames: str | os.PathLike | None = None,
    on_note: Callable[[str], None] | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> list[int]:
    """Import one trial into `out`; see `import_trials`."""
    return import_trials([path], game, out, frames, on_note, on_episode)
