"""Import Atari Grand Challenge trajectories (Kurin et al. 2017, arXiv 1705.10998).

The release unpacks to `trajectories/<game>/<n>.txt` and `screens/<game>/<n>/<frame>.png`, with
the games spaceinvaders, qbert, mspacman, pinball (Video Pinball) and revenge (Montezuma's
Revenge). A trajectory file has a metadata line, then the header `frame,reward,score,terminal,
action` (spaces around fields occur and are ignored), then one row per emulator frame, counted
from 0. `terminal` is written 0/1 or True/False; actions are the 18-action ALE enum. Screens are
named by the frame number (from 0; a folder numbered from 1 is recognized as shifted by one).

One trajectory is one game played at 60 frames/s; it splits further after any row marked
terminal. An episode whose last row is terminal ended in a game over, one that is not ended
when the player stopped (end_reason "player", truncated). A `null` field is handled as in
`common` (rows without an action are dropped, a null reward is 0, a null terminal is 0).

The screens were captured from the Javatari emulator, not ALE: colours outside ALE's palette get
the same luminance formula (`rgb_to_grey`), so frames can differ slightly from what `make_env`
would show for the same game state.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from datasets.env import FRAMES_PER_SECOND, EnvSettings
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
    split_episodes,
    write_atomically,
)

SOURCE = "import:atari-grand-challenge"
HEADER = ["frame", "reward", "score", "terminal", "action"]
# The dataset's game folders and the ALE games they hold.
GAMES = {
    "spaceinvaders": "space_invaders",
    "qbert": "qbert",
    "mspacman": "ms_pacman",
    "pinball": "video_pinball",
    "revenge": "montezuma_revenge",
}
_TERMINAL = {"0": False, "1": True, "false": False, "true": True, NULL: False}


def folder_game(folder: str, settings: EnvSettings) -> str | None:
    """Display name of the other game a dataset folder holds, None if it is this game's."""
    if folder in GAMES:
        game = GAMES[folder]
        return None if game == settings.game else EnvSettings(game=game).display_name
    return other_atari_game(folder, settings)


def folder_for(settings: EnvSettings) -> str:
    """The dataset's folder name for a game."""
    return next((k for k, v in GAMES.items() if v == settings.game), settings.game)


def locate(path: str | os.PathLike, settings: EnvSettings) -> list[tuple[Path, Path]]:
    """(trajectory file, screens folder) pairs named by `path`: the dataset root, a
    `trajectories/<game>` folder or one trajectory file. Refuses another game's files."""
    p = Path(path)
    if not p.exists():
        raise ImportFormatError(f"{p}: no such file or folder")
    if p.is_file():
        files, game_dir = [p], p.parent
    else:
        game_dir = p
        if (p / "trajectories").is_dir():
            game_dir = p / "trajectories" / folder_for(settings)
            if not game_dir.is_dir():
                have = sorted(d.name for d in (p / "trajectories").iterdir() if d.is_dir())
                raise ImportFormatError(
                    f"{p}: no trajectories/{folder_for(settings)}/ folder for "
                    f"{settings.display_name} (found: {', '.join(have) or 'none'})"
                )
        files = sorted(
            (f for f in game_dir.glob("*.txt") if f.stem.isdigit()), key=lambda f: int(f.stem)
        )
        if not files:
            raise ImportFormatError(f"{game_dir}: no trajectory files <n>.txt")
    other = folder_game(game_dir.name, settings)
    if other:
        raise ImportFormatError(
            f"{files[0]}: a trajectory of {other} (folder {game_dir.name}/), not "
            f"{settings.display_name}; check the path or --game"
        )
    screens_root = game_dir.parent.parent / "screens" / game_dir.name
    return [(f, screens_root / f.stem) for f in files]


def read_trajectory(path: Path) -> tuple[LabelRows, np.ndarray, str]:
    """The rows of a trajectory file, its frame numbers, and its metadata line."""
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        lines = f.read().lstrip("\ufeff").splitlines()
    header = lines[1].replace(" ", "").split(",") if len(lines) > 1 else []
    if header != HEADER:
        raise ImportFormatError(
            f"{path}:2: not an Atari Grand Challenge trajectory: expected a metadata line and then "
            f"the header {','.join(HEADER)!r}"
        )
    numbers, flags, actions, line_no = [], [], [], []
    for i, line in enumerate(lines[2:], start=3):
        if not line.strip():
            continue
        where = f"{path}:{i}"
        parts = line.replace(" ", "").split(",")
        if len(parts) != 5:
            raise ImportFormatError(
                f"{where}: {len(parts)} fields, expected 5 ({','.join(HEADER)})"
            )
        frame = parse_number(parts[0], where, "frame")
        if np.isnan(frame) or frame != int(frame):
            raise ImportFormatError(f"{where}: frame {parts[0]!r} is not a frame number")
        expected = int(numbers[-1][0]) + 1 if numbers else 0
        if int(frame) != expected:
            raise ImportFormatError(
                f"{where}: frame {int(frame)}, expected {expected} (frames count up from 0)"
            )
        terminal = _TERMINAL.get(parts[3].lower())
        if terminal is None:
            raise ImportFormatError(f"{where}: terminal {parts[3]!r} is not 0, 1, True or False")
        numbers.append(
            (frame, parse_reward(parts[1], where, "reward"), parse_number(parts[2], where, "score"))
        )
        flags.append(terminal)
        actions.append(parse_action(parts[4], where))
        line_no.append(i)
    nums = np.array(numbers, np.float64).reshape(-1, 3)
    terminal = np.array(flags, bool)
    episodes = np.concatenate([[0], np.cumsum(terminal[:-1])]) if len(terminal) else terminal
    rows = LabelRows(
        path=path,
        frames=[str(int(f)) for f in nums[:, 0]],
        lines=np.array(line_no, np.int64),
        actions=np.array(actions, np.int64),
        rewards=nums[:, 1],
        episodes=np.asarray(episodes, np.int64),
        game_over=terminal,
    )
    return rows, nums[:, 2], lines[0].strip()


