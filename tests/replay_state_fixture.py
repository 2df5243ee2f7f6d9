"""A fixed replay scenario, and the file that keeps its state and later batches.

`tests/data/replay_state_v1_<backend>.npz` were written by commit 615d252's `dqfd/replay.py`
(the single-class replay, before the split into replay / priorities / replay_kernels):

    PYTHONPATH=<a checkout of 615d252> python tests/replay_state_fixture.py tests/data

The numpy file was written again (2026-12-24) the same way under the AVX2-only emulation
(`ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2 NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL"`):
615d252's numpy backend used numpy's array power, whose SIMD kernel differs by CPU, and the
first file (written on an AVX-512 CPU) held 2 leaves one ULP from the C library's `pow`, which
today's numpy backend uses on every CPU (`dqfd/priorities.py`). Its batches were unchanged.
`test_replay_split.py` checks that today's replay gives the same state for the same scenario,
loads the old state and continues with the same batches.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

BACKENDS = ("numba", "numpy")
SHAPE = (2, 3)
CONFIG = dict(capacity=40, obs_shape=SHAPE, obs_dtype=np.uint8, frame_stack=3, n_step=4,
              gamma=0.97, alpha=0.6, eps_demo=1.0, eps_agent=0.001, seed=11)  # fmt: skip


def make(replay_cls: Any, backend: str, seed: int = 11) -> Any:
    """An empty replay of the scenario's configuration."""
    return replay_cls(**{**CONFIG, "seed": seed}, backend=backend)


def episode(rng: np.random.Generator, n: int, terminated: bool) -> Any:
    from datasets.format import Episode

    term, trunc = np.zeros(n, bool), np.zeros(n, bool)
    (term if terminated else trunc)[-1] = True
    return Episode(
        observations=rng.integers(0, 256, (n + 1, *SHAPE)).astype(np.uint8),
        actions=rng.integers(0, 18, n).astype(np.int32),
        rewards=np.round(rng.normal(size=n), 3).astype(np.float32),
        terminations=term,
        truncations=trunc,
        lives=np.zeros(n, np.int32),
        seed=0,
        source="policy:test",
        end_reason="game_over" if terminated else "time_limit",
    )


def scenario(replay_cls: Any, backend: str) -> Any:
    """Demos in two calls, agent episodes that wrap the ring, sampled and updated priorities,
    and an episode still running at the end."""
    rng = np.random.default_rng(5)
    r = make(replay_cls, backend)
    r.add_demos([episode(rng, 6, True), episode(rng, 5, False)])
    r.add_demos([episode(rng, 4, True)])
    for i in range(9):
        r.begin_episode(rng.integers(0, 256, SHAPE).astype(np.uint8))
        n = int(rng.integers(2, 12)) if i < 8 else 3
        for t in range(n):
            end = t == n - 1 and i < 8
            frame = rng.integers(0, 256, SHAPE).astype(np.uint8)
            r.add(
                int(rng.integers(18)),
                float(rng.normal()),
                frame,
                end and i % 2 == 0,
                end and i % 2 == 1,
            )
        b = r.sample(16, beta=0.5)
        r.update_priorities(b.indices, rng.normal(size=16) * 2)
        b = r.sample(16, beta=0.8, demo_count=6)
        r.update_priorities(b.indices[::-1], rng.normal(size=16))
    return r


def continuation(r: Any) -> list[dict[str, np.ndarray]]:
    """Batches after a restore: samples and updates, then more agent steps."""
    rng = np.random.default_rng(6)
    out = []
    for beta, k in ((0.6, None), (1.0, 5), (0.4, None)):
        b = r.sample(12, beta=beta, demo_count=k)
        out.append({f: np.asarray(getattr(b, f)) for f in b.__dataclass_fields__})
        r.update_priorities(b.indices, rng.normal(size=12))
    for t in range(5):
        r.add(t, 0.5, rng.integers(0, 256, SHAPE).astype(np.uint8), t == 4, False)
    b = r.sample(12, beta=0.7)
    out.append({f: np.asarray(getattr(b, f)) for f in b.__dataclass_fields__})
    return out


def save(path: Path, state: dict[str, Any], batches: list[dict[str, np.ndarray]]) -> None:
    """Arrays as npz entries; everything else as one JSON entry (no pickle)."""
    arrays = {f"state/{k}": v for k, v in state.items() if isinstance(v, np.ndarray)}
    meta = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    for i, b in enumerate(batches):
        arrays.update({f"batch{i}/{k}": v for k, v in b.items()})
    arrays["meta"] = np.array(json.dumps({"state": meta, "batches": len(batches)}))
    np.savez_compressed(path, **arrays)


def load(path: Path) -> tuple[dict[str, Any], list[dict[str, np.ndarray]]]:
    """What `save` wrote: the state dict and the batches."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        state = dict(meta["state"])
        state.update({k[6:]: z[k] for k in z.files if k.startswith("state/")})
        batches = [
            {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(f"batch{i}/")}
            for i in range(meta["batches"])
        ]
    return state, batches


def write(folder: Path) -> None:
    """Write one file per backend with the `dqfd.replay` found on sys.path."""
    from dqfd.replay import PrioritizedReplay

    for backend in BACKENDS:
        r = scenario(PrioritizedReplay, backend)
        state = {
            k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in r.state_dict().items()
        }
        save(folder / f"replay_state_v1_{backend}.npz", state, continuation(r))


if __name__ == "__main__":
    write(Path(sys.argv[1]))
