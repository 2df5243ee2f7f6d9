"""Checkpoint and model files: what they hold (`save_checkpoint`, `save_model` and their readers
are the only code that spells their keys), written atomically and verified, read only when
intact and finite.

`torch.save` writes a zip archive that stores a CRC-32 of every entry (each tensor's bytes and
the pickled rest), but `torch.load` never checks them: a file with a few flipped kilobytes
loads, and the damage lands in whatever tensor held those bytes. Here every file is read back
and checked against its CRCs before it replaces the previous one, and again before it is
loaded; a training state whose network or optimizer holds NaN or infinity is refused on load
and never written over a good checkpoint.

Loading never runs code from the file. A torch.save archive is a pickle, and unpickling an
object with a `__reduce__` calls whatever it names (`os.system`, ...). Every payload here holds
only tensors and plain values (dicts, lists, str, int, float, bool, None), so files are read
with `torch.load(weights_only=True)`, torch's restricted unpickler, which builds those and
nothing else: a file naming any other Python object is refused before the object is built
(docs/sharing.md says what a shared run may hold).
"""

from __future__ import annotations

import io
import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from datasets.diskfull import disk_error
from dqfd.config import Config

CHECKPOINT_FORMAT = "dqfd-checkpoint"
CHECKPOINT_VERSION = 1
MODEL_FORMAT = "dqfd-model"


class CheckpointError(ValueError):
    """A checkpoint or model file that is damaged, foreign or not finite; the message says which
    file and what."""


def as_tensors(d: dict[str, Any]) -> dict[str, Any]:
    """numpy arrays as tensors sharing their memory: torch.save writes a tensor's bytes as they
    are, but pickles an array through a copy (1.5x bigger on disk, several copies in memory)."""
    return {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in d.items()}


def as_arrays(d: dict[str, Any]) -> dict[str, Any]:
    """`as_tensors` undone (checkpoints that hold arrays pass through)."""
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in d.items()}


def verify_file(path: str | os.PathLike, kind: str = "checkpoint") -> None:
    """Check every entry of a torch.save archive against its stored CRC-32; CheckpointError
    names the file and the damaged entry."""
    p = Path(path)
    try:
        with zipfile.ZipFile(p) as z:
            bad = z.testzip()
    except FileNotFoundError:
        raise CheckpointError(f"{p}: no such {kind}") from None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise CheckpointError(
            f"{p}: not a readable {kind} (damaged, cut short or not a torch file: {e})"
        ) from None
    if bad is not None:
        raise CheckpointError(
            f"{p}: damaged {kind}: {bad} does not match its checksum (the file is left as it is)"
        )


def nonfinite(tree: Any, where: str = "") -> str | None:
    """The key path of the first floating-point tensor in a nested state that holds NaN or
    infinity, or None when all are finite."""
    if isinstance(tree, torch.Tensor):
        if tree.is_floating_point() and not bool(torch.isfinite(tree).all()):
            return where or "tensor"
        return None
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, (list, tuple)):
        items = enumerate(tree)
    else:
        return None
    for key, value in items:
        found = nonfinite(value, f"{where}/{key}" if where else str(key))
        if found is not None:
            return found
    return None


def _disk_write(f: io.BufferedWriter, data: bytes | memoryview) -> int:
    """One write of torch.save's bytes (tests replace it to fill the disk)."""
    return f.write(data)


class _SaveFile:
    """The file torch.save writes to, keeping the OSError of a failed write: torch turns it
    into a RuntimeError without the errno ("unexpected pos 28288 vs 28184")."""

    def __init__(self, f: io.BufferedWriter):
        self.f, self.error = f, None
        self.name = f.name  # the temporary file's path

    def write(self, data: bytes | memoryview) -> int:
        try:
            return _disk_write(self.f, data)
        except OSError as e:
            self.error = self.error or e
            raise

    def flush(self) -> None:
        self.f.flush()


def atomic_save(data: dict[str, Any], path: Path) -> None:
    """Write `data` to `path` through a temporary file that is read back and verified before it
    replaces `path`, so a failed or damaged write leaves the previous file as it was. A full
    disk raises DiskFullError (`No space left on device: PATH`), a traceback-free line."""
    tmp = path.with_name(path.name + ".tmp")
    out: _SaveFile | None = None
    try:
        with open(tmp, "wb") as f:
            out = _SaveFile(f)
            torch.save(data, out)
        verify_file(tmp)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        cause = out.error if out is not None and out.error is not None else e
        full = disk_error(cause, path)
        if full is not None:
            raise full from None
        if isinstance(cause, OSError):  # a write of the data or the close that flushes it
            raise OSError(cause.errno, cause.strerror, str(path)) from None
        raise
    os.replace(tmp, path)


