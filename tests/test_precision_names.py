"""Precision has one list of names (`dqfd.config.PRECISIONS`) and is resolved before the
learner is built: `Agent` takes fp32 or bf16, never `auto`."""

from __future__ import annotations

import pytest
import torch

from dqfd.agent import Agent
from dqfd.config import PRECISIONS, Config


def test_one_tuple_of_precision_names():
    import dqfd.precision as precision

    assert precision.PRECISIONS is PRECISIONS  # the names, from the config
    assert set(PRECISIONS) == {"auto", *precision.DTYPES}  # auto resolves to one of the dtypes
    assert not hasattr(precision, "PRECISION_CHOICES")  # the second copy is gone


def test_agent_takes_the_resolved_precision():
    with pytest.raises(ValueError, match="resolved precision .*not 'auto'"):
        Agent(Config(), (4,), 2)  # Config's default precision is auto
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        agent = Agent(Config().replace(precision=name), (4,), 2)
        assert (agent.precision, agent.dtype) == (name, dtype)
