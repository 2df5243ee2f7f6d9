"""Training loop, run directory, checkpoints and resume, evaluation, and the CLI commands."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import rows, write_demos

from cli import main
from datasets.env import settings_for
from datasets.episode import rollout
from dqfd.config import PRESETS, Config, preset
from dqfd.evaluate import evaluate, load_policy
from dqfd.train import resume, train

TINY = dict(pretrain_updates=40, steps=120, target_update=25, log_every=10, lr=1e-3,
            checkpoint_every=0, mlp_hidden=32)  # fmt: skip


@pytest.fixture(scope="module")
def cartpole_demos(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "cartpole.h5"
    return write_demos(path, "CartPole-v1", 3, max_steps=150, scripted="cartpole")


def weights(run: Path) -> dict[str, torch.Tensor]:
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    return {**{f"o.{k}": v for k, v in ck["agent"]["online"].items()},
            **{f"t.{k}": v for k, v in ck["agent"]["target"].items()}}  # fmt: skip


def interrupt_when(cond):
    fired = []

    def hook(tr):
        if not fired and cond(tr):
            fired.append((tr.updates, tr.steps, len(tr.ep_actions)))
            signal.raise_signal(signal.SIGINT)

    hook.fired = fired
    return hook


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_interrupted_and_resumed_equals_uninterrupted(precision, cartpole_demos, tmp_path):
    cfg = preset("dqfd", precision=precision, **TINY)
    full = train(cfg, tmp_path / "full", cartpole_demos, progress=False)
    assert (full.updates, full.steps, full.interrupted) == (40 + 120, 120, False)

    # Ctrl-C in pre-training, then again mid-episode during interaction
    h1 = interrupt_when(lambda tr: tr.updates == 17)
    part = train(cfg, tmp_path / "cut", cartpole_demos, progress=False, hook=h1)
    assert part.interrupted and (part.updates, part.steps) == (17, 0)
    h2 = interrupt_when(lambda tr: tr.steps >= 50 and tr.ep_actions)
    part2 = resume(tmp_path / "cut", progress=False, hook=h2)
    assert part2.interrupted and h2.fired[0][2] > 0  # stopped inside a running episode
    last = resume(tmp_path / "cut", progress=False)
    assert not last.interrupted and (last.updates, last.steps) == (full.updates, full.steps)

    a, b = weights(tmp_path / "full"), weights(tmp_path / "cut")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert last.returns == full.returns
    skip = {"updates_per_s", "steps_per_s"}
    strip = lambda rs: [{k: v for k, v in r.items() if k not in skip} for r in rs]  # noqa: E731
    assert strip(rows(tmp_path / "cut" / "metrics.csv")) == strip(
        rows(tmp_path / "full" / "metrics.csv")
    )
    assert rows(tmp_path / "cut" / "episodes.csv") == rows(tmp_path / "full" / "episodes.csv")


def test_resume_can_extend_steps_and_beta_goes_on_from_where_it_was(cartpole_demos, tmp_path):
    cfg = preset("dqfd", **TINY)  # 40 pre-training updates + 120 steps = 160 updates
    run = tmp_path / "run"
    cut = train(
        cfg, run, cartpole_demos, progress=False, hook=interrupt_when(lambda tr: tr.updates == 100)
    )
    assert cut.interrupted and cut.updates == 100
    with pytest.raises(ValueError, match="can change only steps"):
        resume(run, progress=False, changes={"lr": 0.5})
    with pytest.raises(ValueError, match="--steps 30 is below the 60 steps"):
        resume(run, progress=False, changes={"steps": 30})
    done = resume(run, progress=False, changes={"steps": 200})
    assert not done.interrupted and (done.updates, done.steps) == (240, 200)
    beta = {int(r["update"]): float(r["beta"]) for r in rows(run / "metrics.csv")}
    b100 = 0.6 + 0.4 * 100 / 160  # where the first schedule had got to
    for u in (10, 50, 100):
        assert beta[u] == pytest.approx(0.6 + 0.4 * u / 160)
    for u in (110, 170, 240):  # then linear from b100 to 1 at the new end
        assert beta[u] == pytest.approx(b100 + (1 - b100) * (u - 100) / 140)
    meta = json.loads((run / "config.json").read_text())
    assert meta["config"]["steps"] == 200
    assert meta["resumed_with"] == [{"update": 100, "step": 60, "steps": 200}]
    assert torch.load(run / "checkpoint.pt", weights_only=True)["config"]["steps"] == 200
    again = resume(run, progress=False)  # finished: nothing more to do
    assert (again.updates, again.steps) == (240, 200)


def test_an_extension_survives_a_crash_before_its_first_checkpoint(cartpole_demos, tmp_path):
    run = tmp_path / "run"
    train(preset("dqfd", **TINY), run, cartpole_demos, progress=False,
          hook=interrupt_when(lambda tr: tr.updates == 100))  # fmt: skip

    def crash(tr):
        raise RuntimeError("power cut")

    with pytest.raises(RuntimeError, match="power cut"):
        resume(run, progress=False, hook=crash, changes={"steps": 200})
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    assert ck["config"]["steps"] == 120 and ck["agent"]["updates"] == 100  # nothing saved
    assert json.loads((run / "config.json").read_text())["config"]["steps"] == 200
    done = resume(run, progress=False)  # the recorded extension still applies
    assert (done.updates, done.steps) == (240, 200)
    beta = {int(r["update"]): float(r["beta"]) for r in rows(run / "metrics.csv")}
    b100 = 0.6 + 0.4 * 100 / 160
    assert beta[170] == pytest.approx(b100 + (1 - b100) * 70 / 140)


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc")
def test_a_resumed_run_does_not_keep_the_old_checkpoint_mapped(cartpole_demos, tmp_path):
    run = tmp_path / "run"
    train(preset("dqfd", **TINY), run, cartpole_demos, progress=False,
          hook=interrupt_when(lambda tr: tr.updates == 30))  # fmt: skip
    seen = []

    def hook(tr):  # the checkpoint is read memory-mapped; the mapping must be gone by now
        if not seen:
            seen.append("checkpoint.pt" in Path("/proc/self/maps").read_text())

    resume(run, progress=False, hook=hook)
    assert seen == [False]


def test_run_directory_contents(cartpole_demos, tmp_path):
    cfg = preset("dqfd", **TINY)
    r = train(cfg, tmp_path / "run", cartpole_demos, progress=False, preset="dqfd")
    run = tmp_path / "run"
    for name in ("config.json", "metrics.csv", "episodes.csv", "checkpoint.pt", "model.pt"):
        assert (run / name).stat().st_size > 0, name
    assert (run / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any(p.name.startswith("events.out.tfevents") for p in (run / "tb").iterdir())
    meta = json.loads((run / "config.json").read_text())
    chosen = meta["precision"]["chosen"]  # `auto` is saved as what it chose
    assert Config.from_dict(meta["config"]) == cfg.replace(precision=chosen)
    assert meta["preset"] == "dqfd" and meta["precision"]["requested"] == "auto"
    m = rows(run / "metrics.csv")
    assert [int(x["update"]) for x in m] == list(range(10, 161, 10))
    assert {x["phase"] for x in m[:4]} == {"pretrain"} and m[4]["phase"] == "interact"
    total = cfg.pretrain_updates + cfg.steps
    for x in m:  # beta annealed linearly from beta0 to 1 over all updates
        assert float(x["beta"]) == pytest.approx(0.6 + 0.4 * int(x["update"]) / total, abs=1e-5)
    for x in m[:4]:  # pre-training samples demos only
        assert float(x["demo_share"]) == 1.0 and float(x["upsample_ratio"]) == 1.0
    for x in m[4:]:
        ratio = float(x["demo_share"]) / float(x["demo_fraction"])
        assert float(x["upsample_ratio"]) == pytest.approx(ratio, rel=1e-4)
        assert float(x["demo_fraction"]) < 1.0
    eps = rows(run / "episodes.csv")
    # returns in game points: CartPole pays 1 per step (log-scaled would be 0.69 per step)
    assert all(float(e["return"]) == float(e["length"]) for e in eps)
    assert [float(e["return"]) for e in eps] == r.returns


def test_refuses_existing_run_and_missing_demos(cartpole_demos, tmp_path):
    cfg = preset("dqfd", **TINY)
    train(cfg.replace(pretrain_updates=2, steps=0), tmp_path / "r", cartpole_demos, progress=False)
    with pytest.raises(ValueError, match="already holds a run"):
        train(cfg, tmp_path / "r", cartpole_demos, progress=False)
    with pytest.raises(ValueError, match="needs demos"):
        train(cfg, tmp_path / "r2", None, progress=False)
    with pytest.raises(ValueError, match="--game breakout conflicts with .*CartPole-v1"):
        train(cfg.replace(game="breakout"), tmp_path / "r3", cartpole_demos, progress=False)
    assert not (tmp_path / "r3").exists()
    with pytest.raises(ValueError, match="no checkpoint"):
        (tmp_path / "empty").mkdir()
        (tmp_path / "empty" / "config.json").write_text("{}")
        resume(tmp_path / "empty", progress=False)


def test_invalid_demo_file_is_refused_before_anything_is_written(cartpole_demos, tmp_path):
    import hashlib

    import h5py

    bad = tmp_path / "nan.h5"
    bad.write_bytes(cartpole_demos.read_bytes())
    with h5py.File(bad, "a") as f:
        f["episode_1/rewards"][3] = np.nan
    digest = hashlib.sha256(bad.read_bytes()).hexdigest()
    out = tmp_path / "run"
    result = CliRunner().invoke(
        main, ["train", "--no-verdict",
               "--demos", str(bad), "--out", str(out), "--steps", "1", "--quiet"]
    )
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output
    assert str(bad) in lines[0] and "episode_1: rewards" in lines[0] and "NaN" in lines[0]
    assert not out.exists()
    assert hashlib.sha256(bad.read_bytes()).hexdigest() == digest


def test_pdd_dqn_runs_without_demos(tmp_path):
    cfg = preset("pdd-dqn", **{**TINY, "steps": 80, "game": "CartPole-v1", "pretrain_updates": 0})
    with pytest.raises(ValueError, match="pre-training needs demos"):
        train(cfg.replace(pretrain_updates=5), tmp_path / "bad", None, progress=False)
    assert not (tmp_path / "bad").exists()
    r = train(cfg, tmp_path / "pdd", None, progress=False)
    assert (tmp_path / "pdd" / "episodes.csv").read_text().startswith("episode,step,update")
    # learning starts once a batch of 32 transitions is sampleable (complete n-step targets)
    assert r.steps == 80 and 0 < r.updates <= 80 - 32 + 1
    m = rows(tmp_path / "pdd" / "metrics.csv")
    assert all(float(x["demo_share"]) == 0.0 for x in m)


def test_atari_frames_train_and_evaluate(atari_demos, tmp_path):
    cfg = preset("dqfd", pretrain_updates=6, steps=10, batch_size=8, log_every=2,
                 checkpoint_every=0, replay_capacity=1000)  # fmt: skip
    r = train(cfg, tmp_path / "atari", atari_demos, progress=False)
    assert (r.updates, r.steps) == (16, 10)
    # the buffer is saved as tensors, byte for byte: pickled arrays took 1.5x the disk and
    # several copies of the buffer in memory
    path = tmp_path / "atari" / "checkpoint.pt"
    ck = torch.load(path, weights_only=True)
    arrays = {k: v for k, v in ck["replay"].items() if isinstance(v, torch.Tensor | np.ndarray)}
    assert arrays and all(isinstance(v, torch.Tensor) for v in arrays.values())
    assert ck["replay"]["frames"].shape[1:] == (84, 84)

    def tensor_bytes(x) -> int:
        if isinstance(x, torch.Tensor):
            return x.numel() * x.element_size()
        if isinstance(x, dict):
            return sum(tensor_bytes(v) for v in x.values())
        return sum(tensor_bytes(v) for v in x) if isinstance(x, list | tuple) else 0

    assert path.stat().st_size < tensor_bytes(ck) + 200_000  # nothing big outside tensors
    res = evaluate(tmp_path / "atari", episodes=1, max_steps=20)
    assert len(res.scores) == 1 and res.best == res.mean


def test_evaluate_and_load_policy(cartpole_demos, tmp_path):
    cfg = preset("dqfd", **{**TINY, "steps": 0, "pretrain_updates": 300})
    train(cfg, tmp_path / "run", cartpole_demos, progress=False)
    video = tmp_path / "ep.gif"
    res = evaluate(tmp_path / "run" / "model.pt", episodes=3, video=video, max_steps=120)
    assert len(res.scores) == 3
    assert res.mean == pytest.approx(np.mean(res.scores)) and res.best == max(res.scores)
    assert res.std == pytest.approx(np.std(res.scores))
    assert video.read_bytes()[:3] == b"GIF"
    import imageio.v3 as iio

    frames = iio.imread(video, index=None)  # identical consecutive screens are merged
    assert frames.shape[0] > 10 and frames.shape[-1] == 3
    # the same numbers from the full checkpoint
    again = evaluate(tmp_path / "run" / "checkpoint.pt", episodes=3, max_steps=120)
    assert again.scores == res.scores
    s = settings_for("CartPole-v1")
    policy = load_policy(tmp_path / "run", s)
    ep = rollout(s, policy, seed=123, source="policy:test", max_steps=50)
    assert ep.length > 0
    with pytest.raises(ValueError, match="trained on other settings .game: 'CartPole-v1'"):
        load_policy(tmp_path / "run", settings_for("MountainCar-v0"))
    load_policy(tmp_path / "run", settings_for("CartPole-v1", max_episode_frames=100))


def test_cli_train_resume_conflicts_and_eval(cartpole_demos, tmp_path):
    runner = CliRunner()
    out = tmp_path / "run"
    args = ["train", "--no-verdict",
            "--demos", str(cartpole_demos), "--out", str(out), "--quiet", "--device",
            "cpu", "--pretrain-updates", "5", "--steps", "20", "--mlp-hidden", "16"]  # fmt: skip
    res = runner.invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "done: 25 updates, 20 steps" in res.output
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["pretrain_updates"] == 5 and cfg["mlp_hidden"] == 16 and cfg["n_step"] == 10

    res = runner.invoke(main, ["train", "--no-verdict", "--resume", str(out), "--preset", "rbs"])
    assert res.exit_code == 1 and "--preset rbs differs from the run's preset dqfd" in res.output
    assert "Traceback" not in res.output
    res = runner.invoke(main, ["train", "--no-verdict", "--resume", str(out), "--lr", "0.5"])
    assert res.exit_code == 1 and "--lr 0.5 differs" in res.output
    res = runner.invoke(main, ["train", "--no-verdict", "--resume", str(out), "--steps", "10"])
    assert res.exit_code == 1 and "--steps 10 is below the 20 steps" in res.output
    res = runner.invoke(main, ["train", "--no-verdict",
                               "--resume", str(out), "--steps", "30", "--quiet"])
    assert res.exit_code == 0 and "done: 35 updates, 30 steps" in res.output, res.output
    res = runner.invoke(main, ["train", "--preset", "her", "--out", str(tmp_path / "x")])
    assert res.exit_code == 1 and "preset her needs demos" in res.output
    res = runner.invoke(
        main, ["train", "--no-verdict",
               "--demos", str(tmp_path / "nope.h5"), "--out", str(tmp_path / "y")]
    )
    assert res.exit_code == 1 and "nope.h5" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "y").exists()
    res = runner.invoke(main, args)
    assert res.exit_code == 1 and "already holds a run" in res.output

    res = runner.invoke(
        main, ["eval", str(out), "--episodes", "2", "--max-steps", "30", "--device", "cpu"]
    )
    assert res.exit_code == 0, res.output
    assert "2 episodes, mean" in res.output and "best" in res.output
    res = runner.invoke(main, ["eval", str(tmp_path / "missing")])
    assert res.exit_code == 1 and "no such model" in res.output


@pytest.mark.parametrize("name", list(PRESETS))
def test_every_preset_runs(name, cartpole_demos, tmp_path):
    over = dict(TINY, pretrain_updates=10, steps=80, replay_capacity=150, game="CartPole-v1")
    if preset(name).pretrain_updates == 0:
        over["pretrain_updates"] = 0
    cfg = preset(name, **over)
    if name == "imitation":
        cfg = cfg.replace(steps=0)
    r = train(cfg, tmp_path / name, cartpole_demos if cfg.use_demos else None, progress=False)
    assert r.steps == cfg.steps and not r.interrupted
    m = [x for x in rows(tmp_path / name / "metrics.csv") if x["phase"] == "interact"]
    if name == "her":  # exactly 8 of every 32 samples are demos
        assert m and all(float(x["demo_share"]) == 0.25 for x in m)
    if name == "pdd-dqn":
        assert all(float(x["demo_share"]) == 0.0 for x in m)
    if name == "imitation":
        assert r.updates == 10 and r.steps == 0
    if name == "rbs":  # 450 demo transitions in a 150-slot ring: agent data replaced them
        assert float(m[-1]["demo_fraction"]) < 0.5
    if name in ("dqfd", "adet", "dqfd-no-supervised", "dqfd-no-nstep"):
        assert r.updates == 10 + 80  # one update per step once the buffer holds demos


def test_ctrl_c_in_the_cli_writes_checkpoint_and_exits_130(cartpole_demos, tmp_path):
    import os
    import subprocess
    import sys
    import time

    from dqfd.train import read_checkpoint

    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "run"
    cmd = [sys.executable, str(repo / "cli.py"), "train", "--no-verdict",
                                                 "--demos", str(cartpole_demos),
           "--out", str(out), "--quiet", "--device", "cpu", "--pretrain-updates", "100000",
           "--steps", "0", "--log-every", "20", "--mlp-hidden", "16"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    deadline = time.monotonic() + 90
    metrics = out / "metrics.csv"
    while time.monotonic() < deadline:  # wait for the first row after the header
        if metrics.exists() and len(metrics.read_text().splitlines()) >= 2:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=90)
    assert proc.returncode == 130, stderr.decode()  # as shells expect of Ctrl-C, after saving
    assert b"interrupted:" in stdout and b"Traceback" not in stderr
    assert "checkpoint of update" in stderr.decode() and str(out) in stderr.decode()
    ck = read_checkpoint(out / "checkpoint.pt")
    assert 20 <= ck["agent"]["updates"] < 100000
    assert (out / "model.pt").exists() and (out / "curve.png").exists()


def test_one_reward_scale_in_the_buffer(cartpole_demos, tmp_path):
    """Demo and agent rewards are both log-scaled (CartPole pays 1: log(2) each)."""
    seen = {}

    def hook(tr):
        if tr.steps == 60 and not seen:
            b = tr.replay.sample(256, 1.0)
            seen["demo"] = set(b.rewards[b.is_demo].tolist())
            seen["agent"] = set(b.rewards[~b.is_demo].tolist())

    cfg = preset("dqfd", **{**TINY, "steps": 61})
    train(cfg, tmp_path / "r", cartpole_demos, progress=False, hook=hook)
    assert seen["demo"] == seen["agent"] == {float(np.float32(np.log(2.0)))}


def test_device_choice():
    from dqfd.device import resolve_device

    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="unknown device 'tpu'"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU"):
            resolve_device("cuda")


def test_checkpoint_benchmark_runs_and_tensors_are_the_size_of_the_buffer(capsys):
    from benchmarks import bench_checkpoint as bench

    assert bench.main(["--transitions", "3000"]) == 0
    out = capsys.readouterr().out
    ratios = [float(line.split(" | ")[3]) for line in out.splitlines() if "| tensors" in line]
    assert len(ratios) == 1 and 0.98 < ratios[0] < 1.05  # file / buffer
    assert "headline: saving as tensors takes" in out


def test_resume_refuses_a_damaged_or_foreign_checkpoint_in_one_line(cartpole_demos, tmp_path):
    import hashlib

    run = tmp_path / "run"
    train(preset("dqfd", **TINY), run, cartpole_demos, progress=False)
    ck = run / "checkpoint.pt"
    whole = ck.read_bytes()
    for damage, message in [
        (whole[: len(whole) // 2], "not a readable checkpoint"),  # cut mid-write
        (b"not a torch file at all", "not a readable checkpoint"),
    ]:
        ck.write_bytes(damage)
        digest = hashlib.sha256(damage).hexdigest()
        res = CliRunner().invoke(main, ["train", "--no-verdict", "--resume", str(run), "--quiet"])
        assert res.exit_code == 1 and message in res.output and "Traceback" not in res.output
        assert len(res.output.strip().splitlines()) == 1
        assert hashlib.sha256(ck.read_bytes()).hexdigest() == digest  # left as it was
    torch.save({"format": "something-else"}, ck)
    with pytest.raises(ValueError, match="not a dqfd training checkpoint"):
        resume(run, progress=False)


def test_every_loss_term_reaches_metrics_csv_and_tensorboard(cartpole_demos, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from dqfd.loss import LOSS_TERMS

    train(preset("dqfd", **TINY), tmp_path / "r", cartpole_demos, progress=False)
    last = rows(tmp_path / "r" / "metrics.csv")[-1]
    for term in LOSS_TERMS:  # each term is logged and each is at work in a DQfD run
        assert float(last[f"loss_{term}"]) > 0, term
    acc = EventAccumulator(str(tmp_path / "r" / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {f"train/loss_{t}" for t in LOSS_TERMS} <= tags, tags
