"""The remaining cases of issue 20: each bad settings record, attribute, flag and run file gets
one line naming the file (with episode and field) or the flag, a non-zero exit code, no
traceback, and nothing written."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner, Result
from synthetic import reseal, synthetic_episode, write_synthetic

from cli import main


def sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def run(*args: str) -> Result:
    result = CliRunner().invoke(main, list(args))
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def error_lines(result: Result) -> list[str]:
    return [line for line in result.output.splitlines() if line.startswith("Error:")]


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    eps = [synthetic_episode(5, seed=s) for s in range(3)]
    return write_synthetic(tmp_path_factory.mktemp("honest") / "demos.h5", eps)


# --- 1. settings and attributes ----------------------------------------------------------------
def settings(**changes: object) -> Callable[[h5py.File], None]:
    """Change the settings record of the file and of every episode."""

    def edit(f: h5py.File) -> None:
        for holder in (f, *(g for name, g in f.items() if name.startswith("episode_"))):
            record = json.loads(holder.attrs["settings"])
            record.update(changes)
            holder.attrs["settings"] = json.dumps(record, sort_keys=True)

    return edit


def attr(name: str, value: object, episode: str = "episode_1") -> Callable[[h5py.File], None]:
    return lambda f: f[episode].attrs.__setitem__(name, value)


def zero_steps(f: h5py.File) -> None:
    g = f["episode_1"]
    for key in list(g):
        d = g[key]
        dtype, shape = d.dtype, (0, *d.shape[1:])
        del g[key]
        g[key] = np.zeros(shape, dtype)  # contiguous, no rows: nothing to read
    g.attrs["length"] = 0
    g.attrs["score"] = 0.0


ROOT = "root attribute 'settings' is invalid: "
# case: (edit, what the one line of inspect and of train says after "Error: FILE: ")
FILE_CASES: dict[str, tuple[Callable[[h5py.File], None], str]] = {
    "frame_skip 0": (settings(frame_skip=0), ROOT + "frame_skip: 0 is not in 1..1000"),
    "frame_skip true": (settings(frame_skip=True), ROOT + "frame_skip: True is not an integer"),
    "frame_skip '4'": (settings(frame_skip="4"), ROOT + "frame_skip: '4' is not an integer"),
    "sticky 2.0": (
        settings(repeat_action_probability=2.0),
        ROOT + "repeat_action_probability: 2.0 is not in 0.0..1.0",
    ),
    "sticky nan": (
        settings(repeat_action_probability=float("nan")),
        ROOT + "repeat_action_probability: nan is not a finite number",
    ),
    "max frames -1": (
        settings(max_episode_frames=-1),
        ROOT + "max_episode_frames: -1 is not in 0..2147483647",
    ),
    "noop_max 2.5": (settings(noop_max=2.5), ROOT + "noop_max: 2.5 is not an integer"),
    "grayscale 1": (settings(grayscale=1), ROOT + "grayscale: 1 is not true or false"),
    "unknown game": (settings(game="nosuchgame"), ROOT + "game: 'nosuchgame' is not an ALE game"),
    "game a number": (settings(game=5), ROOT + "game: 5 is not a string"),
    "game null": (settings(game=None), ROOT + "game: None is not a string"),
    "kind gym, atari game": (
        settings(kind="gym"),
        ROOT + "game: 'breakout' is not a registered gymnasium id (an Atari game: kind atari)",
    ),
    "kind foo": (settings(kind="foo"), ROOT + "kind: 'foo' is not one of atari, gym"),
    "format_version '2'": (
        lambda f: f.attrs.__setitem__("format_version", "2"),
        "format_version '2' is not supported",
    ),
    "format_version true": (
        lambda f: f.attrs.__setitem__("format_version", True),
        "format_version True is not supported",
    ),
    "seed inf": (attr("seed", np.inf), "episode_1: seed: inf is not an integer in -1.."),
    "seed true": (attr("seed", True), "episode_1: seed: True is not an integer in -1.."),
    "seed '5'": (attr("seed", "5"), "episode_1: seed: '5' is not an integer in -1.."),
    "length inf": (attr("length", np.inf), "episode_1: length: inf is not an integer >= 0"),
    "length true": (attr("length", True), "episode_1: length: True is not an integer >= 0"),
    "score '0'": (attr("score", "0"), "episode_1: score: '0' is not a finite number"),
    "speed false": (attr("speed", False), "episode_1: speed: False is not a number > 0"),
    "duration '1'": (attr("duration_s", "1"), "episode_1: duration_s: '1' is not a number >= 0"),
    "source 3": (attr("source", 3), "episode_1: source: 3 is not a string"),
    "start_time 'soon'": (
        attr("start_time", "soon"),
        "episode_1: start_time: 'soon' is not an ISO-8601 time",
    ),
    "episode settings frame_skip 0": (
        lambda f: f["episode_1"].attrs.__setitem__(
            "settings", f.attrs["settings"].replace('"frame_skip": 4', '"frame_skip": 0')
        ),
        "episode_1: settings: not valid settings: frame_skip: 0 is not in 1..1000",
    ),
    "episode_1 and episode_01": (
        lambda f: f.copy(f["episode_1"], "episode_01"),
        "episode_01: group: name should be episode_1, without leading zeros (episode_1 is in "
        "the file too)",
    ),
    "zero steps": (  # was `range() arg 3 must not be zero`
        zero_steps,
        "episode_1: observations: 0 rows, expected 1 (steps + 1)\n"
        "episode_1: length: the episode has no steps; an episode needs at least one",
    ),
}


@pytest.mark.parametrize("case", list(FILE_CASES))
def test_bad_settings_and_attributes_get_one_line(case: str, honest: Path, tmp_path: Path) -> None:
    edit, words = FILE_CASES[case]
    path = tmp_path / "demos.h5"
    shutil.copy(honest, path)
    with h5py.File(path, "a") as f:
        edit(f)
    reseal(path)  # consistent digests: the check of the value itself must catch it
    before = sha256(path)
    for args in (["inspect", str(path), "--quick"], ["inspect", str(path), "--json"]):
        result = run(*args)
        assert result.exit_code == 1
        lines = error_lines(result)
        for k, expected in enumerate(words.splitlines()):  # inspect lists every problem
            assert lines[k].startswith(f"Error: {path}: {expected}"), (case, lines)
    out = tmp_path / "run"
    result = run("train", "--no-verdict", "--demos", str(path), "--out", str(out), "--quiet")
    assert result.exit_code == 1
    line = error_lines(result)[0].replace(f"{path}: file: ", f"{path}: ")  # validate's field
    assert line.startswith(f"Error: {path}: {words.splitlines()[0]}"), result.output
    assert not out.exists() and sha256(path) == before


# --- 2. flags: one line naming the flag, before anything is written or the run header shown ---
V1 = Path(__file__).parent / "data" / "v1_demos.h5"  # two short real Breakout episodes
CORES = len(os.sched_getaffinity(0))
# flags: (exit code, the one line)
FLAG_CASES: dict[tuple[str, ...], tuple[int, str]] = {
    ("--replay-capacity", "1000000000000"): (
        1,
        "Error: --replay-capacity 1000000000000: the replay buffer needs 7.089e+06 GB when full, "
        "more than this machine's",
    ),
    ("--mlp-hidden", "-5"): (1, "Error: invalid config: --mlp-hidden must be >= 1, got -5"),
    ("--mlp-layers", "0"): (1, "Error: invalid config: --mlp-layers must be >= 1, got 0"),
    ("--lambda-dq", "0", "--lambda-nstep", "0", "--lambda-supervised", "0", "--lambda-l2", "0"): (
        1,
        "Error: invalid config: --lambda-dq, --lambda-nstep, --lambda-supervised, --lambda-l2 "
        "are all 0: the loss would be 0 and nothing would be learned",
    ),
    ("--seed", "-1"): (
        1,
        "Error: invalid config: --seed must be in 0..9223372036854775807, got -1",
    ),
    ("--lambda-l2", "-1"): (1, "Error: invalid config: --lambda-l2 must be >= 0, got -1.0"),
    ("--lr", "-1"): (1, "Error: invalid config: --lr must be > 0, got -1.0"),
    ("--lr", "0"): (1, "Error: invalid config: --lr must be > 0, got 0.0"),
    ("--margin", "-0.5"): (1, "Error: invalid config: --margin must be >= 0, got -0.5"),
    ("--threads", str(CORES + 1)): (
        2,
        f"Error: Invalid value for '--threads': {CORES + 1} is more than the {CORES} CPU "
        f"core{'s' * (CORES != 1)} this process may use",
    ),
}


@pytest.mark.parametrize("flags", list(FLAG_CASES), ids=" ".join)
def test_train_flags_get_one_line_naming_the_flag(flags: tuple[str, ...], tmp_path: Path) -> None:
    code, words = FLAG_CASES[flags]
    out = tmp_path / "run"
    result = run("train", "--no-verdict",
                 "--demos", str(V1), "--out", str(out), "--pretrain-updates", "2",
                 "--steps", "0", *flags)  # fmt: skip
    assert result.exit_code == code
    lines = error_lines(result)
    assert len(lines) == 1 and lines[0].startswith(words), result.output
    assert "dqfd train:" not in result.output  # refused before the run header
    assert not out.exists()


def test_the_batch_memory_refusal_comes_before_the_run_header(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr("dqfd.memory.available_bytes", lambda: 8 * 10**9)
    out = tmp_path / "run"
    result = run("train", "--no-verdict",
                 "--demos", str(V1), "--out", str(out), "--batch-size", "200000")
    assert result.exit_code == 1
    assert error_lines(result)[0].startswith("Error: --batch-size 200000: one update needs")
    assert "dqfd train:" not in result.output and not out.exists()


@pytest.mark.parametrize("eps", ["nan", "inf", "-0.1", "1.5"])
def test_eval_eps_must_be_an_epsilon(eps: str, tmp_path: Path) -> None:
    result = run("eval", str(tmp_path / "model.pt"), "--eps", eps)
    assert result.exit_code == 2
    assert error_lines(result) == [f"Error: Invalid value for '--eps': {eps} is not an epsilon "
                                   "from 0 to 1"]  # fmt: skip


# --- 3. resume and eval of broken run files ----------------------------------------------------
@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import tiny_cartpole_run

    return tiny_cartpole_run(tmp_path_factory.mktemp("cp"), steps=30)


def edit_json(key: str | None, value: object) -> Callable[[Path], Path]:
    """Set config.json (key None) or one of its keys to `value`; returns the edited file."""

    def edit(run_dir: Path) -> Path:
        path = run_dir / "config.json"
        meta = json.loads(path.read_text())
        if key is None:
            meta = value
        elif value is KeyError:
            del meta[key]
        else:
            meta[key] = value
        path.write_text(json.dumps(meta))
        return path

    return edit


def bad_row(run_dir: Path) -> Path:
    path = run_dir / "episodes.csv"
    path.write_text(path.read_text() + "x,y,z\n")
    return path


# case: (edit of the run returning the file it broke, what the line says after "Error: FILE")
RESUME_CASES: dict[str, tuple[Callable[[Path], Path], str]] = {
    "config.json []": (edit_json(None, []), ": not a run config (a JSON list, not an object)"),
    "config.json a string": (edit_json(None, "run"), ": not a run config (a JSON str, not an"),
    "no config": (edit_json("config", KeyError), ": not a run config (no 'config')"),
    "config null": (edit_json("config", None), ": config: not an object"),
    "settings an object": (
        edit_json("settings", {"kind": "gym"}),
        ": settings: not a string of settings JSON",
    ),
    "settings frame_skip 0": (
        edit_json("settings", '{"kind": "gym", "game": "CartPole-v1", "frame_skip": 0}'),
        ": frame_skip: 0 is not in 1..1000",
    ),
    "demos a number": (edit_json("demos", 5), ": demos: 5 is not a string or null"),
    "config lr -1": (
        lambda d: edit_json("config", {**json.loads((d / "config.json").read_text())["config"],
                                       "lr": -1.0})(d),  # fmt: skip
        ": invalid config: --lr must be > 0, got -1.0",
    ),
    "checkpoint without config": (
        lambda d: edit_model(lambda c: c.pop("config"), "checkpoint.pt")(d),
        ": not a complete training checkpoint ('config' missing)",
    ),
    "checkpoint config null": (
        lambda d: edit_model(lambda c: c.__setitem__("config", None), "checkpoint.pt")(d),
        ": not a complete training checkpoint ('config' not a dict)",
    ),
    "episodes.csv row": (bad_row, ":{line}: step 'y' is not an integer; fix or remove the row"),
}


@pytest.mark.parametrize("case", list(RESUME_CASES))
def test_resume_of_a_broken_run_gets_one_line(case: str, cartpole_run: Path, tmp_path) -> None:
    edit, words = RESUME_CASES[case]
    run_dir = tmp_path / "run"
    shutil.copytree(cartpole_run, run_dir)
    broken = edit(run_dir)
    if "{line}" in words:  # the last line of the broken file
        words = words.replace("{line}", str(len(broken.read_text().splitlines())))
    before = {p.name: sha256(p) for p in run_dir.iterdir() if p.is_file()}
    result = run("train", "--no-verdict", "--resume", str(run_dir), "--steps", "60", "--quiet")
    assert result.exit_code == 1
    lines = error_lines(result)
    assert len(lines) == 1 and lines[0].startswith(f"Error: {broken}{words}"), result.output
    after = {p.name: sha256(p) for p in run_dir.iterdir() if p.is_file()}
    assert after == before  # config.json, metrics.csv, checkpoint.pt as they were


def edit_model(change: Callable[[dict], None], name: str = "model.pt") -> Callable[[Path], Path]:
    def edit(run_dir: Path) -> Path:
        import torch

        path = run_dir / name
        data = torch.load(path, weights_only=True)
        change(data)
        torch.save(data, path)
        return path

    return edit


EVAL_CASES: dict[str, tuple[Callable[[Path], Path], str]] = {
    "config null": (
        edit_model(lambda d: d.__setitem__("config", None)),
        ": not a valid dqfd model (config is not an object (got NoneType))",
    ),
    "no config": (edit_model(lambda d: d.pop("config")), ": not a complete dqfd model ('config'"),
    "no online": (edit_model(lambda d: d.pop("online")), ": not a complete dqfd model ('online'"),
    "settings frame_skip 0": (
        edit_model(lambda d: d.__setitem__("settings", d["settings"].replace(
            '"frame_skip": 4', '"frame_skip": 0'))),  # fmt: skip
        ": not a valid dqfd model (frame_skip: 0 is not in 1..1000)",
    ),
}


@pytest.mark.parametrize("case", list(EVAL_CASES))
def test_eval_of_a_broken_model_gets_one_line(case: str, cartpole_run: Path, tmp_path) -> None:
    edit, words = EVAL_CASES[case]
    run_dir = tmp_path / "run"
    shutil.copytree(cartpole_run, run_dir)
    broken = edit(run_dir)
    result = run("eval", str(run_dir), "--episodes", "1", "--max-steps", "5")
    assert result.exit_code == 1
    lines = error_lines(result)
    assert len(lines) == 1 and lines[0].startswith(f"Error: {broken}{words}"), result.output


# --- 4. files that cannot be opened or read: --json, the global heap, the superblock ------------
def unopenable(tmp_path: Path, honest: Path) -> dict[str, Path]:
    """Paths inspect cannot open, each a different way."""
    (tmp_path / "empty.h5").write_bytes(b"")
    (tmp_path / "text.h5").write_text("not a demo file\n")
    (tmp_path / "folder.h5").mkdir()
    cut = honest.read_bytes()
    (tmp_path / "cut.h5").write_bytes(cut[: len(cut) // 3])
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = np.zeros(3)
    names = ("missing.h5", "empty.h5", "text.h5", "folder.h5", "cut.h5", "other.h5")
    return {name: tmp_path / name for name in names}


def test_inspect_json_of_a_file_it_cannot_open_prints_one_json_object(honest, tmp_path) -> None:
    """Was: nothing on stdout (a `| jq` pipeline saw an empty document). Now one JSON object
    with ok false and the error (the same line as on stderr), and exit 1."""
    for name, path in unopenable(tmp_path, honest).items():
        result = CliRunner().invoke(main, ["inspect", "--json", str(path)])
        assert result.exit_code == 1 and "Traceback" not in result.output, name
        doc = json.loads(result.stdout)
        errors = result.stderr.splitlines()
        assert len(errors) == 1 and errors[0].startswith(f"Error: {path}: "), (name, errors)
        assert doc["ok"] is False and doc["file"] == str(path)
        assert doc["error"] == errors[0].removeprefix("Error: ")
        assert doc["validation"]["ok"] is False
        assert [p["message"] for p in doc["validation"]["problems"]] == [doc["error"]]


def global_heaps(path: Path) -> list[int]:
    """The offsets of the global heap collections (GCOL) of a file: the root's comes first,
    then one per episode (they hold the episode's text attributes)."""
    data = path.read_bytes()
    found, at = [], data.find(b"GCOL")
    while at >= 0:
        found.append(at)
        at = data.find(b"GCOL", at + 1)
    return found


@pytest.mark.parametrize("offset", [0, 4, 8, 16, 24])  # signature, version, size, object header
def test_a_damaged_global_heap_names_the_episode_and_the_report_goes_on(
    offset: int, honest: Path, tmp_path: Path
) -> None:
    """Was `Error: Can't synchronously read data (bad global heap collection signature)`: no
    file, no episode, and no report at all. Now each unreadable attribute of that episode is
    named, and the other episodes are listed and checked."""
    heaps = global_heaps(honest)
    assert len(heaps) == 4  # the root's, then episodes 0, 1, 2
    path = tmp_path / "heap.h5"
    data = bytearray(honest.read_bytes())
    data[heaps[2] + offset] ^= 0xFF  # episode_1's
    path.write_bytes(bytes(data))
    quick = run("inspect", str(path), "--quick")  # version 4: from the index, which is intact
    assert quick.exit_code == 0 and "the groups' attributes" in " ".join(quick.stdout.split())
    for full in ([],):  # every group read
        result = run("inspect", str(path), *full)
        assert result.exit_code == 1
        lines = error_lines(result)
        assert lines and all(line.startswith(f"Error: {path}: episode_1: ") for line in lines)
        assert any("cannot be read (damaged file: " in line for line in lines), lines
        assert "attribute missing" not in result.output
        shown = [row.split()[0] for row in result.stdout.splitlines() if "policy:test" in row]
        assert shown == ["0", "1", "2"], result.stdout  # the others are still reported
        assert "no" in [r.split()[-1] for r in result.stdout.splitlines() if r.startswith(" 1 ")]
    result = run("train", "--no-verdict",
                 "--demos", str(path), "--out", str(tmp_path / "run"), "--quiet")
    assert result.exit_code == 1 and error_lines(result)[0].startswith(f"Error: {path}: ")


SUPERBLOCK = [0, 3, 7, 8, 9, 10, 12, 13, 14, 16, 18, 24, 25, 40, 44, 48, 56, 64, 68, 72, 80, 84]


def test_superblock_damage_at_any_offset_is_named_in_one_line(honest, tmp_path) -> None:
    """A byte flipped in the superblock (version 0: signature, versions, sizes, B-tree K,
    addresses, the root's symbol table entry). Where HDF5 cannot read the file, inspect, --json
    and train each say so in one line naming the file (a base address that moves every episode
    names each episode, on a line of its own), exit 1, and change nothing. Where it reads it
    (bytes it does not use, as the leaf K at 16: a version 0 superblock has no checksum), every
    episode must still read back whole: full inspect, digests and all, passes."""
    path = tmp_path / "sb.h5"
    refused = 0
    for offset in SUPERBLOCK:
        data = bytearray(honest.read_bytes())
        data[offset] ^= 0xFF
        path.write_bytes(bytes(data))
        before = sha256(path)
        if run("inspect", str(path)).exit_code == 0:  # unused byte: content proven intact
            continue
        refused += 1
        train = ["train", "--no-verdict",
                 "--demos", str(path), "--out", str(tmp_path / "r"), "--quiet"]
        for args in (["inspect", "--quick", str(path)], ["inspect", "--json", str(path)], train):
            result = run(*args)
            assert result.exit_code == 1, (offset, args, result.output)
            lines = error_lines(result)
            assert lines and all(line.startswith(f"Error: {path}: ") for line in lines), (
                offset, lines,
            )  # fmt: skip
            assert len(lines) == 1 or all(": episode_" in line for line in lines), lines
        assert sha256(path) == before and not (tmp_path / "r").exists()
    assert refused >= len(SUPERBLOCK) // 2


# --- 5. --threads auto ---------------------------------------------------------------------------
def threads_used(
    monkeypatch,
    *flags: str,
    cores: set[int] | None = None,
    load: float | None = 0.0,
    total: int = 4,
) -> tuple[int, Result]:
    """The torch threads `dqfd train FLAGS` trains with (the training itself replaced)."""
    import torch

    import dqfd.train
    from dqfd.train import TrainResult

    seen: list[int] = []

    def fake_train(cfg, out, demos, **kw) -> TrainResult:
        seen.append(torch.get_num_threads())
        return TrainResult(Path(out), 0, 0, 0, False, [])

    monkeypatch.setattr(dqfd.train, "train", fake_train)
    if cores is not None:
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid: cores)
    if load is not None:
        monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
        monkeypatch.setattr(os, "cpu_count", lambda: total)
    result = run("train", "--game", "CartPole-v1", "--preset", "pdd-dqn", "--quiet", *flags)
    return (seen[0] if seen else 0), result


