"""`--precision auto|fp32|bf16`: the choice, the bf16 compute copy against its float32 master,
and bf16 learning the same as fp32 on the sample Breakout demos."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import SAMPLE, write_demos
from test_agent import same

from cli import main
from dqfd.agent import Agent
from dqfd.config import Config, preset
from dqfd.evaluate import load_network
from dqfd.network import OutputLinear, build_network
from dqfd.precision import ComputeCopy, bf16_support, resolve_precision
from dqfd.train import load_demos, resume, train

CPU = torch.device("cpu")


def test_auto_is_bf16_only_where_the_cpu_has_bf16_units(monkeypatch):
    assert resolve_precision("fp32", CPU) == ("fp32", "--precision fp32")
    assert resolve_precision("bf16", CPU)[0] == "bf16"
    with pytest.raises(ValueError, match="unknown precision 'fp16'"):
        resolve_precision("fp16", CPU)
    for var in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):  # the AVX2-only emulation sets one
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    chosen, why = resolve_precision("auto", CPU)
    assert chosen == "fp32" and "neither AMX nor AVX512-BF16" in why
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)
    assert resolve_precision("auto", CPU) == ("bf16", "auto: this CPU has AVX512-BF16")
    assert bf16_support(CPU) == (True, "this CPU has AVX512-BF16")
    # oneDNN capped below its bf16 instructions emulates bf16: auto is fp32 there, as on a CPU
    # without the units (ONEDNN_MAX_CPU_ISA=AVX2 is how the AVX2-only EPYC is mimicked)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "avx2")
    chosen, why = resolve_precision("auto", CPU)
    assert chosen == "fp32" and "ONEDNN_MAX_CPU_ISA=avx2 keeps oneDNN from them" in why
    assert resolve_precision("bf16", CPU)[0] == "bf16"  # asked for, it is still given
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE_AMX")  # a cap above bf16
    assert bf16_support(CPU) == (True, "this CPU has AVX512-BF16")
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA")
    chosen, why = resolve_precision("auto", CPU, frames=False)  # the MLP of vector envs
    assert chosen == "fp32" and "MLP is faster in fp32" in why
    assert resolve_precision("bf16", CPU, frames=False)[0] == "bf16"
    with pytest.raises(ValueError, match="precision must be one of auto, fp32, bf16"):
        Config(precision="half")
    # configs written before the field existed
    legacy = {k: v for k, v in Config().to_dict().items() if k != "precision"}
    assert Config.from_dict({**legacy, "bf16": True}).precision == "bf16"
    assert Config.from_dict({**legacy, "bf16": False}).precision == "fp32"


def frames(n: int, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (n, 4, 84, 84), np.uint8))


def test_compute_copy_casts_weights_folds_the_input_scale_and_unfolds_gradients():
    torch.manual_seed(0)
    master = build_network((4, 84, 84), 6).to(memory_format=torch.channels_last)
    cc = ComputeCopy(master)
    outputs = {id(p) for m in cc.net.modules() if isinstance(m, OutputLinear)
               for p in m.parameters()}  # fmt: skip
    for (name, p), m in zip(cc.net.named_parameters(), master.parameters(), strict=True):
        want = torch.float32 if id(p) in outputs else torch.bfloat16
        assert p.dtype == want, name
        if name == "torso.0.weight":  # the /255 folded in: W' = bf16(W / 255)
            assert torch.equal(p, (m / 255.0).to(torch.bfloat16))
        else:
            assert torch.equal(p, m.to(p.dtype)), name
    assert cc.net.torso[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert cc.net.input_divisor == 1.0 and master.input_divisor == 255.0

    x = frames(8)
    mix = torch.randn(8, 6)  # a loss that reaches the advantage stream (sum_a Q does not)
    q32, q16 = master(x), cc.net(x)
    assert q16.dtype == torch.float32  # output layers in float32
    # bf16 keeps 8 significant bits: 3% of the outputs' range after five layers
    scale = float(q32.detach().abs().max())
    torch.testing.assert_close(q16, q32, rtol=0.03, atol=0.03 * scale)

    # gradients: the copy's, exactly, in float32; the first layer's divided by 255
    (q16 * mix).sum().backward()
    cc.push_grads()
    for (name, c), m in zip(cc.net.named_parameters(), master.parameters(), strict=True):
        assert m.grad.dtype == torch.float32
        want = c.grad.float() / 255.0 if name == "torso.0.weight" else c.grad.float()
        assert torch.equal(m.grad, want), name
    # and they are the float32 gradients up to bf16 rounding
    ref = build_network((4, 84, 84), 6)
    ref.load_state_dict(master.state_dict())
    (ref(x) * mix).sum().backward()
    for (name, r), m in zip(ref.named_parameters(), master.parameters(), strict=True):
        cos = torch.nn.functional.cosine_similarity(r.grad.flatten(), m.grad.flatten(), dim=0)
        assert cos > 0.99, name

    with torch.no_grad():  # pull() follows the master
        for p in master.parameters():
            p.mul_(0.5)
    cc.pull()
    assert torch.equal(cc.net.head.advantage[0].weight, master.head.advantage[0].weight.bfloat16())
    assert torch.equal(cc.net.torso[0].weight, (master.torso[0].weight / 255).bfloat16())


def breakout_batch(b: int = 8) -> object:
    from test_agent import hand_batch

    batch = hand_batch(b=b)
    batch.obs, batch.next_obs, batch.n_next_obs = (frames(b, s).numpy() for s in (1, 2, 3))
    batch.actions = np.arange(b) % 6
    return batch


def test_bf16_agent_keeps_float32_masters_and_moments():
    cfg = Config().replace(precision="bf16", lr=1e-3, target_update=2)
    a = Agent(cfg, (4, 84, 84), 6)
    f = Agent(cfg.replace(precision="fp32"), (4, 84, 84), 6)
    assert a.precision == "bf16" and f.precision == "fp32"
    assert same(a.online, f.online)
    batch = breakout_batch()
    for _ in range(2):
        td_b, pb = a.update(batch)
        td_f, pf = f.update(batch)
    counts = ("greedy", "agree")  # the Q summary's counts; every value else is float32
    assert td_b.dtype == np.float32
    assert all(v.dtype == torch.float32 for k, v in pb.items() if k not in counts)
    assert pb["greedy"].dtype == pb["agree"].dtype == torch.int64 and int(pb["greedy"].sum()) == 8
    assert pb["total"].item() == pytest.approx(pf["total"].item(), rel=0.05)
    np.testing.assert_allclose(td_b, td_f, rtol=0.1, atol=0.02)
    for p in a.online.parameters():
        assert p.dtype == torch.float32
        st = a.optimizer.state[p]
        assert st["exp_avg"].dtype == st["exp_avg_sq"].dtype == torch.float32
    # the compute copies are the casts of the masters after every step and target copy
    for cc, master in zip(a.copies, (a.online, a.target), strict=True):
        w = cc.net.head.value[0].weight
        assert torch.equal(w, master.head.value[0].weight.bfloat16())
    assert same(a.online, a.target)


def demo_states(path: Path) -> np.ndarray:
    """Every state of every episode of a demo file, stacked as the agent sees it (the first
    frame repeated at an episode start)."""
    _, episodes = load_demos(path)
    out = []
    for ep in episodes:
        n = len(ep.actions)
        idx = np.clip(np.arange(n)[:, None] + np.arange(-3, 1)[None], 0, None)
        out.append(ep.observations[idx])
    return np.concatenate(out)


def q_values(net: torch.nn.Module, states: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return np.concatenate([net(torch.from_numpy(states[i : i + 512])).numpy()
                               for i in range(0, len(states), 512)])  # fmt: skip


def losses(run: Path, first: int = 251, last: int = 300) -> dict[str, float]:
    """Mean loss parts over updates first..last (the metric rows of those updates)."""
    with (run / "metrics.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if first <= int(r["update"]) <= last]
    return {k: float(np.mean([float(r[f"loss_{k}"]) for r in rows]))
            for k in ("dq", "nstep", "supervised")}  # fmt: skip


# Where the CPU has no bf16 units (or oneDNN is kept from them) every bf16 convolution is
# emulated, 50-75x slower: the fixture below then takes 7-8 min under the AVX2-only emulation
# on the EPYC with AVX512-BF16 (2026-12-25) and longer on a real AVX2-only CPU, for a question
# about bf16 arithmetic that a CPU with bf16 units answers in 40 s. `auto` never picks bf16
# there. The bf16 tests without it (the compute copy, the masters, bit-exact resume) still run.
needs_bf16_units = pytest.mark.skipif(
    not bf16_support(CPU)[0],
    reason=f"{bf16_support(CPU)[1]}: its 300 bf16 updates would take minutes")


@pytest.fixture(scope="module")
def breakout_runs(tmp_path_factory) -> dict[str, Path]:
    """300 pre-training updates on the sample Breakout demos from one seed, fp32 and bf16."""
    root = tmp_path_factory.mktemp("precision")
    cfg = preset("dqfd", pretrain_updates=300, steps=0, log_every=10, checkpoint_every=0,
                 target_update=100, lr=1e-3, seed=3)  # fmt: skip
    return {p: train(cfg.replace(precision=p), root / p, SAMPLE, progress=False).run_dir
            for p in ("fp32", "bf16")}  # fmt: skip


@pytest.fixture(scope="module")
def demo_q(breakout_runs) -> dict[str, np.ndarray]:
    """Q-values on every sample demo state: of the fp32 run, of the bf16 run (in bf16) and of
    the bf16 run's float32 master weights. Computed once for the two tests that read them."""
    states = demo_states(SAMPLE)
    return {"fp32": q_values(load_network(breakout_runs["fp32"])[0], states),
            "bf16": q_values(load_network(breakout_runs["bf16"])[0], states),
            "bf16-master": q_values(load_network(breakout_runs["bf16"], precision="fp32")[0],
                                    states)}  # fmt: skip


