"""What a sweep runs: testbeds (experiments/configs/*.json), their runs, and where they go.

The runner (experiments/run.py), the Ray grid (experiments/ray_grid.py) and the analysis
(experiments/analyze.py, experiments/versus_demo.py) all take these from here. A run's own
files are named by `dqfd.runlog.RunFiles`; `done.json`, which marks a run of a sweep as
finished, by `done_file`.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dqfd.runlog import run_name

BUDGET_KEYS = ("pretrain_updates", "steps")  # what --scale multiplies
REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "experiments" / "configs"
RUNS = REPO / "experiments" / "runs"


@dataclass(frozen=True)
class Testbed:
    """One environment's comparison: what to run and how to score it."""

    name: str
    title: str
    game: str
    demos: str  # relative to the repository root
    record: list[str]  # `dqfd record` arguments that make the demo file
    presets: list[str]  # preset names, or names of `variants`
    seeds: list[int]
    overrides: dict[str, Any] = field(default_factory=dict)
    # a variant: a named preset with config overrides on top of the budget and the preset,
    # e.g. {"dqfd-shift": {"preset": "dqfd", "augment": "shift"}}
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    eval_episodes: int = 10
    eval_max_steps: int | None = None
    first_steps: int = 1000  # "return over the first N steps" of the tables

    @property
    def demo_path(self) -> Path:
        return REPO / self.demos

    def figure_title(self, what: str = "") -> str:
        """`title: what`, wrapped to fit a figure's width (a long title is cut off otherwise)."""
        return textwrap.fill(f"{self.title}: {what}" if what else self.title, 70)

    def scaled(self, scale: float) -> Testbed:
        """The same testbed with every budget (pre-training and steps) times `scale`."""
        if scale == 1.0:
            return self

        def budget(o: dict[str, Any]) -> dict[str, Any]:
            return {k: max(1, int(round(v * scale))) if k in BUDGET_KEYS else v
                    for k, v in o.items()}  # fmt: skip

        variants = {name: budget(v) for name, v in self.variants.items()}
        first = max(1, int(round(self.first_steps * scale)))
        return Testbed(**{**self.__dict__, "overrides": budget(self.overrides),
                          "variants": variants, "first_steps": first})  # fmt: skip

    def problems(self) -> list[str]:
        """Every preset name that is neither a preset nor a variant of one."""
        from dqfd.config import PRESETS

        out = [f"preset {p!r} is neither a preset ({', '.join(PRESETS)}) nor a variant"
               for p in self.presets if p not in PRESETS and p not in self.variants]  # fmt: skip
        out += [f"variant {name!r}: its preset {v.get('preset')!r} is not a preset"
                for name, v in self.variants.items() if v.get("preset") not in PRESETS]  # fmt: skip
        return out


def load_testbed(name_or_path: str) -> Testbed:
    """A testbed by name (experiments/configs/<name>.json) or JSON path; ValueError if bad."""
    p = Path(name_or_path)
    if not p.suffix:
        p = CONFIGS / f"{name_or_path}.json"
    if not p.exists():
        known = ", ".join(sorted(q.stem for q in CONFIGS.glob("*.json")))
        raise ValueError(f"{p}: no such testbed config (known: {known})")
    try:
        data = json.loads(p.read_text())
        tb = Testbed(**data)
    except (json.JSONDecodeError, TypeError) as e:
        raise ValueError(f"{p}: not a valid testbed config: {e}") from None
    if tb.problems():
        raise ValueError(f"{p}: {tb.problems()[0]}")
    return tb


def run_dir(root: Path, testbed: str, preset: str, seed: int) -> Path:
    """Where the run of `preset` with `seed` on `testbed` trains."""
    return root / testbed / run_name(preset, seed)


DONE_NAME = "done.json"


def done_file(out: Path) -> Path:
    """The file that marks the run in `out` as finished (its final evaluation is in it)."""
    return out / DONE_NAME


def job_env() -> dict[str, str]:
    """The environment every run's subprocess gets: one torch thread, no window."""
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", SDL_VIDEODRIVER="dummy",
               SDL_AUDIODRIVER="dummy", PYTHONPATH=str(REPO))  # fmt: skip
    return env


@dataclass
class Job:
    """One run of a testbed: a preset and a seed, trained into `out`."""

    testbed: Testbed
    preset: str
    seed: int
    out: Path
    device: str = "cpu"
    resume: bool = False  # continue from the checkpoint in `out`

    def spec(self) -> dict[str, Any]:
        """What `experiments.job` needs to train and evaluate this run (`preset` names it;
        a variant's `base` preset and `changes` make its config)."""
        variant = dict(self.testbed.variants.get(self.preset, {}))
        return {
            "preset": self.preset,
            "base": variant.pop("preset", self.preset),
            "changes": variant,
            "seed": self.seed,
            "game": self.testbed.game,
            "demos": str(self.testbed.demo_path),
            "overrides": self.testbed.overrides,
            "eval_episodes": self.testbed.eval_episodes,
            "eval_max_steps": self.testbed.eval_max_steps,
            "device": self.device,
            "resume": self.resume,
        }

    def command(self) -> list[str]:
        nice = ["nice", "-n", "10"] if shutil.which("nice") else []
        spec = json.dumps(self.spec())
        return [*nice, sys.executable, "-m", "experiments.job", str(self.out), spec]
