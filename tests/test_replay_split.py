"""The replay split by concern (replay / priorities / replay_kernels) changes nothing.

- State written before the split (tests/data/replay_state_v1_*.npz, see
  tests/replay_state_fixture.py) equals today's state for the same scenario, key for key and
  bit for bit, and loads and continues with the same batches.
- The numpy and numba versions of the batch index loop agree.
- No module of the replay reads another's private members, and the priority rules live only
  in dqfd.priorities.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from replay_state_fixture import BACKENDS, continuation, load, make, scenario

from dqfd.replay import PrioritizedReplay
from dqfd.replay_kernels import DEMO, READY, RECORD, index_jit, index_numpy
from dqfd.sumtree import HAVE_NUMBA

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
PARAMS = [
    pytest.param(b, marks=pytest.mark.skipif(b == "numba" and not HAVE_NUMBA, reason="no numba"))
    for b in BACKENDS
]
REPLAY_MODULES = [
    "dqfd/replay.py",
    "dqfd/priorities.py",
    "dqfd/replay_kernels.py",
    "dqfd/sumtree.py",
]


def assert_same(a: object, b: object, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype)
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, tuple | list):
        assert list(a) == list(b), where
    else:
        assert a == b and type(a) is type(b), (where, a, b)


@pytest.mark.parametrize("backend", PARAMS)
def test_state_from_before_the_split_is_the_same_and_continues_the_same(backend: str) -> None:
    old_state, old_batches = load(DATA / f"replay_state_v1_{backend}.npz")
    now = scenario(PrioritizedReplay, backend)
    state = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in now.state_dict().items()}
    assert_same(state, old_state, "state")  # the same payload: keys, dtypes, values
    fresh = make(PrioritizedReplay, backend, seed=999)
    fresh.load_state_dict(old_state)
    for got, want in zip(continuation(fresh), old_batches, strict=True):
        assert_same(got, want, "batch")
    # and today's own state round-trips to the same continuation
    again = make(PrioritizedReplay, backend, seed=5)
    again.load_state_dict(state)
    for got, want in zip(continuation(again), old_batches, strict=True):
        assert_same(got, want, "batch")


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_index_loop_numba_and_numpy_agree() -> None:
    r = scenario(PrioritizedReplay, "numpy")
    st = r.state_dict()
    rec = np.zeros(len(st["flags"]), RECORD)
    for field, name in [("act", "actions"), ("rew", "rewards"), ("nret", "n_returns"),
                        ("nstep", "n_steps"), ("back", "back"), ("flags", "flags")]:  # fmt: skip
        rec[field] = st[name]
    g = np.flatnonzero(rec["flags"] & READY).astype(np.int64)
    assert g.size > 20 and (rec["flags"][g] & DEMO).any()
    d, c, s = st["demo_records"], st["config"]["capacity"], st["config"]["frame_stack"]
    gamma = st["config"]["gamma"]
    gpow = gamma ** np.arange(st["config"]["n_step"] + 1, dtype=np.float64)
    outs = {}
    for name, fn in (("numba", index_jit), ("numpy", index_numpy)):
        b = g.size
        out = (np.empty((b, 2 * s + 1), np.int64), np.empty(b, np.int64), np.empty(b, np.float32),
               np.empty(b, np.float32), np.empty(b, np.float32), np.empty(b, np.float32),
               np.empty(b, bool))  # fmt: skip
        fn(g, d, c, s, rec, gpow, gamma, *out)
        outs[name] = out
    for a, b in zip(outs["numba"], outs["numpy"], strict=True):
        np.testing.assert_array_equal(a, b)


def private_reads(path: Path) -> set[str]:
    """`x._name` reads where x is not self, and imports of `_name`s, in one module."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_"):
            if node.attr.startswith("__"):
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            found.add(f"{path.name}: {ast.unparse(node)}")
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("dqfd"):
            found |= {f"{path.name}: import {a.name}" for a in node.names if a.name[0] == "_"}
    return found


def test_no_replay_module_reads_another_modules_private_members() -> None:
    found = set().union(*(private_reads(ROOT / m) for m in REPLAY_MODULES))
    # numba's own thread-pool start: no public call starts it and keeps torch's thread count
    assert found <= {"replay_kernels.py: parallel._launch_threads"}, found


def test_priority_rules_are_written_only_in_dqfd_priorities() -> None:
    tree = ast.parse((ROOT / "dqfd/replay.py").read_text())
    names = {"alpha", "beta", "eps_demo", "eps_agent", "max_priority"}
    for node in ast.walk(tree):
        if isinstance(node, ast.BinOp):  # no arithmetic on a priority parameter
            used = {n.attr if isinstance(n, ast.Attribute) else getattr(n, "id", None)
                    for n in ast.walk(node)}  # fmt: skip
            assert not used & names, ast.unparse(node)
        if isinstance(node, ast.Call):  # no |delta|
            assert "abs" not in ast.unparse(node.func), ast.unparse(node)
