"""Per-env-step overhead: one TrajectoryEntropyVectorWrapper vs N single-env wrappers.

Three vector envs of N sub-environments (default 8 x dm_control/cheetah-run-v0), all
``gymnasium.vector.SyncVectorEnv`` so that the vector loop costs the same:

  * bare: the plain envs;
  * vector: ``TrajectoryEntropyVectorWrapper`` around them (one shared model, one batched
    forward per vector step, pooled training with the default ``train_every=8`` vector steps);
  * singles: each sub-environment wrapped in its own ``TrajectoryEntropyWrapper`` (N models,
    each training every 8 of its own steps, the default).

They step in alternated blocks of vector steps with the same random actions, so machine noise
hits all alike; each block gives a per-env-step time, and the overhead of a wrapper is the median
over blocks minus the bare env's median. Measured twice: frozen (inference only) and training
(after every model's ``learning_starts``). At the end, the held-out NLL of the shared model and
of one single-env model, after the same number of vector steps, shows whether pooling costs
learning.

Run: ``python benchmarks/bench_vector_wrapper.py [--num-envs 8] [--rounds 30]``
"""

from __future__ import annotations

import argparse
import os

# One BLAS thread, like one torch thread: on a shared 2-core machine a second OpenBLAS thread
# spins against other processes and makes small matmuls many times slower. Set before NumPy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import platform
import time
from datetime import UTC, datetime

import numpy as np
import torch
from gymnasium.vector import SyncVectorEnv
from tqdm import tqdm

from terl_wrappers import TrajectoryEntropyVectorWrapper, TrajectoryEntropyWrapper, make_env


def block_times(envs: dict[str, object], actions: np.ndarray, num_envs: int) -> dict[str, float]:
    """Seconds per env step of one block of vector steps, for each env in turn."""
    out = {}
    for name, env in envs.items():
        start = time.perf_counter()
        for action in actions:
            env.step(action)
        out[name] = (time.perf_counter() - start) / (len(actions) * num_envs)
    return out


def measure(envs, rounds: int, block: int, num_envs: int, rng, label: str) -> dict[str, float]:
    """Median per-env-step time over alternated blocks, in microseconds."""
    times: dict[str, list[float]] = {name: [] for name in envs}
    shape = envs["bare"].action_space.shape
    for _ in tqdm(range(rounds), desc=label, leave=False):
        actions = rng.uniform(-1, 1, (block, *shape))
        for name, seconds in block_times(envs, actions, num_envs).items():
            times[name].append(seconds)
    return {name: float(np.median(t)) * 1e6 for name, t in times.items()}


def heldout(env_id: str, steps: int, rng) -> list[np.ndarray]:
    """Random-action transitions (obs, normalized action, next obs, previous action)."""
    env, rows = make_env(env_id, record_statistics=False), []
    obs, _ = env.reset(seed=123)
    prev = np.zeros(env.action_space.shape, np.float32)
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        next_obs, _, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, next_obs, prev))
        obs, prev = next_obs, action
        if terminated or truncated:
            (obs, _), prev = env.reset(), np.zeros_like(prev)
    return [torch.as_tensor(np.stack(c)) for c in zip(*rows, strict=True)]


def nll(model, batch) -> float:
    with torch.no_grad():
        return model.loss(*batch).item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="dm_control/cheetah-run-v0")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=30, help="alternated blocks per phase")
    parser.add_argument("--block", type=int, default=40, help="vector steps per block")
    parser.add_argument("--torch-threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.torch_threads)
    rng = np.random.default_rng(0)
    n = args.num_envs

    def plain():
        return make_env(args.env_id, record_statistics=False)

    bare = SyncVectorEnv([plain] * n)
    vector = TrajectoryEntropyVectorWrapper(SyncVectorEnv([plain] * n), seed=0)
    singles = SyncVectorEnv(
        [lambda i=i: TrajectoryEntropyWrapper(plain(), seed=i) for i in range(n)]
    )
    single_wrappers = singles.envs
    envs = {"bare": bare, "vector": vector, "singles": singles}
    for env in envs.values():
        env.reset(seed=0)

    vector.freeze()
    for wrapper in single_wrappers:
        wrapper.freeze()
    frozen = measure(envs, args.rounds, args.block, n, rng, "frozen")

    vector.unfreeze()
    for wrapper in single_wrappers:
        wrapper.unfreeze()
    warmup = single_wrappers[0].trainer.training.learning_starts
    shape = bare.action_space.shape
    for _ in tqdm(range(warmup), desc="warm-up", leave=False):
        action = rng.uniform(-1, 1, shape)
        vector.step(action)
        singles.step(action)
    updates_before = (vector.trainer.num_updates, single_wrappers[0].trainer.num_updates)
    training = measure(envs, args.rounds, args.block, n, rng, "training")
    vector_steps = warmup + args.rounds * args.block
    updates = (
        vector.trainer.num_updates - updates_before[0],
        sum(w.trainer.num_updates for w in single_wrappers) - n * updates_before[1],
    )
    batch = heldout(args.env_id, 2000, rng)

    def overhead(times, name):
        return times[name] - times["bare"]

    print(f"# TrajectoryEntropyVectorWrapper overhead, {n} x {args.env_id}")
    print(
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {platform.processor() or platform.machine()}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} torch thread(s), "
        f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}"
    )
    print("| per env step (median over blocks) | frozen | training |")
    print("|---|---|---|")
    print(f"| bare SyncVectorEnv | {frozen['bare']:.1f} us | {training['bare']:.1f} us |")
    for name, label in (("vector", "vector wrapper"), ("singles", f"{n} single-env wrappers")):
        print(
            f"| {label}: overhead | {overhead(frozen, name):.1f} us | "
            f"{overhead(training, name):.1f} us |"
        )
    print(
        f"| ratio vector / singles (target <= 0.25) | "
        f"{overhead(frozen, 'vector') / overhead(frozen, 'singles'):.3f} | "
        f"{overhead(training, 'vector') / overhead(training, 'singles'):.3f} |"
    )
    print(
        f"\nModel updates during the training measurement: vector {updates[0]}, singles "
        f"{updates[1]} in all ({args.rounds * args.block} vector steps)."
    )
    print(
        f"Held-out NLL after {vector_steps} vector steps (random actions, 2000 transitions): "
        f"shared model {nll(vector.model, batch):.2f} nats, single-env model of env 0 "
        f"{nll(single_wrappers[0].model, batch):.2f} nats."
    )


if __name__ == "__main__":
    main()
