"""Q-networks: dueling aggregation, uint8 scaling, memory format."""

from __future__ import annotations

import pytest
import torch

from dqfd.network import AtariQNetwork, VectorQNetwork, build_network

torch.set_num_threads(1)


def test_atari_uint8_scaled_once_and_equal_to_float_input():
    torch.manual_seed(0)
    net = build_network((4, 84, 84), 18)
    x = torch.randint(0, 256, (3, 4, 84, 84), dtype=torch.uint8)
    q_u8 = net(x)
    torch.testing.assert_close(q_u8, net(x.float() / 255.0))
    assert q_u8.shape == (3, 18)
    # not scaled twice: an all-255 input differs from an all-1/255 one
    assert not torch.allclose(net(torch.full((1, 4, 84, 84), 255, dtype=torch.uint8)),
                              net(torch.full((1, 4, 84, 84), 1.0 / 255)))  # fmt: skip


def test_dueling_mean_q_is_the_value_stream():
    torch.manual_seed(0)
    net = VectorQNetwork(4, 3, hidden=16, layers=2)
    x = torch.randn(5, 4)
    q = net(x)
    feats = net.torso(x)
    torch.testing.assert_close(q.mean(dim=1), net.head.value(feats).squeeze(1))
    adv = net.head.advantage(feats)
    torch.testing.assert_close(q - q.mean(1, keepdim=True), adv - adv.mean(1, keepdim=True))


def test_channels_last_same_values():
    torch.manual_seed(0)
    net = AtariQNetwork(4, 6)
    x = torch.rand(2, 4, 84, 84)
    ref = net(x)
    net.to(memory_format=torch.channels_last)
    got = net(x.contiguous(memory_format=torch.channels_last))
    torch.testing.assert_close(got, ref, rtol=1e-4, atol=1e-5)


def test_bad_shapes_rejected():
    import pytest

    with pytest.raises(ValueError, match="84, 84"):
        build_network((4, 64, 64), 18)
    with pytest.raises(ValueError, match="shape"):
        build_network((2, 3), 4)


def test_he_init_draws_weights_at_two_over_fan_in_and_zero_biases():
    import math

    from dqfd.network import OutputLinear, initialize

    torch.manual_seed(0)
    net = build_network((4, 84, 84), 18, init="he")
    for m in net.modules():
        if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear)):
            fan_in = m.weight[0].numel()
            gain = 1.0 if isinstance(m, OutputLinear) else 2.0
            assert m.weight.std().item() == pytest.approx(math.sqrt(gain / fan_in), rel=0.1)
            assert abs(m.weight.mean().item()) < 0.1 * math.sqrt(gain / fan_in)
            assert torch.count_nonzero(m.bias) == 0
    torch.manual_seed(0)
    default = build_network((4, 84, 84), 18, init="torch")  # uniform within 1/sqrt(fan_in)
    conv = default.torso[0]
    assert conv.weight.abs().max() <= 1 / math.sqrt(conv.weight[0].numel())
    assert torch.count_nonzero(conv.bias) > 0
    with pytest.raises(ValueError, match="unknown init"):
        initialize(default, "xavier")


def test_auto_init_is_he_for_the_atari_network_and_torch_for_the_mlp():
    for init in ("auto", "he", "torch"):
        torch.manual_seed(0)
        atari = build_network((4, 84, 84), 18, init=init)
        torch.manual_seed(0)
        mlp = build_network((4,), 2, init=init)
        he_atari = torch.count_nonzero(atari.torso[0].bias) == 0
        he_mlp = torch.count_nonzero(mlp.torso[0].bias) == 0
        assert (he_atari, he_mlp) == {"auto": (True, False), "he": (True, True),
                                      "torch": (False, False)}[init]  # fmt: skip