# How far apart two fp32 runs of the fixture's setting land when only the seed differs: the
# largest relative difference of the mean loss over updates 101-300 among seeds 0-5 (measured
# with the default He init on a Skylake-SP without bf16 units: J_DQ 0.0622-0.0715, J_n
# 0.2366-0.2593, J_E 0.4862-0.5317). bf16 against fp32 of the same seed differed by at most
# 7.9%, 2.5% and 3.3% there (6.8%, 2.4%, 2.1% within spreads of 14%, 6%, 6% with torch's init). Over
# updates 251-300 alone (5 metric rows) one seed's J_DQ moved by up to 25% between bf16 and
# fp32, as much as between two seeds: a bar on that one number fails by chance.
SEED_SPREAD = {"dq": 0.15, "nstep": 0.10, "supervised": 0.10}
AGREEMENT_FLOOR = 0.80  # greedy agreement bf16 vs fp32; measured spread in the test below


@needs_bf16_units
def test_bf16_learns_as_fp32_does(breakout_runs, demo_q):
    fp32, bf16 = (losses(breakout_runs[p], 101, 300) for p in ("fp32", "bf16"))
    print("updates 101-300, fp32", fp32, "bf16", bf16)
    for run in breakout_runs.values():  # both learned: the supervised loss fell from the start
        assert losses(run)["supervised"] < 0.9 * losses(run, 1, 10)["supervised"]
    for k in fp32:  # bf16 lands no farther from fp32 than another seed would
        assert bf16[k] == pytest.approx(fp32[k], rel=SEED_SPREAD[k]), k
    a, b = demo_q["fp32"].argmax(1), demo_q["bf16"].argmax(1)
    print(f"greedy agreement on {len(a)} demo states: {np.mean(a == b):.3f}")
    # The bound is the spread measured for this fixture (seeds 0-5, 2026-12-24, AMD EPYC with
    # AVX512-BF16 natively and under the AVX2-only emulation, where bf16 is emulated): two fp32
    # runs of different seeds agree on 0.851-0.946 of the states, bf16 and fp32 of one seed on
    # 0.823-0.957 (seed 3: 0.90 natively, 0.891 emulated). bf16 must agree about as well as
    # another seed would: 0.80 sits under every measured pair.
    assert np.mean(a == b) >= AGREEMENT_FLOOR
    # After 300 updates the greedy action is mostly the demos' commonest (NOOP, 60%), so the
    # agreement alone says little: the two runs' advantages Q - mean_a Q must also agree
    # (about 0.98 here; an untrained network's correlate about -0.5 with either).
    adv = {p: demo_q[p] - demo_q[p].mean(1, keepdims=True) for p in ("fp32", "bf16")}
    corr = np.corrcoef(adv["fp32"].ravel(), adv["bf16"].ravel())[0, 1]
    print(f"advantage correlation fp32 vs bf16: {corr:.3f}")
    assert corr >= 0.9


