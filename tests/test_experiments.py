"""The experiment runner and its analysis: a tiny sweep end to end, and the statistics by hand."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dqfd.machine import cpu_model
from experiments import analyze, run
from experiments.analyze import Run, catch_up, curve, window_mean
from experiments.stats import mean_ci


def _run(steps: list[int], returns: list[float], done_steps: int = 1000) -> Run:
    return Run("x", 0, np.array(steps), np.array(returns, dtype=float), np.array([]),
               np.array([]), {"steps": done_steps, "episodes": len(steps)})  # fmt: skip


def test_curve_is_the_mean_of_the_last_k_episodes_finished_by_each_step() -> None:
    r = _run([100, 200, 300, 400], [1.0, 2.0, 3.0, 10.0])
    got = curve(r, np.array([50, 100, 250, 300, 399, 400, 1000]), k=2)
    assert np.isnan(got[0])  # no episode finished yet
    assert got[1:].tolist() == [1.0, 1.5, 2.5, 2.5, 6.5, 6.5]


def test_window_mean_and_catch_up() -> None:
    r = _run([100, 200, 300, 400], [1.0, 2.0, 3.0, 10.0])
    assert window_mean(r, 0, 200) == 1.5
    assert window_mean(r, 200, 400) == 6.5
    assert math.isnan(window_mean(r, 400, 1000))
    grid = np.array([10, 20, 30, 40])
    base = np.array([5.0, 5.0, 6.0, 6.0])
    assert catch_up(base, np.array([np.nan, 4.0, 6.0, 7.0]), grid) == 30
    assert catch_up(base, np.array([5.0, 4.0, 6.0, 7.0]), grid) == 30  # a tie before the lead
    assert catch_up(base, np.array([1.0, 2.0, 3.0, 4.0]), grid) == "never within budget"
    assert catch_up(base, base + 1, grid) == "never behind"


def test_mean_ci_is_the_student_t_interval() -> None:
    m, h = mean_ci([1.0, 2.0, 3.0])  # sd 1, n 3: t(0.975, 2) = 4.303
    assert m == 2.0 and h == pytest.approx(4.303 / math.sqrt(3))
    m, h = mean_ci([4.0, float("nan")])  # nan dropped: one value, no interval
    assert m == 4.0 and math.isnan(h)


def test_bad_testbed_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert run.main(["no-such-testbed"]) == 1
    assert "no such testbed config" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "bad", "unknown_field": 1}))
    assert run.main([str(bad)]) == 1
    assert "not a valid testbed config" in capsys.readouterr().err


def _write_demos(path: Path, episodes: int = 2) -> None:
    from conftest import write_demos

    write_demos(path, "MountainCar-v0", episodes, max_steps=None, scripted="mountaincar")


def _in_process(jobs: list[run.Job], parallel: int) -> int:
    """`run.execute` without subprocesses (a subprocess pays torch's import each time)."""
    from experiments.job import run_job

    for j in jobs:
        j.out.parent.mkdir(parents=True, exist_ok=True)
        run_job(j.out, j.spec())
    return 0


def test_tiny_sweep_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    torch.set_num_threads(1)
    _write_demos(tmp_path / "mc.h5")
    cfg = {
        "name": "tiny",
        "title": "MountainCar tiny",
        "game": "MountainCar-v0",
        "demos": str(tmp_path / "mc.h5"),
        "record": [],
        "presets": ["dqfd", "pdd-dqn", "imitation", "dqfd-r0.5"],
        "seeds": [0],
        "overrides": {"pretrain_updates": 30, "steps": 400, "target_update": 50,
                      "replay_capacity": 1000, "checkpoint_every": 0, "log_every": 50},
        # the same updates over twice the steps: not drawn on the others' step axis
        "variants": {"dqfd-r0.5": {"preset": "dqfd", "updates_per_step": 0.5, "steps": 800}},
        "eval_episodes": 1,
        "eval_max_steps": 50,
        "first_steps": 200,
    }  # fmt: skip
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(cfg))
    root, results = tmp_path / "runs", tmp_path / "results"
    monkeypatch.setattr(run, "execute", _in_process)
    assert run.main([str(path), "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert "4 runs to do" in out and "all runs done" in out
    assert json.loads((root / "tiny" / "random.json").read_text())["mean"] == -50.0
    for p in cfg["presets"]:
        d = root / "tiny" / f"{p}-s0"
        done = json.loads((d / "done.json").read_text())
        assert done["preset"] == p and len(done["eval_scores"]) == 1
        assert done["steps"] == {"imitation": 0, "dqfd-r0.5": 800}.get(p, 400)
        # the shared budget applies, but what defines a preset wins
        c = json.loads((d / "config.json").read_text())["config"]
        assert c["pretrain_updates"] == {"pdd-dqn": 0}.get(p, 30)
        assert c["use_demos"] == (p != "pdd-dqn") and c["target_update"] == 50
    # a finished sweep is kept: nothing to run again
    assert run.main([str(path), "--root", str(root)]) == 0
    assert "0 runs to do" in capsys.readouterr().out

    text = analyze.analyze(run.load_testbed(str(path)), root, results)
    assert (results / "tiny_curves.png").stat().st_size > 1000
    assert (results / "tiny_upsample.png").exists()
    rows = {line.split("|")[1].strip(): line for line in text.splitlines()
            if line.startswith("| ") and "---" not in line}  # fmt: skip
    assert set(cfg["presets"]) - set(rows) == {"dqfd-r0.5"}  # left to cpu_hour, and said so
    assert "Left out of this page: dqfd-r0.5 (800 steps)" in text
    assert "400 environment steps with one update each" in text
    assert "no interaction" in rows["imitation"]
    # MountainCar pays -1 a step and an episode lasts 200 steps: 2 episodes in 400 steps
    assert rows["pdd-dqn"].split("|")[6].strip() == "2"
    assert rows["pdd-dqn"].split("|")[3].strip() == "-200.0"  # first 200 steps: one episode
    assert "step 400" in text  # the up-sample table reaches the end of the budget

    # the machine named is the one each run recorded, not the one the analysis runs on
    meta = json.loads((root / "tiny" / "dqfd-s0" / "config.json").read_text())
    assert meta["cpu"] == cpu_model() and meta["torch_threads"] == 1
    meta["cpu"] = "Elsewhere CPU 9000"
    (root / "tiny" / "dqfd-s0" / "config.json").write_text(json.dumps(meta))
    text = analyze.analyze(run.load_testbed(str(path)), root, results)
    machine = next(line for line in text.splitlines() if line.startswith("Machine: "))
    assert "(Elsewhere CPU 9000)" in machine and f"({cpu_model()})" in machine


def test_a_long_figure_title_is_wrapped_not_cut() -> None:
    title = "Breakout (Atari), the simulated person's 20 minutes, an afternoon's budget"
    tb = run.Testbed("t", title, "breakout", "x.h5", [], ["dqfd"], [0])
    text = tb.figure_title("greedy evaluation against the demonstrator")
    lines = text.splitlines()
    assert len(lines) == 2 and max(map(len, lines)) <= 70
    assert " ".join(lines) == f"{title}: greedy evaluation against the demonstrator"
    assert run.Testbed("t", "Pong", "pong", "x.h5", [], ["dqfd"], [0]).figure_title() == "Pong"


def test_execute_runs_in_parallel_and_reports_failures(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    tb = run.Testbed("t", "t", "MountainCar-v0", "x.h5", [], ["a", "b", "c"], [0])
    jobs = [run.Job(tb, p, 0, tmp_path / "t" / f"{p}-s0") for p in tb.presets]
    (jobs[0].out).mkdir(parents=True)
    (jobs[0].out / "stale").write_text("left by an interrupted run")
    script = (
        "import json, sys, pathlib, time; out = pathlib.Path(sys.argv[1]); "
        "out.mkdir(parents=True, exist_ok=True); time.sleep(0.3); "
        "sys.exit(3) if out.name.startswith('c') else (out / 'done.json').write_text("
        "json.dumps({'eval_mean': 1.5, 'episodes': 2}))"
    )
    monkeypatch.setattr(run.Job, "command", lambda self: [sys.executable, "-c", script,
                                                          str(self.out)])  # fmt: skip
    assert run.execute(jobs, parallel=2) == 1
    out = capsys.readouterr().out
    assert "done  t a seed 0" in out and "FAILED t c seed 0 (exit 3)" in out
    assert not (jobs[0].out / "stale").exists()  # an interrupted run starts from scratch
    assert (jobs[1].out / "done.json").exists() and (tmp_path / "t" / "c-s0.log").exists()
    assert [j.preset for j in run.plan([tb], tmp_path)] == ["c"]  # only the failed one is left


def test_job_interrupted_by_sigint_resumes_only_a_run_of_its_own_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import os
    import signal

    import dqfd.train
    from experiments.job import RunInterrupted, holds_run_of, run_job

    _write_demos(tmp_path / "mc.h5")
    spec = {"preset": "dqfd", "seed": 0, "game": "MountainCar-v0",
            "demos": str(tmp_path / "mc.h5"), "eval_episodes": 1, "eval_max_steps": 30,
            "overrides": {"pretrain_updates": 20, "steps": 40, "target_update": 10,
                          "replay_capacity": 500, "checkpoint_every": 0,
                          "log_every": 10}}  # fmt: skip
    train, fired = dqfd.train.train, []

    def ctrl_c_at_update_30(trainer: dqfd.train.Trainer) -> None:
        if trainer.updates == 30 and not fired:  # a real SIGINT, into the trainer's handler
            fired.append(True)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(dqfd.train, "train", lambda *a, **k: train(*a, **k,
                                                                   hook=ctrl_c_at_update_30))
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted, match="interrupted at update 30"):
        run_job(out, spec)
    assert (out / "checkpoint.pt").exists() and not (out / "done.json").exists()
    monkeypatch.undo()
    assert holds_run_of(out, spec)
    assert not holds_run_of(out, {**spec, "seed": 1})
    assert not holds_run_of(out, {**spec, "overrides": {**spec["overrides"], "steps": 41}})
    assert not holds_run_of(tmp_path / "nothing", spec)

    done = run_job(out, spec, resume=True)  # continues at update 30
    fresh = run_job(tmp_path / "fresh", spec)
    for k in ("eval_scores", "updates", "steps", "episodes"):
        assert done[k] == fresh[k]
    a, b = (torch.load(d / "model.pt", weights_only=True)["online"]
            for d in (out, tmp_path / "fresh"))  # fmt: skip
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert "resumed_with" not in json.loads((out / "config.json").read_text())


def test_results_index_keeps_every_testbed_in_config_order(tmp_path: Path) -> None:
    from experiments.analyze import write_index

    (tmp_path / "mountaincar.md").write_text("### MountainCar\n")
    (tmp_path / "cartpole.md").write_text("### CartPole\n")
    (tmp_path / "notes.md").write_text("### not a testbed\n")
    write_index(tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert text.index("### CartPole") < text.index("### MountainCar")  # configs/ order
    assert "not a testbed" not in text
    (tmp_path / "cartpole.md").write_text("### CartPole, again\n")  # one testbed re-analyzed
    write_index(tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "### CartPole, again" in text and "### MountainCar" in text


def test_an_interrupted_run_with_a_checkpoint_of_its_config_is_resumed(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    from experiments.job import job_config

    tb = run.Testbed("t", "t", "MountainCar-v0", "x.h5", [], ["dqfd", "imitation"], [0],
                     overrides={"pretrain_updates": 20, "steps": 40})  # fmt: skip
    jobs = [run.Job(tb, p, 0, tmp_path / "t" / f"{p}-s0") for p in tb.presets]
    for j in jobs:  # both were interrupted; only dqfd's checkpoint is of its own config
        j.out.mkdir(parents=True)
        (j.out / "checkpoint.pt").write_bytes(b"x")
        cfg = job_config(j.spec()).replace(seed=1 if j.preset == "imitation" else 0)
        (j.out / "config.json").write_text(json.dumps({"config": cfg.to_dict()}))
    script = ("import json, sys, pathlib; out = pathlib.Path(sys.argv[1]); "
              "out.mkdir(parents=True, exist_ok=True); (out / 'done.json').write_text("
              "json.dumps({'eval_mean': 0.0, 'episodes': 0, 'kept': (out / 'checkpoint.pt')"
              ".exists(), 'resume': json.loads(sys.argv[2])['resume']}))")  # fmt: skip
    monkeypatch.setattr(run.Job, "command", lambda self: [sys.executable, "-c", script,
                                                          str(self.out), json.dumps(self.spec())])
    assert run.execute(jobs, parallel=1) == 0
    out = capsys.readouterr().out
    assert "start t dqfd seed 0 (resuming its checkpoint)" in out
    done = {j.preset: json.loads((j.out / "done.json").read_text()) for j in jobs}
    assert done["dqfd"]["kept"] and done["dqfd"]["resume"]
    assert not done["imitation"]["kept"] and not done["imitation"]["resume"]  # another config


def _versus_testbed(tmp_path: Path, demo_scores: list[float]) -> run.Testbed:
    from synthetic import synthetic_episode, write_synthetic

    eps = [synthetic_episode(5, seed=k, rewards=[s, 0, 0, 0, 0]) for k, s in enumerate(demo_scores)]
    write_synthetic(tmp_path / "demo.h5", eps)
    return run.Testbed("vs", "Game", "breakout", str(tmp_path / "demo.h5"),
                       ["--policy", "human:breakout"], ["dqfd", "imitation"], [0, 1],
                       overrides={"eval_every": 100, "eval_games": 2})  # fmt: skip


def _eval_run(root: Path, name: str, pretrain: int, steps: int, evals: dict[int, list[float]],
              final: list[float]) -> None:
    d = root / "vs" / name
    d.mkdir(parents=True)
    lines = ["position,update,step,game,return,length"]
    for pos, games in evals.items():
        step = max(0, pos - pretrain)
        lines += [f"{pos},{pos},{step},{k},{g},10" for k, g in enumerate(games)]
    (d / "evals.csv").write_text("\n".join(lines) + "\n")
    (d / "done.json").write_text(json.dumps({"updates": pretrain + steps, "steps": steps,
                                             "eval_mean": float(np.mean(final)),
                                             "eval_scores": final}))  # fmt: skip


def test_versus_demonstrator_curves_and_table_by_hand(tmp_path: Path) -> None:
    from experiments import versus_demo as vd

    tb = _versus_testbed(tmp_path, [2.0, 4.0, 9.0])  # worst 2, mean 5, best 9
    root, results = tmp_path / "runs", tmp_path / "results"
    # DQfD: 200 pre-training updates, then 200 steps; seed means 1,6,8 / 3,4,12 at 100, 200, 300
    _eval_run(root, "dqfd-s0", 200, 200, {0: [0, 0], 100: [1, 1], 200: [6, 6], 300: [8, 8]},
              [10.0, 12.0])
    _eval_run(root, "dqfd-s1", 200, 200, {0: [0, 0], 100: [2, 4], 200: [4, 4], 300: [12, 12],
                                          400: [1, 1]}, [9.0, 13.0])  # fmt: skip
    _eval_run(root, "imitation-s0", 200, 0, {0: [0, 0], 100: [3, 3], 200: [4, 4]}, [4.0, 4.0])
    summary = vd.analyze_versus(tb, root, results)
    assert summary is not None
    runs = vd.load_curves(root, tb)
    x, m, h = vd.mean_over_seeds(runs["dqfd"])
    assert x.tolist() == [0, 100, 200, 300]  # only the positions every seed has
    assert m.tolist() == [0.0, 2.0, 5.0, 10.0]
    assert h[3] == pytest.approx(12.706 * np.std([8, 12], ddof=1) / np.sqrt(2))
    assert vd.first_pass(x, m, 5.0) == 300  # 5.0 at 200 is not above the mean 5
    assert vd.first_pass(x, m, 10.0) is None
    dq = summary["presets"]["dqfd"]
    assert dq["passes_mean"] == 300 and dq["best_game"] == 13.0 and dq["pretrain"] == 200
    text = (results / "vs_vs_demo.md").read_text()
    assert "step 100 (update 300)" in text and "s0: after pre-training (step 0)" in text
    assert "s1: step 100 (update 300)" in text
    assert (results / "vs_vs_demo.png").stat().st_size > 1000
    table = vd.write_versus_demo(results)
    row = next(line for line in table.splitlines() if line.startswith("| Game"))
    assert "2 / 5.0 / 9" in row and "4.0" in row  # demonstrator; imitation's one seed
    assert "11.0 ± 0.0" in row  # DQfD's final evaluations: 11 and 11
    assert "DQfD above the demonstrator's best episode" in row and "imitation below it" in row
    # a mean above the level whose interval spans it is not told apart from it
    assert vd._side([4.0, 8.0], 5.0) == "within" and vd._side([6.0, 6.1], 5.0) == "above"
    assert vd._side([1.0, 1.5], 5.0) == "below" and vd._side([6.0], 5.0) == "above"
    assert vd.describe_position(None, 5) == "not within the budget"
    assert vd.describe_position(3, 5) == "update 3 of pre-training"
    # a run of 0.25 updates per step: step 400 after 200 pre-training updates is update 300
    assert vd.describe_position(600, 200, 300) == "step 400 (update 300)"


def test_testbeds_side_by_side_draw_those_with_evaluations_and_refuse_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from experiments import versus_demo as vd

    tb = _versus_testbed(tmp_path, [2.0, 4.0, 9.0])
    bare = replace(tb, name="bare")  # no runs at all
    root, results = tmp_path / "runs", tmp_path / "results"
    _eval_run(root, "dqfd-s0", 200, 200, {0: [0, 0], 200: [6, 6], 300: [8, 8]}, [10.0, 12.0])
    drawn = vd.plot_together([bare, tb], root, tmp_path / "both.png")
    assert drawn == ["vs"] and (tmp_path / "both.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="no finished runs with scheduled evaluations"):
        vd.plot_together([bare], root, tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()
    # through the CLI: the testbed's config file, the figure beside the tables (the training
    # curves' tables need whole runs: left out here)
    cfg = tmp_path / "vs.json"
    cfg.write_text(json.dumps(tb.__dict__))
    monkeypatch.setattr(analyze, "analyze", lambda tb, root, results: "")
    assert analyze.main([str(cfg), "--root", str(root), "--results", str(results),
                         "--together", "panel"]) == 0  # fmt: skip
    assert (results / "panel.png").stat().st_size > 1000


def test_finished_runs_on_other_demonstrations_are_refused(tmp_path: Path) -> None:
    from synthetic import synthetic_episode, write_synthetic

    from experiments.job import demo_fingerprint

    demo = tmp_path / "demo.h5"
    write_synthetic(demo, [synthetic_episode(5, seed=0, rewards=[1, 0, 0, 0, 0])])
    tb = run.Testbed("fp", "t", "breakout", str(demo), [], ["dqfd"], [0])
    done = tmp_path / "runs" / "fp" / "dqfd-s0" / "done.json"
    done.parent.mkdir(parents=True)
    done.write_text(json.dumps({"demos_fingerprint": demo_fingerprint(demo)}))
    run.check_finished_runs(tb, tmp_path / "runs")  # the same demonstrations: fine
    demo.unlink()  # re-recorded by a changed demonstrator: another score
    write_synthetic(demo, [synthetic_episode(5, seed=0, rewards=[2, 0, 0, 0, 0])])
    with pytest.raises(ValueError, match="trained on other demonstrations"):
        run.check_finished_runs(tb, tmp_path / "runs")


def test_a_variant_is_a_preset_with_changes_on_top_and_scales_with_the_budget(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from experiments.job import job_config
    from experiments.testbeds import Job, Testbed

    variants = {"dqfd-r0.25": {"preset": "dqfd", "updates_per_step": 0.25, "steps": 800},
                "imitation-shift": {"preset": "imitation", "augment": "shift"}}
    tb = Testbed(name="v", title="v", game="pong", demos="d.h5", record=[],
                 presets=["dqfd", "dqfd-r0.25", "imitation-shift"], seeds=[0, 1],
                 overrides={"pretrain_updates": 100, "steps": 200, "lr": 0.001},
                 variants=variants)  # fmt: skip
    assert tb.problems() == []
    cfg = {p: job_config(Job(tb, p, 1, tmp_path / p).spec()) for p in tb.presets}
    assert (cfg["dqfd"].steps, cfg["dqfd"].updates_per_step, cfg["dqfd"].augment) == (
        200, 1.0, "none")
    r = cfg["dqfd-r0.25"]  # the variant's steps over the budget's: the same 300 updates
    assert (r.steps, r.updates_per_step, r.lr, r.seed) == (800, 0.25, 0.001, 1)
    assert r.total_updates == cfg["dqfd"].total_updates == 300
    shifted = cfg["imitation-shift"]  # what defines the base preset stays (no interaction)
    assert (shifted.steps, shifted.augment, shifted.supervised) == (0, "shift", "cross_entropy")
    small = tb.scaled(0.5)
    assert small.variants["dqfd-r0.25"]["steps"] == 400 and small.overrides["steps"] == 100
    assert job_config(Job(small, "dqfd-r0.25", 0, tmp_path).spec()).total_updates == 150

    bad = Testbed(**{**tb.__dict__, "presets": ["dqfd", "dqfd-typo"]})
    assert bad.problems() == [
        "preset 'dqfd-typo' is neither a preset (dqfd, pdd-dqn, imitation, rbs, her, adet, "
        "dqfd-no-supervised, dqfd-no-nstep) nor a variant"
    ]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({**bad.__dict__, "variants": {"x": {"preset": "nope"}}}))
    assert run.main([str(path)]) == 1
    err = capsys.readouterr().err
    assert "dqfd-typo" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_the_cpu_hour_table_compares_variants_at_equal_updates_by_hand(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from experiments import cpu_hour

    d, h = cpu_hour.welch([1.0, 3.0], [5.0, 9.0])  # variances 1 and 4 of the means, df 1.47
    assert d == -5.0 and h == pytest.approx(12.706 * math.sqrt(5))
    assert cpu_hour.told_apart(d, h) == "not told apart"
    assert cpu_hour.told_apart(3.0, 1.0) == "better" and cpu_hour.told_apart(-3.0, 1.0) == "worse"
    d, h = cpu_hour.welch([10.0, 10.5, 11.0], [1.0, 1.2, 0.8])
    assert d == pytest.approx(9.5) and cpu_hour.told_apart(d, h) == "better"

    tb = _versus_testbed(tmp_path, [2.0, 4.0, 9.0])
    tb = run.Testbed(**{**tb.__dict__, "presets": ["dqfd", "dqfd-r0.25"], "variants": {
        "dqfd-r0.25": {"preset": "dqfd", "updates_per_step": 0.25, "steps": 800}}})  # fmt: skip
    root, results = tmp_path / "runs", tmp_path / "results"
    for s, final in ((0, [1.0, 1.0]), (1, [3.0, 3.0])):
        _eval_run(root, f"dqfd-s{s}", 200, 200, {0: [0], 200: [1], 300: [2], 400: [5]}, final)
    for s, final in ((0, [5.0, 5.0]), (1, [9.0, 9.0])):  # 4x the steps, a quarter the updates
        _eval_run(root, f"dqfd-r0.25-s{s}", 200, 800, {0: [0], 200: [1], 300: [4], 400: [3],
                                                     1000: [6]}, final)  # fmt: skip
        evals = (root / "vs" / f"dqfd-r0.25-s{s}" / "evals.csv").read_text().splitlines()
        fixed = [evals[0]] + [  # the update column of a run with 0.25 updates per step
            ",".join([p, str(200 + (int(p) - 200) // 4 if int(p) > 200 else int(p)), *rest])
            for p, _, *rest in (line.split(",") for line in evals[1:])
        ]
        (root / "vs" / f"dqfd-r0.25-s{s}" / "evals.csv").write_text("\n".join(fixed) + "\n")
    for name in ("dqfd-s0", "dqfd-s1", "dqfd-r0.25-s0", "dqfd-r0.25-s1"):
        done = json.loads((root / "vs" / name / "done.json").read_text())
        done["train_seconds"] = 100.0 if name.startswith("dqfd-s") else 140.0
        (root / "vs" / name / "done.json").write_text(json.dumps(done))
        (root / "vs" / name / "config.json").write_text(json.dumps({"cpu": "Test CPU"}))
    monkeypatch.setattr(cpu_hour, "load_testbed", {"vs": tb}.__getitem__)
    text = cpu_hour.cpu_hour(["vs"], None, root, results)
    assert "2 games every 100 steps (whole games)" in text
    rows = {line.split("|")[1].strip(): line.split("|") for line in text.splitlines()
            if line.startswith("| dqfd")}  # fmt: skip
    assert rows["dqfd"][2].strip() == "2" and rows["dqfd"][5].strip() == "2.0 ± 12.7"
    r = rows["dqfd-r0.25"]
    assert r[4].strip() == "800" and r[5].strip() == "7.0 ± 25.4"  # steps; final 5 and 9
    assert r[6].strip() == "6.0 ± 0.0" and r[7].strip() == "6.0 ± 0.0"  # best and last
    assert r[8].strip() == "5.0 ± 28.4: not told apart"  # 7 - 2, Welch as above
    assert r[9].strip() == "140" and r[10].strip() == "Test CPU"
    assert (results / "vs_cpu-hour.png").stat().st_size > 1000  # one testbed: its own page
    assert cpu_hour.cpu_hour(["vs", "vs"], None, root, results).count("| dqfd-r0.25 |") == 2
    assert (results / "cpu-hour.png").exists()  # several: the shared page
    # from the command line, and --out another stem
    args = ["vs", "--root", str(root), "--results", str(results)]
    assert cpu_hour.main(args) == 0
    page = (results / "vs_cpu-hour.md").read_text()
    assert "cpu_hour vs`" in page and "(vs_cpu-hour.png)" in page
    assert cpu_hour.main([*args, "--out", "mine"]) == 0
    assert "cpu_hour vs --out mine`" in (results / "mine.md").read_text()


def test_the_diagnosis_averages_each_evaluation_interval_by_hand(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    from experiments import diagnose

    tb = _versus_testbed(tmp_path, [2.0, 4.0, 9.0])  # eval_every 100
    root, results = tmp_path / "runs", tmp_path / "results"
    _eval_run(root, "dqfd-s0", 200, 200, {200: [1, 3], 300: [6, 8], 400: [0, 2]}, [1.0, 1.0])
    _eval_run(root, "dqfd-s1", 200, 200, {200: [1], 300: [2], 400: [3]}, [3.0])  # no Q columns
    head = "phase,update,step,q_mean,td_mean,demo_share,greedy_top_action,greedy_top_share," \
           "demo_agreement"  # fmt: skip
    rows = [  # update, step, q, td, demo share, top action, top share, agreement
        ("pretrain", 100, 0, 1.0, 0.5, 1.0, 2, 0.9, 0.6),
        ("pretrain", 200, 0, 3.0, 0.3, 1.0, 2, 0.7, 0.8),
        ("interact", 250, 50, 2.0, 0.2, 0.9, 1, 0.5, 0.7),
        ("interact", 300, 100, 4.0, 0.4, 0.7, 3, 0.5, 0.9),
        ("interact", 350, 150, 5.0, 0.6, 0.6, 3, 0.8, "nan"),  # a window without demo states
        ("interact", 400, 200, 9.0, 1.0, 0.4, 3, 1.0, 0.5),
    ]
    (root / "vs" / "dqfd-s0" / "metrics.csv").write_text(
        "\n".join([head, *(",".join(map(str, r)) for r in rows)]) + "\n")  # fmt: skip
    (root / "vs" / "dqfd-s1" / "metrics.csv").write_text("phase,update,step,td_mean\n")
    found = diagnose.diagnose(tb, None, root)
    assert [(d.preset, d.seed) for d in found] == [("dqfd", 0)]  # s1 cannot be diagnosed
    d = found[0]
    assert d.step.tolist() == [0, 100, 200] and d.score.tolist() == [2.0, 7.0, 1.0]
    assert d.metrics["q_mean"].tolist() == [2.0, 3.0, 7.0]  # (1+3)/2, (2+4)/2, (5+9)/2
    assert d.metrics["td_mean"] == pytest.approx([0.4, 0.3, 0.8])
    assert d.metrics["demo_share"] == pytest.approx([1.0, 0.8, 0.5])
    assert d.metrics["demo_agreement"] == pytest.approx([0.7, 0.8, 0.5])  # nan left out
    assert d.top_action.tolist() == [2, 1, 3]  # interval 1 ties 1 and 3: the lower
    assert d.turn() == (
        "dqfd s0: best 7.0 at step 100, last 1.0 at step 200; mean max Q 3 -> 7; mean abs TD "
        "0.3 -> 0.8; demo share 0.8 -> 0.5; top greedy share 0.5 -> 0.9; demo agreement 0.8 -> 0.5"
    )
    text = diagnose.write(tb, found, results)
    assert "| 100 | 7.0 | 3.000 | 0.300 | 0.800 | 1 (0.50) | 0.800 |" in text
    assert (results / "vs_diagnosis.png").stat().st_size > 1000
    monkeypatch.setattr(diagnose, "load_testbed", {"vs": tb}.__getitem__)
    assert diagnose.main(["vs", "--presets", "imitation", "--root", str(root),
                          "--results", str(results)]) == 1  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err == "error: no finished run of vs logs the Q-value columns yet"