def load_verified(
    path: str | os.PathLike, formats: tuple[str, ...], kind: str, description: str
) -> dict[str, Any]:
    """A verified file whose "format" is one of `formats`, tensors memory-mapped; `kind` and
    `description` name the file in errors ("checkpoint", "training checkpoint")."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"{p}: no such {kind}")
    verify_file(p, kind)
    try:
        data = torch.load(p, map_location="cpu", weights_only=True, mmap=True)
    except pickle.UnpicklingError as e:  # names a Python object: refused before it is built
        raise CheckpointError(f"{p}: {not_plain(e)}") from None
    except Exception as e:  # a foreign file that happens to be a valid zip
        first = (str(e).splitlines() or [""])[0]
        raise CheckpointError(f"{p}: not a readable {kind} ({type(e).__name__}: {first})") from None
    if not isinstance(data, dict) or data.get("format") not in formats:
        raise CheckpointError(f"{p}: not a dqfd {description}")
    return data


def not_plain(error: pickle.UnpicklingError) -> str:
    """Why torch's restricted unpickler refused a file, in one line."""
    found = re.search(r"GLOBAL (\S+)", str(error))
    what = f"the Python object {found.group(1)}" if found else "a Python object"
    return (
        f"not a plain dqfd file: it holds {what}, not only tensors and plain values, and is "
        "refused without loading it (a file that names Python objects can run code)"
    )


def require_finite(state: Any, path: str | os.PathLike, what: str) -> None:
    """CheckpointError if `state` (the network and optimizer) holds NaN or infinity."""
    bad = nonfinite(state)
    if bad is not None:
        raise CheckpointError(
            f"{path}: {what} is not finite (NaN or infinity in {bad}); the run diverged before "
            "this checkpoint was written, so it cannot be continued from it"
        )


# --- the payloads -------------------------------------------------------------------------------
def save_checkpoint(
    path: Path,
    config: dict[str, Any],
    settings: str,
    agent: dict[str, Any],
    replay: dict[str, Any],
    trainer: dict[str, Any],
    updates: int,
) -> None:
    """Write a training checkpoint (the run's config and settings JSON, the learner's, buffer's
    and loop's state, torch's random state) to `path`; CheckpointError, `path` kept as it was,
    when the learner's state is not finite (the run diverged by update `updates`)."""
    data = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": config,
        "settings": settings,
        "agent": agent,
        "replay": as_tensors(replay),
        "trainer": trainer,
        "torch_rng": torch.get_rng_state(),
    }
    bad = nonfinite(data["agent"])
    if bad is not None:  # never replace a good checkpoint with a diverged state
        raise CheckpointError(
            f"training diverged by update {updates}: NaN or infinity in {bad}; "
            f"{path} is left as it was"
        )
    atomic_save(data, path)


def save_model(
    path: Path,
    config: dict[str, Any],
    settings: str,
    state_shape: tuple[int, ...],
    n_actions: int,
    online: dict[str, Any],
    updates: int,
    steps: int,
) -> None:
    """Write model.pt: the online network's weights with what rebuilds and places it."""
    atomic_save(
        {
            "format": MODEL_FORMAT,
            "config": config,
            "settings": settings,
            "state_shape": list(state_shape),
            "n_actions": n_actions,
            "online": online,
            "updates": updates,
            "steps": steps,
        },
        path,
    )


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint written by `save_checkpoint`, verified against its checksums; ValueError
    names what is wrong."""
    return load_verified(path, (CHECKPOINT_FORMAT,), "checkpoint", "training checkpoint")


def check_checkpoint(data: dict[str, Any], path: str | os.PathLike) -> None:
    """CheckpointError naming `path` unless a checkpoint holds every part a resume reads."""
    for key in ("config", "agent", "replay", "trainer"):
        if not isinstance(data.get(key), dict):
            what = "missing" if key not in data else "not a dict"
            raise CheckpointError(f"{path}: not a complete training checkpoint ({key!r} {what})")
    try:
        Config.from_dict(data["config"])
    except ValueError as e:
        raise CheckpointError(f"{path}: {e}") from None


def read_model(path: str | os.PathLike) -> dict[str, Any]:
    """A model.pt or a checkpoint (either holds a network), verified against its checksums."""
    return load_verified(path, (MODEL_FORMAT, CHECKPOINT_FORMAT), "model", "model or checkpoint")


def model_weights(data: dict[str, Any]) -> Any:
    """The online network's state dict of what `read_model` read (KeyError when it is cut)."""
    return data["online"] if data["format"] == MODEL_FORMAT else data["agent"]["online"]
