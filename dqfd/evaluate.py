"""Play a trained network: `load_policy` for any caller (the recorder too) and `evaluate`."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from datasets.env import EnvSettings, make_env
from datasets.episode import Policy, rollout
from datasets.media import check_video_path, write_frames
from dqfd.agent import FrameStack
from dqfd.checkpoint import model_weights, read_model, require_finite
from dqfd.config import Config
from dqfd.network import build_network
from dqfd.precision import ComputeCopy, resolve_precision
from dqfd.runlog import RunFiles


def _model_file(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.is_dir():
        p = RunFiles(p).model_path
    if not p.exists():
        raise ValueError(f"{p}: no such model or checkpoint")
    return p


def load_network(
    path: str | os.PathLike, device: str | torch.device = "cpu", precision: str | None = None
) -> tuple[torch.nn.Module, Config, EnvSettings]:
    """The online network of a run directory, its model.pt or its checkpoint.pt, computing in
    `precision` (default: the run's; bf16 gives a `dqfd.precision.ComputeCopy` of the float32
    weights, which takes uint8 frames)."""
    p = _model_file(path)
    # verified against its checksums, then mapped: of a checkpoint only the network is read
    data = read_model(p)
    try:
        cfg = Config.from_dict(data["config"])
        settings = EnvSettings.from_json(data["settings"])
        weights = model_weights(data)
        if not isinstance(weights, dict):
            raise TypeError("the network's weights are not a state dict")
    except KeyError as e:  # a file written by something else, or cut down
        raise ValueError(f"{p}: not a complete dqfd model ({e} is missing)") from None
    except (ValueError, TypeError) as e:
        raise ValueError(f"{p}: not a valid dqfd model ({e})") from None
    _check_run_config(p, settings)
    require_finite(weights, p, "the network")
    shape, n_actions = _network_shape(data, cfg, settings)
    net = build_network(shape, n_actions, cfg.dueling, cfg.mlp_hidden, cfg.mlp_layers)
    try:
        net.load_state_dict(weights)
    except RuntimeError as e:
        raise ValueError(f"{p}: weights do not fit the network: {str(e).splitlines()[0]}") from None
    net.to(device).eval()
    chosen, _ = resolve_precision(precision or cfg.precision, torch.device(device), len(shape) == 3)
    if chosen == "bf16":
        net = ComputeCopy(net).net.eval()
    return net, cfg, settings


def _network_shape(
    data: dict[str, Any], cfg: Config, settings: EnvSettings
) -> tuple[tuple[int, ...], int]:
    """(state shape, actions) as model.pt stores them; a checkpoint, or a model.pt written
    before they were stored, has them recomputed from an environment."""
    if "state_shape" in data and "n_actions" in data:
        return tuple(int(x) for x in data["state_shape"]), int(data["n_actions"])
    env = make_env(settings)
    obs_shape = tuple(env.observation_space.shape)
    shape = (cfg.frame_stack, *obs_shape) if len(obs_shape) == 2 else obs_shape
    return shape, int(env.action_space.n)


def run_demo_file(path: str | os.PathLike) -> str | None:
    """The demo file the run of a run directory, model or checkpoint learned from, as its
    config.json names it (None: no config.json, or a run without demos)."""
    config = RunFiles(_model_file(path).parent).config_path
    try:
        demos = json.loads(config.read_text()).get("demos")
    except (OSError, ValueError, AttributeError):
        return None
    return demos if isinstance(demos, str) else None


def _check_run_config(path: Path, settings: EnvSettings) -> None:
    """A model inside a run directory must be for the game its config.json names."""
    config = RunFiles(path.parent).config_path
    if not config.exists():
        return
    try:
        run = EnvSettings.from_json(json.loads(config.read_text())["settings"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{config}: not a readable run config ({e})") from None
    if run.game != settings.game or run.kind != settings.kind:
        raise ValueError(
            f"{path}: a network for {settings.display_name}, but {config} says the run is "
            f"{run.display_name}; the model does not belong to this run"
        )


class NetworkPolicy:
    """Epsilon-greedy policy `(obs, info) -> action` over a network, with its own frame stack.

    A new episode is recognised when `info["frame"]` does not grow (or call `reset()`), so
    it can be passed to `datasets.episode.rollout` as is. `last_q` holds the Q-values of the
    state it last acted on (computed on exploring steps too).
    """

    def __init__(
        self,
        net: torch.nn.Module,
        n_actions: int,
        frame_stack: int,
        eps: float = 0.001,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ):
        self.net, self.n_actions, self.eps = net, n_actions, eps
        self.device = torch.device(device)
        self.stack = FrameStack(frame_stack)
        self.rng = np.random.default_rng([seed, 4])
        self._last_frame: int | None = None
        self.last_q: np.ndarray | None = None

    def reset(self) -> None:
        self._last_frame = None

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        frame = int(info.get("frame", 0))
        if self._last_frame is None or frame <= self._last_frame:
            state = self.stack.reset(obs)
        else:
            state = self.stack.push(obs)
        self._last_frame = frame
        x = torch.from_numpy(np.ascontiguousarray(state)[None]).to(self.device)
        q = self.net(x)[0]  # the network converts uint8 frames itself
        self.last_q = q.float().cpu().numpy()
        if self.rng.random() < self.eps:
            return int(self.rng.integers(self.n_actions))
        return int(q.argmax())


# Settings that change what the network sees or what its actions mean; the others (no-op
# starts, time limit, sticky actions) may differ between training and playing.
OBSERVATION_FIELDS = (
    "kind", "game", "frame_skip", "full_action_space", "frame_size", "grayscale", "max_pool",
)  # fmt: skip


def load_policy(
    checkpoint_path: str | os.PathLike,
    settings: EnvSettings | None = None,
    eps: float = 0.001,
    seed: int = 0,
    device: str | torch.device = "cpu",
) -> Policy:
    """A policy from a trained run; `settings`, when given, must match the training settings
    in every field of OBSERVATION_FIELDS."""
    net, cfg, trained = load_network(checkpoint_path, device)
    if settings is not None:
        diff = [d for d in trained.differences(settings) if d.split(":")[0] in OBSERVATION_FIELDS]
        if diff:
            raise ValueError(f"{checkpoint_path}: trained on other settings ({'; '.join(diff)})")
    n_actions = int(make_env(trained).action_space.n)
    return NetworkPolicy(net, n_actions, cfg.frame_stack, eps, seed, device)


@dataclass
class EvalResult:
    scores: list[float]  # game points per episode
    lengths: list[int]
    eps: float = 0.001  # the epsilon played with

    @property
    def mean(self) -> float:
        return float(np.mean(self.scores))

    @property
    def std(self) -> float:
        return float(np.std(self.scores))

    @property
    def best(self) -> float:
        return float(np.max(self.scores))


def eval_seed(seed: int, k: int) -> int:
    """Reset seed of evaluation episode k (disjoint from the training episodes' stream)."""
    return int(np.random.SeedSequence([seed, 3, k]).generate_state(1)[0])


@dataclass
class EvalGames:
    """The games `play` plays, one at a time, for a caller that runs its own loop (`dqfd
    watch`): game k's reset `seed(k)` and its epsilon-greedy `policy(k)`; `q_values()` are
    those of the state the current policy last acted on."""

    net: torch.nn.Module
    n_actions: int
    frame_stack: int
    eps: float = 0.001
    base_seed: int = 0
    device: str | torch.device = "cpu"
    current: NetworkPolicy | None = None

    def seed(self, k: int) -> int:
        return eval_seed(self.base_seed, k)

    def policy(self, k: int) -> NetworkPolicy:
        """Game k's policy (exploration draws seeded by seed + k); it becomes the current one."""
        self.current = NetworkPolicy(
            self.net, self.n_actions, self.frame_stack, self.eps, self.base_seed + k, self.device
        )
        return self.current

    def q_values(self) -> np.ndarray | None:
        return None if self.current is None else self.current.last_q


def load_games(
    checkpoint: str | os.PathLike,
    eps: float | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
) -> tuple[EvalGames, EnvSettings]:
    """`evaluate`'s games of a trained run (epsilon `eps`, default the run's `eval_eps`) and
    the settings it was trained with."""
    net, cfg, settings = load_network(checkpoint, device)
    n_actions = int(make_env(settings).action_space.n)
    eps = cfg.eval_eps if eps is None else eps
    return EvalGames(net, n_actions, cfg.frame_stack, eps, seed, device), settings


def play(
    net: torch.nn.Module,
    frame_stack: int,
    settings: EnvSettings,
    episodes: int,
    eps: float = 0.001,
    seed: int = 0,
    max_steps: int | None = None,
    device: str | torch.device = "cpu",
    video: str | os.PathLike | None = None,
    on_episode: Any = None,
) -> EvalResult:
    """Play `episodes` games of `net` (epsilon-greedy, no-op starts from the settings); game k
    starts from `eval_seed(seed, k)` with exploration draws seeded by `seed + k`, so the same
    network plays the same games whoever calls; `video` records the first game."""
    scores, lengths = [], []
    games = None
    for k in range(episodes):
        keep_rgb = video is not None and k == 0
        env = make_env(settings, keep_rgb=keep_rgb)
        games = games or EvalGames(net, int(env.action_space.n), frame_stack, eps, seed, device)
        policy = games.policy(k)
        ep = rollout(settings, policy, games.seed(k), "policy:eval", keep_rgb, max_steps, env)
        env.close()
        scores.append(ep.score)
        lengths.append(ep.length)
        if keep_rgb and ep.rgb is not None:
            write_frames(video, ep.rgb, fps=60 / max(settings.frame_skip, 1))
        if on_episode is not None:
            on_episode(k, ep.score, ep.length)
    return EvalResult(scores, lengths, eps)


def evaluate(
    checkpoint: str | os.PathLike,
    episodes: int = 10,
    eps: float | None = None,
    video: str | os.PathLike | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    max_steps: int | None = None,
    on_episode: Any = None,
) -> EvalResult:
    """Play `episodes` episodes of a trained run (see `play`) with epsilon `eps` (default: the
    run's `eval_eps`); `video` records the first."""
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    if video is not None:
        check_video_path(video)  # before any episode is played
    net, cfg, settings = load_network(checkpoint, device)
    eps = cfg.eval_eps if eps is None else eps
    return play(net, cfg.frame_stack, settings, episodes, eps, seed, max_steps, device, video,
                on_episode)  # fmt: skip
