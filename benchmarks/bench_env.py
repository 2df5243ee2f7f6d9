"""Environment steps/s: the project's `make_env` Atari env against bare ale_py, same preprocessing.

    .venv/bin/python -m benchmarks.bench_env [--game breakout] [--steps 2000] [--rounds 5]

Every variant plays the same uniformly random actions (full 18-action set, frame skip 4, max
of the last two grey screens, 84x84 INTER_AREA resize, one frame per observation, no sticky
actions) and resets when an episode ends:

  bare-ale     the baseline: ale_py.ALEInterface with frame skip 1, the four `act` calls, the
               two grey screens and the pooling/resize written inline (no Python env class)
  make_env     datasets.env.make_env (the env that records demos and trains agents), reset()
               without a seed between episodes, as the baseline resets
  make_env-seeded  the same with reset(seed=k) for every episode, as the trainer and the
               recorder do (ale_py reloads the ROM to seed: its cost is printed apart)
  gymnasium    gymnasium's AtariPreprocessing over ALE/<Game>-v5 (frameskip 1)
  vector-1     ale_py's AtariVectorEnv, one env, preprocessing in C++ (stack 1, reward
               clipping off, no fire reset), one thread

Variants run interleaved, round by round, so a busy machine slows all of them alike; the
median over rounds is reported, and the process CPU time per step beside it.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

import numpy as np

from benchmarks.machine import describe
from datasets.env import make_env, resolve_game, settings_for
from datasets.frames import pool_and_resize

Stepper = Callable[[np.ndarray], None]  # plays the given actions


def bare_ale(game: str, seed: int) -> Stepper:
    """The baseline: ALEInterface plus the preprocessing written inline."""
    import ale_py
    from ale_py import roms

    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", seed)
    ale.setInt("frame_skip", 1)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(roms.get_rom_path(game))
    actions = ale.getLegalActionSet()
    h, w = ale.getScreenDims()
    buf = np.zeros((2, h, w), np.uint8)

    def play(acts: np.ndarray) -> None:
        for a in acts:
            action = actions[a]
            for t in range(4):
                ale.act(action)
                if ale.game_over():
                    break
                if t == 2:
                    ale.getScreenGrayscale(buf[1])
            ale.getScreenGrayscale(buf[0])
            pool_and_resize(buf[1], buf[0], 84, True)
            if ale.game_over():
                ale.reset_game()

    return play


def ours(game: str, seed: int, reseed: bool = False) -> Stepper:
    env = make_env(settings_for(game))
    env.reset(seed=seed)
    k = [seed]

    def play(acts: np.ndarray) -> None:
        for a in acts:
            _, _, term, trunc, _ = env.step(int(a))
            if term or trunc:
                k[0] += 1
                env.reset(seed=k[0]) if reseed else env.reset()

    return play


def ours_seeded(game: str, seed: int) -> Stepper:
    return ours(game, seed, reseed=True)


def reset_ms(game: str, n: int = 10) -> tuple[float, float]:
    """Median ms of make_env's reset(seed=k) and of reset() without a seed."""
    env = make_env(settings_for(game))
    env.reset(seed=0)
    seeded, plain = [], []
    for k in range(n):
        t = time.perf_counter()
        env.reset(seed=k + 1)
        seeded.append(time.perf_counter() - t)
        t = time.perf_counter()
        env.reset()
        plain.append(time.perf_counter() - t)
    return 1000 * float(np.median(seeded)), 1000 * float(np.median(plain))


def gymnasium_wrappers(game: str, seed: int) -> Stepper:
    import ale_py
    import gymnasium as gym
    from gymnasium.wrappers import AtariPreprocessing

    gym.register_envs(ale_py)
    env_id = "ALE/" + "".join(p.capitalize() for p in game.split("_")) + "-v5"
    base = gym.make(env_id, frameskip=1, repeat_action_probability=0.0, full_action_space=True)
    env = AtariPreprocessing(base, noop_max=30, frame_skip=4, screen_size=84, grayscale_obs=True)
    env.reset(seed=seed)

    def play(acts: np.ndarray) -> None:
        for a in acts:
            _, _, term, trunc, _ = env.step(int(a))
            if term or trunc:
                env.reset()

    return play


def vector_one(game: str, seed: int) -> Stepper:
    from ale_py.vector_env import AtariVectorEnv

    env = AtariVectorEnv(game, 1, num_threads=1, stack_num=1, reward_clipping=False,
                         full_action_space=True, use_fire_reset=False)  # fmt: skip
    env.reset(seed=seed)

    def play(acts: np.ndarray) -> None:
        for a in acts:
            env.step(np.array([a]))  # autoreset: the step after a terminal resets

    return play


VARIANTS: dict[str, Callable[[str, int], Stepper]] = {
    "bare-ale": bare_ale,
    "make_env": ours,
    "make_env-seeded": ours_seeded,
    "gymnasium": gymnasium_wrappers,
    "vector-1": vector_one,
}


def measure(game: str, steps: int, rounds: int, seed: int = 0) -> dict[str, dict[str, float]]:
    """Median steps/s and CPU ms per step of every variant over interleaved rounds."""
    players = {}
    for name, make in VARIANTS.items():
        try:
            players[name] = make(game, seed)
        except Exception as e:  # a variant that cannot be built here is reported, not fatal
            print(f"{name}: unavailable ({type(e).__name__}: {e})", file=sys.stderr)
    rng = np.random.default_rng(seed)
    wall: dict[str, list[float]] = {n: [] for n in players}
    cpu: dict[str, list[float]] = {n: [] for n in players}
    for r in range(rounds + 1):  # round 0 warms up
        acts = rng.integers(0, 18, size=steps)
        for name, play in players.items():
            w0, c0 = time.perf_counter(), time.process_time()
            play(acts)
            if r:
                wall[name].append(time.perf_counter() - w0)
                cpu[name].append(time.process_time() - c0)
        if r:
            print(f"  round {r}/{rounds}", file=sys.stderr)
    return {
        n: {"steps_per_s": steps / float(np.median(wall[n])),
            "cpu_ms": 1000 * float(np.median(cpu[n])) / steps}
        for n in players
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--game", default="breakout")
    ap.add_argument("--steps", type=int, default=2000, help="agent steps per variant per round")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    if args.steps < 1 or args.rounds < 1:
        print("Error: --steps and --rounds must be >= 1", file=sys.stderr)
        return 1
    try:
        game = resolve_game(args.game)[1]
    except Exception as e:
        print(f"Error: {e}", file=sys.stderr)
        return 1
    print(f"machine: {describe()}")
    print(f"game: {game}; {args.rounds} rounds of {args.steps} random agent steps, median")
    res = measure(game, args.steps, args.rounds)
    base = res["bare-ale"]["steps_per_s"]
    print()
    print("| environment | steps/s | CPU ms/step | steps/s / bare-ale |")
    print("|---|---:|---:|---:|")
    for name, r in res.items():
        print(f"| {name} | {r['steps_per_s']:,.0f} | {r['cpu_ms']:.3f} | "
              f"{r['steps_per_s'] / base:.2f}x |")  # fmt: skip
    seeded, plain = reset_ms(game)
    print()
    print(f"make_env reset: {seeded:.1f} ms with a seed (ROM reload), {plain:.1f} ms without")
    if "make_env" in res:
        print(f"headline: make_env {res['make_env']['steps_per_s']:,.0f} steps/s = "
              f"{res['make_env']['steps_per_s'] / base:.2f}x bare ale_py")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
