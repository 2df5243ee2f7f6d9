"""Q-networks: the dueling Nature-CNN for stacked 84x84 frames and a dueling MLP for vectors."""

from __future__ import annotations

import torch
from torch import nn

from dqfd.config import INITS


class OutputLinear(nn.Linear):
    """The last layer of a Q-network: it runs in its own dtype (float32 in a bf16 compute copy,
    see `dqfd.precision`), so Q-values are not rounded to bfloat16's 8 significant bits."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.linear(x.to(self.weight.dtype), self.weight, self.bias)


class DuelingHead(nn.Module):
    """Q(s, a) = V(s) + A(s, a) - mean_a A(s, a) from a feature vector (Wang et al. 2016)."""

    def __init__(self, in_features: int, hidden: int, n_actions: int, dueling: bool = True):
        super().__init__()
        self.dueling = dueling
        self.advantage = nn.Sequential(
            nn.Linear(in_features, hidden), nn.ReLU(), OutputLinear(hidden, n_actions)
        )
        self.value = (
            nn.Sequential(nn.Linear(in_features, hidden), nn.ReLU(), OutputLinear(hidden, 1))
            if dueling
            else None
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        adv = self.advantage(features)
        if self.value is None:
            return adv
        return self.value(features) + adv - adv.mean(dim=1, keepdim=True)


class AtariQNetwork(nn.Module):
    """Nature DQN torso (Mnih et al. 2015) with a dueling head, for (B, stack, 84, 84) input.

    uint8 input is converted to the network's dtype and divided by `input_divisor` (255: frames
    in [0, 1]; a bf16 compute copy folds the division into the first convolution's weights and
    sets it to 1, so it takes pixel values); float input is taken as already prepared that way
    (`prepare_input`), so a caller that converts a whole batch block once can pass slices.
    """

    def __init__(self, in_channels: int, n_actions: int, dueling: bool = True):
        super().__init__()
        self.input_divisor = 255.0
        self.torso = nn.Sequential(
            nn.Conv2d(in_channels, 32, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.head = DuelingHead(64 * 7 * 7, 512, n_actions, dueling)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = prepare_input(x, self.torso[0].weight.dtype, self.input_divisor)
        return self.head(self.torso(x))


class VectorQNetwork(nn.Module):
    """An MLP torso with a dueling head, for (B, d) float observations."""

    def __init__(
        self, obs_dim: int, n_actions: int, hidden: int = 128, layers: int = 2, dueling: bool = True
    ):
        super().__init__()
        mods: list[nn.Module] = []
        width = obs_dim
        for _ in range(max(layers - 1, 0)):
            mods += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        self.torso = nn.Sequential(*mods)
        self.head = DuelingHead(width, hidden, n_actions, dueling)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.torso(x.to(self.head.advantage[0].weight.dtype)))


def prepare_input(
    x: torch.Tensor, dtype: torch.dtype = torch.float32, divisor: float = 255.0
) -> torch.Tensor:
    """uint8 frames -> `dtype` pixel values / `divisor` ([0, 1] by default); float tensors are
    taken as already prepared and only cast to `dtype`."""
    if x.dtype == torch.uint8:
        x = x.to(dtype)
        return x if divisor == 1.0 else x.div_(divisor)
    return x.to(dtype)


def initialize(net: nn.Module, kind: str) -> nn.Module:
    """Re-initialise `net`'s weights: "torch" keeps torch's defaults (uniform, bound
    1/sqrt(fan_in) for weights and biases); "he" draws each hidden layer's weights from
    N(0, 2 / fan_in) (He et al. 2015, for ReLU) and each output layer's from N(0, 1 / fan_in),
    with zero biases, so activations keep their scale through the layers. "auto" is resolved
    by `resolve_init` first."""
    match kind:
        case "torch":
            return net
        case "he":
            for m in net.modules():
                if isinstance(m, (nn.Conv2d, nn.Linear)):
                    relu = not isinstance(m, OutputLinear)
                    nn.init.kaiming_normal_(m.weight, nonlinearity="relu" if relu else "linear")
                    nn.init.zeros_(m.bias)
            return net
        case "auto":
            raise ValueError("init 'auto' names no initialisation: resolve it first (resolve_init)")
    raise ValueError(f"unknown init {kind!r}; known: {', '.join(INITS)}")


def resolve_init(init: str, frames: bool) -> str:
    """`init` (one of INITS) -> "he" or "torch": "auto" is He for the Atari network of frame
    observations and torch's default for the vector MLP (see `build_network`)."""
    match init:
        case "auto":
            return "he" if frames else "torch"
        case "he" | "torch":
            return init
    raise ValueError(f"unknown init {init!r}; known: {', '.join(INITS)}")


def build_network(
    obs_shape: tuple[int, ...],
    n_actions: int,
    dueling: bool = True,
    mlp_hidden: int = 128,
    mlp_layers: int = 2,
    init: str = "auto",
) -> nn.Module:
    """The Q-network for observations of `obs_shape` (one stacked state, without batch).

    `init` "auto" is He for the Atari network (measured: it ends the supervised-loss plateau
    of pre-training, experiments/README.md) and torch's default for the vector MLP (He there
    moved a classic-control verdict: MountainCar's DQfD-vs-imitation, a weak win, became a tie).
    """
    if len(obs_shape) == 3:
        if obs_shape[1:] != (84, 84):
            raise ValueError(f"the Atari network takes (stack, 84, 84) input, got {obs_shape}")
        net = AtariQNetwork(obs_shape[0], n_actions, dueling)
        return initialize(net, resolve_init(init, frames=True))
    if len(obs_shape) == 1:
        net = VectorQNetwork(obs_shape[0], n_actions, mlp_hidden, mlp_layers, dueling)
        return initialize(net, resolve_init(init, frames=False))
    raise ValueError(f"no network for observations of shape {obs_shape}")

