"""The trainer's own resume rules: `dqfd.train.resume` (not only `dqfd train --resume`) refuses
another preset, demo file, config field or precision with the CLI's one-line message, before
anything in the run is written; and `train` refuses a preset that needs demos in the CLI's
words, before the run directory is made."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from conftest import tiny_cartpole_run, write_demos

from dqfd.config import preset
from dqfd.train import resume, train


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    return tiny_cartpole_run(tmp_path_factory.mktemp("resume"), steps=10)


def digests(run: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(run.iterdir()) if p.is_file()}  # fmt: skip


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"preset": "rbs"}, "--preset rbs differs from the run's preset custom"),
        ({"options": {"lr": 0.5}}, "--lr 0.5 differs from the run's lr=6.25e-05"),
        ({"options": {"precision": "bf16"}},
         "--precision bf16: this run trains in fp32 and resumes only in the precision it "
         "started with (leave --precision out)"),
    ],
)  # fmt: skip
def test_resume_refuses_what_differs_from_the_run(finished, kwargs, message):
    before = digests(finished)
    with pytest.raises(ValueError) as e:
        resume(finished, progress=False, **kwargs)
    assert str(e.value) == f"--resume {finished}: {message}"
    from dqfd.train import check_resume

    with pytest.raises(ValueError) as again:
        check_resume(finished, "cpu", **kwargs)
    assert str(again.value) == str(e.value)
    assert digests(finished) == before


def test_resume_refuses_another_demo_file(finished, tmp_path):
    other = write_demos(tmp_path / "other.h5", "CartPole-v1", 1, max_steps=20)
    with pytest.raises(ValueError, match=f"--demos {other} differs from the run's demo file"):
        resume(finished, progress=False, demos=str(other))


def test_resume_takes_what_agrees_and_applies_resume_changes(finished):
    from dqfd.train import check_resume

    # the same preset, demo file and field values, `auto` resolving as the run's did (fp32:
    # the vector-observation MLP on the CPU), and `steps` as a change
    meta = check_resume(finished, "cpu", "custom", meta_demos(finished),
                        {"lr": 6.25e-05, "precision": "auto", "steps": 12})  # fmt: skip
    assert meta["config"]["steps"] == 10
    done = resume(finished, progress=False, preset="custom", demos=meta_demos(finished),
                  options={"lr": 6.25e-05, "precision": "auto", "steps": 12})  # fmt: skip
    assert (done.steps, done.updates) == (12, 17)


def meta_demos(run: Path) -> str:
    import json

    return json.loads((run / "config.json").read_text())["demos"]


def test_train_refuses_a_preset_that_needs_demos_in_the_cli_words(tmp_path):
    with pytest.raises(ValueError) as e:
        train(preset("her"), tmp_path / "her", None, preset="her", progress=False)
    assert str(e.value) == "preset her needs demos: give --demos FILE"
    assert not (tmp_path / "her").exists()