def test_threads_default_to_auto_the_cores_this_process_may_use(monkeypatch) -> None:
    """auto: the cores of the process's affinity on an idle machine; fewer when the load
    average shows other processes using them."""
    n, result = threads_used(monkeypatch, cores={0, 1, 2})  # 3 of the machine's 4, idle
    assert result.exit_code == 0 and n == 3, result.output
    n, result = threads_used(monkeypatch, "--threads", "auto", cores={0})  # pinned to one core
    assert result.exit_code == 0 and n == 1
    n, result = threads_used(monkeypatch, cores={0, 1}, load=1.0, total=2)  # one core busy
    assert result.exit_code == 0 and n == 1 and result.stderr == ""
    n, result = threads_used(monkeypatch, cores={0, 1}, load=9.0, total=2)  # overloaded
    assert result.exit_code == 0 and n == 1
    n, result = threads_used(monkeypatch, cores={0, 1, 2, 3}, load=2.0, total=4)  # half busy
    assert result.exit_code == 0 and n == 2
    n, result = threads_used(monkeypatch, "--threads", "2", cores={0, 1}, load=9.0, total=2)
    assert result.exit_code == 0 and n == 2  # asked for: given (bounded by the cores only)
    n, result = threads_used(monkeypatch, "--threads", "1")  # as the experiment runner uses
    assert result.exit_code == 0 and n == 1


@pytest.mark.parametrize(
    "value, words",
    [
        ("2", "2 is more than the 1 CPU core this process may use"),
        ("0", "0 is not 'auto' or a number of threads >= 1"),
        ("many", "'many' is not 'auto' or a whole number of threads"),
    ],
)
def test_threads_beyond_the_usable_cores_are_refused_naming_the_flag(
    value: str, words: str, monkeypatch
) -> None:
    n, result = threads_used(monkeypatch, "--threads", value, cores={3})
    assert result.exit_code == 2 and n == 0
    assert error_lines(result) == [f"Error: Invalid value for '--threads': {words}"]
