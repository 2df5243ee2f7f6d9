"""Work with episodes across demo files: iterate, filter by score/source/length, merge.

Filters look at episode attributes only; frames are read when an episode is loaded.
`merge_new` is a merge into a new file that appears only complete and valid; `merge_files` is
`dqfd merge`'s work (its inputs and --out refused first, then `merge_new`).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from datasets.format import Episode
from datasets.locks import WriterLock
from datasets.preflight import (
    output_problem,
    refuse_output,
    remove_stale,
    temp_path,
    temp_prefix,
)
from datasets.reader import DemoFile, EpisodeInfo
from datasets.text import escape_controls
from datasets.validate import validate
from datasets.writer import DemoWriter, SettingsMismatchError

PathLike = str | os.PathLike
MERGE_TEMP = "merging"  # `merge_new` builds its output in temp_path(output, MERGE_TEMP)


@dataclass(frozen=True)
class EpisodeFilter:
    """Which episodes to keep. Bounds are inclusive; None means no bound.

    `source` is a shell-style pattern (`policy:*`, `human-keyboard`, `import:*`).
    """

    min_score: float | None = None
    max_score: float | None = None
    source: str | None = None
    min_length: int | None = None
    max_length: int | None = None
    end_reason: str | None = None

    def __call__(self, info: EpisodeInfo) -> bool:
        return (
            (self.min_score is None or info.score >= self.min_score)
            and (self.max_score is None or info.score <= self.max_score)
            and (self.source is None or fnmatch.fnmatchcase(info.source, self.source))
            and (self.min_length is None or info.length >= self.min_length)
            and (self.max_length is None or info.length <= self.max_length)
            and (self.end_reason is None or info.end_reason == self.end_reason)
        )


def select(demos: DemoFile, keep: Callable[[EpisodeInfo], bool] | None = None) -> list[int]:
    """Positions (in `demos.episodes`) of the episodes `keep` accepts (all by default)."""
    return [i for i, info in enumerate(demos.episodes) if keep is None or keep(info)]


def iter_episodes(
    paths: PathLike | Sequence[PathLike],
    keep: Callable[[EpisodeInfo], bool] | None = None,
    rgb: bool = False,
) -> Iterator[tuple[Path, EpisodeInfo, Episode]]:
    """Yield (file, info, episode) for every kept episode of the files, one in memory at a time."""
    for path in [paths] if isinstance(paths, (str, os.PathLike)) else paths:
        with DemoFile(path) as demos:
            for i in select(demos, keep):
                yield demos.path, demos.episodes[i], demos.load(i, rgb=rgb)


@dataclass(frozen=True)
class MergeResult:
    """What `merge` wrote: the output file and how many episodes came from each input."""

    output: Path
    written: dict[str, int]
    skipped: dict[str, int]  # episodes the filter left out, per input

    @property
    def episodes(self) -> int:
        return sum(self.written.values())


def merge(
    inputs: Sequence[PathLike],
    output: PathLike,
    keep: Callable[[EpisodeInfo], bool] | None = None,
    rgb: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> MergeResult:
    """Copy the kept episodes of `inputs` into `output` (created, or appended to).

    Every input is validated, frames and digests included, and every input's settings must
    equal the first's (and the output's, when it exists) before anything is written;
    otherwise ValueError (or SettingsMismatchError) names the file and the fields, and no
    file changes. Episodes keep their seed, source, times and meta; `rgb=False` drops the
    full-resolution screens.
    `progress(done, total)` is called after each episode written.
    """
    if not inputs:
        raise ValueError("merge needs at least one input file")
    out = Path(output)
    in_paths = [Path(p) for p in inputs]
    for p in in_paths:
        if out.exists() and p.exists() and os.path.samefile(p, out):
            raise ValueError(f"{out}: the output cannot also be an input")
    settings = None
    plan: list[tuple[Path, list[int], int]] = []
    for p in in_paths:
        report = validate(p, frames=True)  # every chunk and digest: nothing damaged is copied
        if not report.ok:
            raise ValueError(f"{report.errors[0]} ({len(report.errors)} problems; not merging)")
        with DemoFile(p) as demos:
            if settings is None:
                settings = demos.settings
            diff = settings.differences(demos.settings)
            if diff:
                raise SettingsMismatchError(
                    f"{p}: settings differ from {in_paths[0]}'s ({'; '.join(diff)})"
                )
            chosen = select(demos, keep)
            plan.append((p, chosen, len(demos) - len(chosen)))
    assert settings is not None
    total = sum(len(chosen) for _, chosen, _ in plan)
    written: dict[str, int] = {}
    done = 0
    with DemoWriter(out, settings) as writer:  # refuses an existing output with other settings
        for p, chosen, _ in plan:
            with DemoFile(p) as demos:
                for i in chosen:
                    writer.write(demos.load(i, rgb=rgb))
                    done += 1
                    if progress is not None:
                        progress(done, total)
            written[str(p)] = len(chosen)
    return MergeResult(out, written, {str(p): s for p, _, s in plan})


def merge_new(
    inputs: Sequence[PathLike],
    output: PathLike,
    keep: Callable[[EpisodeInfo], bool] | None = None,
    rgb: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> MergeResult:
    """`merge` into `output`, a file that must not exist yet (FileExistsError), so that it
    appears only once every episode is copied and the whole file validates, frames and
    digests included: the episodes go to a temporary file beside it, renamed at the end.
    `output` is refused first as any output is (`datasets.preflight.output_problem`), and
    its lock is held throughout, so no other writer can create it meanwhile."""
    out = Path(output)
    problem = output_problem(out)  # a link, a folder, a FIFO, a read-only file...
    if problem is not None:
        raise ValueError(f"{out}: {problem}")
    if out.exists():
        raise FileExistsError(f"{out}: already exists; merge writes a new file")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(out, MERGE_TEMP)
    lock = WriterLock(out)  # FileBusyError while another process writes it
    try:
        if out.exists():  # created between the look above and the lock
            raise FileExistsError(f"{out}: already exists; merge writes a new file")
        remove_stale(out.parent, temp_prefix(out, MERGE_TEMP))  # what killed merges left
        result = merge(inputs, tmp, keep, rgb, progress)
        report = validate(tmp, frames=True)
        if not report.ok:
            raise ValueError(f"{out}: the merged file would not be valid ({report.errors[0]})")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
        lock.close()
    return dataclasses.replace(result, output=out)


def merge_files(
    inputs: Sequence[str], out: str, progress: Callable[[int, int], None] | None = None
) -> str:
    """`dqfd merge`: every episode of `inputs` into the new file `out` (`merge_new`), after
    refusing a missing input and an `out` that exists or could not be written (ValueError,
    FileExistsError, naming --out); the line that sums it up."""
    for path in inputs:
        if not Path(path).is_file():
            raise ValueError(f"{escape_controls(path)}: no such demo file")
    refuse_output("--out", out)
    if Path(out).exists():
        shown = escape_controls(out)
        raise FileExistsError(f"--out {shown}: already exists; merge writes a new file")
    result = merge_new(inputs, out, progress=progress)
    files = f"{len(inputs)} file{'s' * (len(inputs) != 1)}"
    return f"{escape_controls(out)}: merged {result.episodes} episodes of {files}"
