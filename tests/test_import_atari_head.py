"""Atari-HEAD import: grey conversion, frames to steps, nulls, episode splits, bad input."""

from __future__ import annotations

import hashlib
import tarfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from importer_fixtures import atari_head_trial, play_frames

from cli import main
from datasets.env import settings_for
from datasets.frames import pool_and_resize, rgb_to_grey
from datasets.importers.atari_head import import_trial
from datasets.importers.common import ImportFormatError
from datasets.reader import DemoFile
from datasets.validate import validate
from datasets.writer import DemoWriter

TRIAL = "100_RZ_3592991_Aug-24-11-44-38"
STEP_ACTIONS = [1, 1, 3, 3, 4, 4, 0, 11, 12, 3]  # FIRE launches the ball, then move about


@pytest.fixture(scope="module")
def played():
    """Breakout played through the environment factory, every emulator frame kept."""
    return play_frames("breakout", STEP_ACTIONS)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("game", ["breakout", "ms_pacman", "seaquest", "montezuma_revenge"])
def test_rgb_to_grey_equals_ale_greyscale_on_real_screens(game):
    from ale_py import ALEInterface, roms

    ale = ALEInterface()
    ale.setInt("random_seed", 1)
    ale.loadROM(roms.get_rom_path(game))
    actions = ale.getLegalActionSet()
    rng = np.random.default_rng(0)
    colours = set()
    for t in range(400):
        ale.act(actions[rng.integers(len(actions))])
        if t % 20 == 0:
            rgb = ale.getScreenRGB()
            assert np.array_equal(rgb_to_grey(rgb), ale.getScreenGrayscale())
            colours |= set(map(tuple, np.unique(rgb.reshape(-1, 3), axis=0)))
    assert len(colours) >= 4  # several palette colours were compared


def test_rgb_to_grey_rejects_non_rgb():
    with pytest.raises(ValueError, match="RGB"):
        rgb_to_grey(np.zeros((210, 160), np.uint8))


