"""Per-step overhead of TrajectoryEntropyWrapper against the bare env, side by side in one run.

Measures, on one task (default dm_control/cheetah-run-v0) with default wrapper settings:
  * inference overhead: frozen wrapper vs bare env, the two stepped in alternation with the same
    random actions; median per-step time of each, overhead = difference of the medians;
  * inference + amortized online training: unfrozen wrapper past ``learning_starts``, mean
    per-step time minus the bare env's mean;
  * that the defaults learn: the predictor's NLL on held-out transitions before and after.

Run: ``python benchmarks/bench_wrapper_overhead.py [--env-id ID] [--steps N]``
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from terl_wrappers import TrajectoryEntropyWrapper, make_env


def collect(env, steps: int, rng: np.random.Generator) -> list[tuple[np.ndarray, ...]]:
    """Random-action transitions (flat obs, normalized action, next obs, previous action)."""
    out, (obs, _) = [], env.reset(seed=123)
    prev = np.zeros(env.action_space.shape, np.float32)
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        next_obs, _, terminated, truncated, _ = env.step(action)
        out.append((obs, action, next_obs, prev))
        obs, prev = next_obs, action
        if terminated or truncated:
            (obs, _), prev = env.reset(), np.zeros_like(prev)
    return out


def heldout_nll(wrapper: TrajectoryEntropyWrapper, transitions) -> float:
    batch = (torch.as_tensor(np.stack(c)) for c in zip(*transitions, strict=True))
    with torch.no_grad():
        return wrapper.model.loss(*batch).item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="dm_control/cheetah-run-v0")
    parser.add_argument("--steps", type=int, default=5000, help="steps per measurement")
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    bare = make_env(args.env_id, record_statistics=False)
    frozen = TrajectoryEntropyWrapper(make_env(args.env_id, record_statistics=False), seed=0)
    frozen.freeze()
    bare.reset(seed=0)
    frozen.reset(seed=0)
    shape = bare.action_space.shape
    t_bare, t_frozen = [], []
    for _ in range(args.steps):
        action = rng.uniform(-1, 1, shape)
        for env, times in ((bare, t_bare), (frozen, t_frozen)):
            start = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            times.append(time.perf_counter() - start)
            if terminated or truncated:
                env.reset()
    inference_us = (np.median(t_frozen) - np.median(t_bare)) * 1e6

    heldout = collect(make_env(args.env_id, record_statistics=False), 2000, rng)
    training = TrajectoryEntropyWrapper(make_env(args.env_id, record_statistics=False), seed=0)
    nll_before = heldout_nll(training, heldout)
    training.reset(seed=0)
    warmup = training.trainer.training.learning_starts
    for _ in range(warmup):
        _, _, terminated, truncated, _ = training.step(rng.uniform(-1, 1, shape))
        if terminated or truncated:
            training.reset()
    bare.reset(seed=0)
    # Alternate blocks of 100 steps so that machine noise hits both alike.
    spent_train = spent_bare = 0.0
    updates_before = training.trainer.num_updates
    for _ in range(args.steps // 100):
        actions = rng.uniform(-1, 1, (100, *shape))
        for env in (bare, training):
            start = time.perf_counter()
            for action in actions:
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    env.reset()
            elapsed = time.perf_counter() - start
            if env is bare:
                spent_bare += elapsed
            else:
                spent_train += elapsed
    steps = (args.steps // 100) * 100
    training_ms = (spent_train - spent_bare) / steps * 1e3
    updates = training.trainer.num_updates - updates_before
    nll_after = heldout_nll(training, heldout)

    print(f"# TERL wrapper overhead on {args.env_id}")
    print(
        f"machine: {platform.processor() or platform.machine()}, torch threads "
        f"{torch.get_num_threads()}, torch {torch.__version__}"
    )
    print("| measurement | value | target |")
    print("|---|---|---|")
    print(f"| bare env step, median | {np.median(t_bare) * 1e6:.1f} us | |")
    print(f"| frozen wrapper step, median | {np.median(t_frozen) * 1e6:.1f} us | |")
    print(f"| inference overhead, median | {inference_us:.1f} us/step | <= 60 us |")
    print(f"| inference + amortized training, mean | {training_ms:.3f} ms/step | <= 1.5 ms |")
    print(f"| updates during the training measurement | {updates} over {steps} steps | |")
    print(
        f"| held-out NLL before -> after {warmup + steps} steps | "
        f"{nll_before:.2f} -> {nll_after:.2f} nats | falls |"
    )


if __name__ == "__main__":
    main()