def screen_offset(rows: LabelRows, screens: Path) -> int:
    """0 if screens are named by frame number, 1 if numbered from 1; refuses other counts."""
    if not screens.is_dir():
        raise ImportFormatError(f"{rows.path}: no screens folder {screens}")
    names = {int(n[:-4]) for n in os.listdir(screens) if n.endswith(".png") and n[:-4].isdigit()}
    n = len(rows.frames)
    if len(names) != n:
        raise ImportFormatError(
            f"{screens}: {len(names)} screens for the {n} rows of {rows.path}; "
            "expected one screen per row"
        )
    offset = 1 if n and 0 not in names and n in names else 0
    missing = [i for i in range(n) if i + offset not in names]
    if missing:
        raise ImportFormatError(
            f"{screens}: {len(missing)} screens are missing, the first "
            f"{missing[0] + offset}.png ({rows.where(missing[0])})"
        )
    return offset


def read_trajectories(
    path: str | os.PathLike, game: str, on_note: Callable[[str], None] | None = None
) -> tuple[EnvSettings, Iterator[Episode]]:
    """Settings and the episodes (built lazily) of the trajectories `path` names.

    Every trajectory file and its screen folder are parsed and checked before this returns;
    frames are decoded while the episodes are built.
    """
    settings = import_settings(GAMES.get(game.lower(), game))  # the dataset's names work too
    plan = []
    for traj, screens in locate(path, settings):
        rows, scores, metadata = read_trajectory(traj)
        segments, too_short = split_episodes(rows)
        if too_short and on_note is not None:
            on_note(f"{traj}: skipped {too_short} episode(s) with fewer than two frames")
        if segments:
            plan.append(
                (traj, screens, rows, scores, metadata, segments, screen_offset(rows, screens))
            )
    if not plan:
        raise ImportFormatError(f"{path}: no episode with two or more frames that have an action")

    def episodes() -> Iterator[Episode]:
        for traj, screens, rows, scores, metadata, segments, offset in plan:
            for s in segments:

                def load(j: int, s=s, rows=rows, screens=screens, offset=offset) -> np.ndarray:
                    png = screens / f"{int(rows.frames[s.rows[j]]) + offset}.png"
                    return decode_screen(read_screen(png), str(png))

                if on_note is not None:
                    first, last = rows.lines[s.first], rows.lines[s.last]
                    on_note(f"{traj.parent.name}/{traj.name} lines {first}-{last}: building")
                obs, actions, rewards = build_steps(load, s, rows.actions, settings, rows.where)
                span = slice(s.first, s.last + 1)
                score = scores[span][~np.isnan(scores[span])]
                meta = {
                    "dataset": "Atari Grand Challenge",
                    "game_folder": traj.parent.name,
                    "trajectory": int(traj.stem),
                    "trajectory_file": f"trajectories/{traj.parent.name}/{traj.name}",
                    "metadata_line": metadata[:200],
                    "screens_numbered_from": offset,
                    "first_frame": int(rows.frames[s.first]),
                    "last_frame": int(rows.frames[s.last]),
                    "lines": [int(rows.lines[s.first]), int(rows.lines[s.last])],
                    "rows": s.last - s.first + 1,
                    "null_action_rows": s.null_rows,
                    "score_column_last": float(score[-1]) if len(score) else None,
                }
                rows_played = len(s.rows) - 1
                yield make_episode(
                    obs,
                    actions,
                    rewards,
                    s.game_over,
                    SOURCE,
                    frames=rows_played,
                    duration_s=rows_played / FRAMES_PER_SECOND,  # played in real time
                    meta=meta,
                )

    return settings, episodes()


def import_trajectories(
    path: str | os.PathLike,
    game: str,
    out: str | os.PathLike,
    on_note: Callable[[str], None] | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> list[int]:
    """Import trajectories into the demo file `out` (created, or appended to); returns the new
    episodes' indices. `out` is untouched if anything fails."""
    settings, episodes = read_trajectories(path, game, on_note)
    return write_atomically(out, settings, episodes, on_episode)


def run_import(
    path: str,
    game: str,
    out: str,
    on_note: Callable[[str], None] | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> str:
    """`dqfd import atari-grand-challenge`: `out` refused first, naming --out (before a
    trajectory is read), then `import_trajectories`; the line that sums it up."""
    from datasets.preflight import refuse_output

    refuse_output("--out", out)
    return imported_line(out, import_trajectories(path, game, out, on_note, on_episode))