def test_steps_match_the_environment_factory(tmp_path, played):
    """Rows made from the emulator frames of an env episode import to that episode's bytes."""
    rgb, _, obs, rewards = played
    n = len(rgb)  # 4 frames per step plus the reset screen
    rows = []
    for i in range(n):
        action = STEP_ACTIONS[i // 4] if i < n - 1 else 0
        reward = rewards[i // 4] if i % 4 == 0 and i < n - 1 else 0
        rows.append((f"RZ_3592991_{i + 1}", 0, 0, 50, reward, action, "80.5,100.25,81,99"))
    label = atari_head_trial(tmp_path / "breakout", TRIAL, rows, list(rgb))
    out = tmp_path / "demos.h5"
    assert import_trial(label, "breakout", out) == [0]
    with DemoFile(out) as demos:
        assert demos.settings == settings_for("breakout", noop_max=0)
        ep = demos.load(0)
        info = demos.episodes[0]
    assert np.array_equal(ep.observations, obs)
    assert ep.actions.tolist() == STEP_ACTIONS
    assert np.array_equal(ep.rewards, rewards.astype(np.float32))
    assert ep.source == "import:atari-head" and ep.seed == -1
    assert info.end_reason == "player" and ep.truncations[-1] and not ep.terminations.any()
    assert ep.meta["trial_id"] == 100 and ep.meta["subject"] == "RZ" and ep.meta["trial"] == TRIAL
    assert ep.duration_s == pytest.approx(n * 0.05)
    assert validate(out).ok


def test_null_rows_and_episode_boundary_hand_computed(tmp_path, played):
    rgb, grey, _, _ = played
    # (episode_id, reward, action) of 16 rows: episode 0 is rows 0-9, row 5 has no action and
    # 3 points; episode 1 is rows 10-15, row 12 has a null episode_id and a null reward.
    spec = [
        (0, 1, 1), (0, 0, 1), (0, 2, 1), (0, 0, 1), (0, 0, 3), (0, 3, "null"), (0, 0, 4),
        (0, 5, 4), (0, 0, 4), (0, 7, 2),
        (1, 0, 11), (1, 10, 0), ("null", "null", 0), (1, 0, 0), (1, 20, 12), (1, 40, 5),
    ]  # fmt: skip
    rows = [(f"RZ_3592991_{i + 1}", e, 0, 40, r, a, "null") for i, (e, r, a) in enumerate(spec)]
    label = atari_head_trial(tmp_path, TRIAL, rows, list(rgb[:16]), archive=False)
    out = tmp_path / "demos.h5"
    assert import_trial(label, "breakout", out) == [0, 1]

    def pool(i, j):
        return pool_and_resize(grey[i], grey[j], 84)

    with DemoFile(out) as demos:
        a, b = demos.load(0), demos.load(1)
    # Episode 0 keeps rows 0-4 and 6-9 (9 rows): step 0 plays rows 0-3, step 1 rows 4,6,7,8
    # (row 5's 3 points join row 4); row 9 is the final screen, its 7 points join step 1.
    assert a.actions.tolist() == [1, 3]
    assert a.rewards.tolist() == [1 + 0 + 2 + 0, 0 + 3 + 0 + 5 + 0 + 7]
    assert np.array_equal(a.observations[0], cv2.resize(grey[0], (84, 84), interpolation=3))
    assert np.array_equal(a.observations[1], pool(3, 4))
    assert np.array_equal(a.observations[2], pool(8, 9))
    assert a.terminations.tolist() == [False, True] and a.end_reason == "game_over"
    assert a.meta["null_action_rows"] == 1 and a.meta["episode_id"] == 0
    # Episode 1: six rows, step 0 plays rows 10-13, step 1 row 14 alone; row 15 is the end.
    assert b.actions.tolist() == [11, 12]
    assert b.rewards.tolist() == [0 + 10 + 0 + 0, 20 + 40]
    assert np.array_equal(b.observations[0], cv2.resize(grey[10], (84, 84), interpolation=3))
    assert np.array_equal(b.observations[1], pool(13, 14))
    assert np.array_equal(b.observations[2], pool(14, 15))
    assert b.truncations.tolist() == [False, True] and b.end_reason == "player"
    assert b.meta["episode_id"] == 1 and b.meta["first_frame_id"] == "RZ_3592991_11"
    assert validate(out).ok


def _simple_trial(folder: Path, rgb: np.ndarray, n: int = 9, archive: bool = True) -> Path:
    rows = [(f"RZ_3592991_{i + 1}", 0, 0, 50, i % 2, 3, "null") for i in range(n)]
    return atari_head_trial(folder, TRIAL, rows, list(rgb[:n]), archive=archive)


def test_cli_import_then_inspect_and_append(tmp_path, played):
    label = _simple_trial(tmp_path / "breakout", played[0])
    out = tmp_path / "demos.h5"
    runner = CliRunner()
    r = runner.invoke(
        main, ["import", "atari-head", str(label), "--game", "breakout", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert "imported 1 episodes" in r.output
    tar = label.parent / f"{TRIAL}.tar.bz2"
    r = runner.invoke(
        main, ["import", "atari-head", str(tar), "--game", "Breakout", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    with DemoFile(out) as demos:
        assert [e.length for e in demos.episodes] == [2, 2]  # 9 rows: 8 frames played, 2 steps
        assert demos.load(1).rewards.tolist() == [0 + 1 + 0 + 1, 0 + 1 + 0 + 1 + 0]
    r = runner.invoke(main, ["inspect", str(out)])
    assert r.exit_code == 0, r.output


def _fails(tmp_path: Path, args: list[str], match: str) -> None:
    out = tmp_path / "out.h5"
    r = CliRunner().invoke(main, ["import", "atari-head", *args, "--out", str(out)])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and match in r.output, r.output
    assert len(r.output.strip().splitlines()) <= 2  # a line for the note, one for the error
    assert not out.exists()
    assert not list(tmp_path.rglob(".*importing*"))


def test_missing_frame_names_file_and_row(tmp_path, played):
    label = _simple_trial(tmp_path / "breakout", played[0], archive=False)
    (tmp_path / "breakout" / TRIAL / "RZ_3592991_4.png").unlink()
    _fails(tmp_path, [str(label), "--game", "breakout"], f"RZ_3592991_4.png ({label}:5)")


def test_label_of_another_game_is_refused(tmp_path, played):
    label = _simple_trial(tmp_path / "ms_pacman", played[0])
    _fails(tmp_path, [str(label), "--game", "breakout"], "ms_pacman/ folder (MsPacman)")
    # meta_data.csv, as the dataset ships it, names each trial's game
    label = _simple_trial(tmp_path / "trials", played[0])
    (tmp_path / "trials" / "meta_data.csv").write_text(
        "GameName,trial_id,subject_id,load_trial\nms_pacman,100,RZ,0\n"
    )
    _fails(tmp_path, [str(label), "--game", "breakout"], "lists trial 100 as MsPacman")


@pytest.mark.parametrize(
    "line, match",
    [
        ("RZ_3592991_3,0,0,50,0,19,null", ":4: action 19 is not one of the 18 ALE actions"),
        ("RZ_3592991_3,0,0,50,lots,1,null", ":4: unclipped_reward 'lots' is not a number"),
        ("RZ_3592991_3,0,0", ":4: 3 fields, expected at least 7"),
        ("RZ_3592991_2,0,0,50,0,1,null", ":4: frame_id RZ_3592991_2 already appears on line 3"),
    ],
)
def test_bad_rows_name_file_and_line(tmp_path, played, line, match):
    label = _simple_trial(tmp_path / "breakout", played[0])
    lines = label.read_text().splitlines()
    lines[3] = line
    label.write_text("\n".join(lines) + "\n")
    _fails(tmp_path, [str(label), "--game", "breakout"], f"{label}{match}")


def test_not_a_label_file_and_damaged_archive(tmp_path, played):
    label = _simple_trial(tmp_path / "breakout", played[0])
    text = label.read_text().splitlines()
    label.write_text("\n".join(["frame,reward,score,terminal,action", *text[1:]]) + "\n")
    _fails(tmp_path, [str(label), "--game", "breakout"], "not an Atari-HEAD label file")
    label = _simple_trial(tmp_path / "breakout", played[0])
    tar = tmp_path / "breakout" / f"{TRIAL}.tar.bz2"
    tar.write_bytes(tar.read_bytes()[:200])
    _fails(tmp_path, [str(label), "--game", "breakout"], "cannot read the frames archive")
    with pytest.raises(tarfile.TarError):
        tarfile.open(tar).getmembers()


def test_wrong_screen_size_and_failed_append_leave_the_file_untouched(tmp_path, played):
    out = tmp_path / "demos.h5"
    label = _simple_trial(tmp_path / "breakout", played[0], archive=False)
    import_trial(label, "breakout", out)
    before = _sha(out)
    small = tmp_path / "breakout" / TRIAL / "RZ_3592991_5.png"
    cv2.imwrite(str(small), np.zeros((100, 80, 3), np.uint8))
    with pytest.raises(ImportFormatError, match="screen is 80x100, expected an Atari screen"):
        import_trial(label, "breakout", out)
    assert _sha(out) == before
    # a file recorded with other settings (no-op starts) is not appended to
    recorded = tmp_path / "recorded.h5"
    DemoWriter(recorded, settings_for("breakout"))
    before = _sha(recorded)
    label = _simple_trial(tmp_path / "other", played[0])
    with pytest.raises(ValueError, match="noop_max: 0 != 30"):
        import_trial(label, "breakout", recorded)
    assert _sha(recorded) == before


def test_imported_file_trains(tmp_path, played):
    import torch

    torch.set_num_threads(1)
    label = _simple_trial(tmp_path / "breakout", played[0], n=41)
    out = tmp_path / "demos.h5"
    import_trial(label, "breakout", out)
    run = tmp_path / "run"
    args = ["train", "--no-verdict", "--demos", str(out), "--pretrain-updates", "2", "--steps", "4"]
    args += ["--batch-size", "4", "--replay-capacity", "50", "--n-step", "3", "--device", "cpu"]
    r = CliRunner().invoke(main, [*args, "--quiet", "--out", str(run)])
    assert r.exit_code == 0, r.output
    assert "6 updates, 4 steps" in r.output and (run / "model.pt").exists()  # 2 + 1 per step


def test_several_trials_import_all_or_nothing(tmp_path, played):
    rgb = played[0]
    first = _simple_trial(tmp_path / "breakout", rgb)
    rows = [(f"RZ_7_{i}", 0, 0, 50, 1, 4, "null") for i in range(6)]
    second = atari_head_trial(
        tmp_path / "breakout", "101_JAW_7_Aug-25-10-00-00", rows, list(rgb[:6])
    )
    (tmp_path / "breakout" / "meta_data.csv").write_text(
        "GameName,trial_id,subject_id,load_trial,frame_averaging\n"
        "breakout,100,RZ,0,FALSE\nbreakout,101,JAW,0,TRUE\n"
    )
    out = tmp_path / "demos.h5"
    assert import_trial(first, "breakout", out) == [0]
    before = _sha(out)
    broken = atari_head_trial(tmp_path / "b2", "102_RZ_8_x", rows[:3], list(rgb[:3]), False)
    (broken.parent / "102_RZ_8_x" / "RZ_7_2.png").unlink()
    r = CliRunner().invoke(
        main,
        ["import", "atari-head", str(second), str(broken), "--game", "breakout", "--out", str(out)],
    )
    assert r.exit_code == 1 and "RZ_7_2.png" in r.output, r.output
    assert _sha(out) == before  # the first trial of the failed command did not land either
    r = CliRunner().invoke(
        main, ["import", "atari-head", str(second), "--game", "breakout", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    with DemoFile(out) as demos:
        ep = demos.load(1)
    assert ep.meta["subject"] == "JAW" and ep.meta["meta_data_csv"]["frame_averaging"] == "TRUE"
    assert ep.actions.tolist() == [4, 4] and ep.rewards.tolist() == [1 * 4, 1 + 1]  # + last row


def test_trial_named_by_its_frame_folder_or_an_explicit_frames_path(tmp_path, played):
    label = _simple_trial(tmp_path / "breakout", played[0], archive=False)
    out = tmp_path / "demos.h5"
    assert import_trial(tmp_path / "breakout" / TRIAL, "breakout", out) == [0]
    moved = tmp_path / "elsewhere"
    (tmp_path / "breakout" / TRIAL).rename(moved)
    with pytest.raises(ImportFormatError, match=f"no frames found; expected a folder {TRIAL}/"):
        import_trial(label, "breakout", out)
    assert import_trial(label, "breakout", out, frames=moved) == [1]
