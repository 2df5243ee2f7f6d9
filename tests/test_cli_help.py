"""The help lists are made from the registries, and the default run folder is the experiments'."""

from __future__ import annotations

from click.testing import CliRunner

from cli import main


def help_text(*command: str) -> str:
    return " ".join(CliRunner().invoke(main, [*command, "--help"]).output.split())


def test_train_help_lists_the_presets_registry():
    from dqfd.config import PRESETS

    assert f"--preset TEXT {', '.join(PRESETS)} [default: dqfd]" in help_text("train")


def test_record_help_lists_the_key_maps_default_speeds():
    from recorder.keys import GYM_KEYS

    text = help_text("record")
    assert "CartPole-v1 0.2 (10 steps/s), Acrobot-v1 1/3 (5), MountainCar-v0 1 (30)" in text
    for game in GYM_KEYS:
        assert f"{game} " in text.split("--speed FLOAT", 1)[1].split("--zoom", 1)[0], game


def test_record_help_lists_the_skills_slowest_first():
    from recorder.human import SKILLS

    assert sorted(SKILLS) == ["average", "expert", "novice"]
    assert "human:<game>[:novice|average|expert]" in help_text("record")


def test_the_default_run_folder_is_named_as_the_experiments_name_theirs(tmp_path):
    from dqfd.runlog import run_name
    from experiments.testbeds import run_dir

    assert run_name("dqfd", 0) == "dqfd-s0"
    assert run_dir(tmp_path, "pong-human", "dqfd", 0) == tmp_path / "pong-human" / "dqfd-s0"
    assert "[default: runs/<preset>-s<seed>]" in help_text("train")