@needs_bf16_units
def test_a_bf16_checkpoint_acts_as_its_float32_master_weights(breakout_runs, demo_q):
    run = breakout_runs["bf16"]
    meta = json.loads((run / "config.json").read_text())
    assert meta["config"]["precision"] == "bf16"
    assert meta["precision"]["chosen"] == "bf16" and meta["precision"]["requested"] == "bf16"
    net16, cfg, _ = load_network(run)  # the run's precision
    net32, _, _ = load_network(run, precision="fp32")
    assert next(net16.torso.parameters()).dtype == torch.bfloat16
    assert next(net32.parameters()).dtype == torch.float32
    flips = np.mean(demo_q["bf16"].argmax(1) != demo_q["bf16-master"].argmax(1))  # both nets
    print(f"greedy flips bf16 vs its fp32 weights: {flips:.4f} of {len(demo_q['bf16'])} states")
    assert flips <= 0.01


def test_atari_bf16_resume_is_bit_exact(tmp_path):
    demos = write_demos(tmp_path / "b.h5", episodes=2, max_steps=40)
    cfg = preset("dqfd", precision="bf16", pretrain_updates=8, steps=12, batch_size=8,
                 log_every=2, checkpoint_every=0, replay_capacity=200, target_update=5)  # fmt: skip
    full = train(cfg, tmp_path / "full", demos, progress=False)
    fired = []

    def hook(tr):
        if not fired and tr.steps == 5:
            fired.append(1)
            tr.stop_requested = True

    cut = train(cfg, tmp_path / "cut", demos, progress=False, hook=hook)
    assert cut.interrupted
    done = resume(tmp_path / "cut", progress=False)
    assert (done.updates, done.steps) == (full.updates, full.steps) == (20, 12)
    a = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=True)["agent"]
    b = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)["agent"]
    for part in ("online", "target"):
        assert all(torch.equal(a[part][k], b[part][k]) for k in a[part])
    assert done.returns == full.returns


