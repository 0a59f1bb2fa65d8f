"""Speed of ``terl/H1Walk-v0`` against raw MuJoCo stepping of the same model.

Three loops over the same pre-drawn uniform random actions, resetting when the robot falls:

- ``raw mj_step``: ``data.ctrl[:] = ctrl; mujoco.mj_step(model, data, nstep=10)`` on the env's own
  compiled model (position actuators, floor, sensor), ctrl mapped from the action as the env does;
- ``H1WalkEnv.step``: the env itself (action checks, the extra ``mj_forward``, the reward);
- ``gym.make(...).step``: the registered id, with Gymnasium's TimeLimit, OrderEnforcing and
  PassiveEnvChecker wrappers.

Each loop runs ``--rounds`` times, interleaved, and the best round counts (least disturbed by
other processes). Run from the repository root::

    MENAGERIE_ROOT=../shared/menagerie python benchmarks/bench_h1_walk.py
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import mujoco
import numpy as np

import terl_wrappers.envs  # noqa: F401 (registers terl/H1Walk-v0)
from terl_wrappers.envs.h1_walk import ENV_ID, FRAME_SKIP, TERMINATION_HEIGHT, H1WalkEnv


def raw_loop(env: H1WalkEnv, actions: np.ndarray) -> Callable[[], None]:
    """MuJoCo alone: the env's model, a fresh MjData, 10 substeps per action."""
    model = env.model
    data = mujoco.MjData(model)
    key = model.key("home").id
    mujoco.mj_resetDataKeyframe(model, data, key)
    ctrls = np.stack([env.action_to_ctrl(a) for a in actions])

    def run() -> None:
        for ctrl in ctrls:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, nstep=FRAME_SKIP)
            if data.qpos[2] < TERMINATION_HEIGHT:
                mujoco.mj_resetDataKeyframe(model, data, key)

    return run


def env_loop(env: gym.Env, actions: np.ndarray) -> Callable[[], None]:
    """A Gymnasium env stepped with the same actions, reset when an episode ends."""
    env.reset(seed=0)

    def run() -> None:
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="control steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds per loop; best counts")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actions")
    args = parser.parse_args()
    if args.steps <= 0 or args.rounds <= 0:
        parser.error("--steps and --rounds must be positive")

    env = H1WalkEnv()
    made = gym.make(ENV_ID)
    rng = np.random.default_rng(args.seed)
    actions = rng.uniform(-1.0, 1.0, size=(args.steps, env.action_space.shape[0]))
    actions = actions.astype(np.float32)
    loops = {
        "raw mj_step(nstep=10)": raw_loop(env, actions),
        "H1WalkEnv.step": env_loop(env, actions),
        f"gym.make({ENV_ID!r}).step": env_loop(made, actions),
    }
    for run in loops.values():  # warm up caches and the allocator
        run()
    best = dict.fromkeys(loops, float("inf"))
    for _ in range(args.rounds):
        for name, run in loops.items():
            start = time.perf_counter()
            run()
            best[name] = min(best[name], time.perf_counter() - start)

    raw_name = next(iter(loops))
    print(
        f"H1 Walk, {args.steps} control steps ({FRAME_SKIP} physics steps each), "
        f"best of {args.rounds} rounds"
    )
    print(f"| {'loop':<34} | {'steps/s':>8} | {'us/step':>8} | {'cost vs raw':>11} |")
    print(f"|{'-' * 36}|{'-' * 10}|{'-' * 10}|{'-' * 13}|")
    for name, seconds in best.items():
        ratio = seconds / best[raw_name]
        print(
            f"| {name:<34} | {args.steps / seconds:>8.0f} | {1e6 * seconds / args.steps:>8.1f} "
            f"| {ratio:>10.2f}x |"
        )
    ratio = best["H1WalkEnv.step"] / best[raw_name]
    verdict = "within" if ratio <= 2.0 else "NOT within"
    print(f"env / raw step cost: {ratio:.2f}x ({verdict} the 2x target)")
    env.close()
    made.close()


if __name__ == "__main__":
    main()
