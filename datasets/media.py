"""Pictures of a demo file: a PNG of score per episode and the action histogram, and an
episode as a GIF or MP4.

Videos use the full-resolution `rgb` screens when the episode has them, else the 84x84
frames scaled up; frames are read from the file a block at a time.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from datasets.env import FRAMES_PER_SECOND
from datasets.reader import DemoFile

VIDEO_SUFFIXES = (".gif", ".mp4")
UPSCALE = 4  # 84x84 frames become 336x336
BLOCK_ROWS = 256
MEDIA_TEMP = "writing"  # videos and plots go to preflight.temp_path(path, MEDIA_TEMP) first
FPS_RANGE = (0.1, 240.0)  # frames per second a video may play at (cli.py's --fps too)


def plot_summary(summary: dict[str, Any], path: str | os.PathLike) -> Path:
    """Draw score per episode and the action histogram of `summarize()`'s output to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from datasets.preflight import temp_path

    path = Path(path)
    tmp = temp_path(path, MEDIA_TEMP)  # renamed to `path` once written
    rows = summary["episodes"]
    actions = summary["actions"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 7), constrained_layout=True)
    try:
        ids = [r["id"] for r in rows]
        scores = [r["score"] if r["score"] is not None else 0.0 for r in rows]
        colors = ["tab:blue" if r["valid"] else "tab:grey" for r in rows]
        ax1.bar(range(len(rows)), scores, color=colors)
        ax1.set_xticks(range(len(rows)), [str(i) for i in ids] if len(rows) <= 40 else None)
        if len(rows) > 40:
            ax1.set_xticks([])
        ax1.set_xlabel("episode")
        ax1.set_ylabel("score (game points)")
        ax1.set_title(f"{summary['game']}: score per episode ({Path(summary['file']).name})")
        ax2.bar([a["name"] for a in actions], [a["count"] for a in actions], color="tab:orange")
        ax2.set_ylabel("steps")
        ax2.set_title("actions")
        ax2.tick_params(axis="x", labelrotation=60)
        fig.savefig(tmp, dpi=100, format=path.suffix.lstrip(".").lower() or "png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def _blocks(dataset: Any) -> Iterator[np.ndarray]:
    from datasets.reader import storage_problem

    problem = storage_problem(dataset)  # before a chunk is inflated
    if problem is not None:
        raise ValueError(f"{dataset.file.filename}: {dataset.name.lstrip('/')}: {problem}")
    for start in range(0, dataset.shape[0], BLOCK_ROWS):
        yield dataset[start : start + BLOCK_ROWS]


def episode_frames(demos: DemoFile, i: int, grey: bool = False) -> Iterator[np.ndarray]:
    """Frames of the i-th episode, one per observation row: RGB (H, W, 3) uint8, or, with
    `grey=True` and no rgb screens, the upscaled grey frames as (H, W)."""
    g = demos.group(i)
    info = demos.episodes[i]
    if "rgb" in g:
        for block in _blocks(g["rgb"]):
            yield from block
        return
    obs = g["observations"]
    if obs.ndim != 3 or obs.dtype != np.uint8:
        raise ValueError(
            f"{demos.path}: {info.name} has vector observations and no rgb screens: "
            "nothing to show (record with rgb screens to make a video)"
        )
    for block in _blocks(obs):
        big = block.repeat(UPSCALE, axis=1).repeat(UPSCALE, axis=2)
        yield from (big if grey else np.repeat(big[..., None], 3, axis=3))


def check_video_path(path: str | os.PathLike) -> Path:
    """Refuse, before any work, a video path with a wrong suffix or in a place that cannot be
    written (the file is created and removed again to find out)."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{path}: video must end in {' or '.join(VIDEO_SUFFIXES)}")
    if not path.parent.is_dir():
        raise ValueError(f"{path.parent}: no such folder for the video")
    from datasets.preflight import output_problem

    problem = output_problem(path, "video")  # a FIFO would block the open below
    if problem is not None and "not writable" not in problem:  # that one: the open says why
        raise ValueError(f"{path}: {problem}")
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as e:
        raise ValueError(f"{path}: cannot write the video here ({e.strerror or e})") from None
    if not existed:
        path.unlink(missing_ok=True)
    return path


def check_fps(fps: float) -> float:
    """A frame rate a GIF or MP4 can hold."""
    if not (isinstance(fps, (int, float)) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise ValueError(f"fps {fps} is not a frame rate from {FPS_RANGE[0]:g} to {FPS_RANGE[1]:g}")
    return float(fps)


def write_frames(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float) -> int:
    """Write frames, grey (H, W) or RGB (H, W, 3) uint8, as a GIF (Pillow) or an MP4 (needs
    imageio-ffmpeg), by the path's suffix; returns how many. A failed write leaves no file and
    raises ValueError naming the path."""
    from datasets.preflight import remove_stale, temp_path, temp_prefix

    path = check_video_path(path)
    fps = check_fps(fps)
    mp4 = path.suffix.lower() == ".mp4"
    if mp4:
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as e:
            raise ValueError("MP4 needs the imageio-ffmpeg package; write a .gif instead") from e
    remove_stale(path.parent, temp_prefix(path, MEDIA_TEMP))  # left by a killed write
    tmp = temp_path(path, MEDIA_TEMP)  # renamed to `path` once whole: never a half video there
    try:
        count = (_write_mp4 if mp4 else _write_gif)(tmp, iter(frames), fps)
        os.replace(tmp, path)
        return count
    except (OSError, RuntimeError) as e:
        raise ValueError(f"{path}: cannot write the video ({str(e).splitlines()[0]})") from None
    finally:
        tmp.unlink(missing_ok=True)


def _write_mp4(path: Path, frames: Iterator[np.ndarray], fps: float) -> int:
    import imageio.v2 as imageio

    writer = imageio.get_writer(path, fps=fps, macro_block_size=2, codec="libx264")
    count = 0
    try:
        for frame in frames:
            writer.append_data(frame if frame.ndim == 3 else np.repeat(frame[..., None], 3, 2))
            count += 1
    finally:
        writer.close()
    return count


def _write_gif(path: Path, frames: Iterator[np.ndarray], fps: float) -> int:
    """Pillow takes the frames one by one and keeps only what changed between them."""
    from PIL import Image

    count = 0

    def images() -> Iterator[Image.Image]:
        nonlocal count
        for frame in frames:
            count += 1
            yield Image.fromarray(frame)

    stream = images()
    next(stream).save(path, save_all=True, append_images=stream, duration=1000.0 / fps, loop=0)
    return count


def write_video(
    demos: DemoFile, i: int, path: str | os.PathLike, fps: float | None = None
) -> tuple[Path, int]:
    """Write the i-th episode (position in `demos.episodes`) as GIF or MP4 (by suffix).

    `fps` defaults to real time (60 / frame_skip agent steps per second for Atari). Returns
    the path and the number of frames written.
    """
    path = check_video_path(path)
    settings = demos.episodes[i].settings
    if fps is None:
        fps = FRAMES_PER_SECOND / settings.frame_skip if settings.kind == "atari" else 30.0
    grey = path.suffix.lower() == ".gif"  # GIF keeps grey frames grey; MP4 needs RGB
    return path, write_frames(path, episode_frames(demos, i, grey=grey), fps)