def test_cli_precision_flag_alias_header_and_resume_refusal(tmp_path):
    demos = write_demos(tmp_path / "c.h5", "CartPole-v1", 2, max_steps=40)
    runner = CliRunner()
    out = tmp_path / "run"
    args = ["train", "--no-verdict", "--demos", str(demos), "--out", str(out), "--device", "cpu",
            "--pretrain-updates", "5", "--steps", "10", "--mlp-hidden", "16"]  # fmt: skip
    res = runner.invoke(main, [*args, "--bf16", "--precision", "fp32"])
    assert res.exit_code == 1 and "--bf16 conflicts with --precision fp32" in res.output
    res = runner.invoke(main, [*args, "--bf16"])  # the old flag still works
    assert res.exit_code == 0, res.output
    assert "precision: bf16 (--precision bf16)" in res.output
    assert json.loads((out / "config.json").read_text())["config"]["precision"] == "bf16"
    res = runner.invoke(main, ["train", "--no-verdict",
                               "--resume", str(out), "--precision", "fp32"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "--precision fp32: this run trains in bf16" in res.output
    res = runner.invoke(main, ["train", "--no-verdict",
                               "--resume", str(out), "--precision", "bf16", "--quiet",
                               "--steps", "15"])  # fmt: skip
    assert res.exit_code == 0, res.output

    auto = tmp_path / "auto"
    res = runner.invoke(main, [*args[:5], str(auto), *args[6:]])
    assert res.exit_code == 0, res.output
    chosen, why = resolve_precision("auto", CPU, frames=False)
    assert f"precision: {chosen} (auto: " in res.output  # the header; `why` may wrap
    meta = json.loads((auto / "config.json").read_text())
    assert meta["precision"] == {"requested": "auto", "chosen": chosen, "why": why}
    assert meta["config"]["precision"] == chosen
