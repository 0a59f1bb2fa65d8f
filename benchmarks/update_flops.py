"""Matrix-product FLOPs per environment step of each SAC variant's updates, counted by torch.

The speed targets compare env steps per second, so they hide how much arithmetic each code does
per step. This counts it: torch's ``FlopCounterMode`` (matrix products, forward and backward)
around the real ``update`` of each project script, built by the script's own ``main`` and
captured before its loop starts, on a replay buffer of random cheetah-run transitions. One
update with the actor step and one without are counted and averaged (the scripts update the
actor every second step).

CleanRL's ``sac_continuous_action.py`` cannot be imported (it runs at import), so its schedule is
rebuilt here from its source, with its network shapes: per env step one critic update (the
actor at s', both target critics, both critics with their backward), and every second step two
actor updates (the actor and both critics with the backward through the critics' weights, as
CleanRL does not freeze them, then the actor again without gradient for the temperature).

    python benchmarks/update_flops.py [--env-id dm_control/cheetah-run-v0]

Prints a Markdown table; nothing is written.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from terl_wrappers.layers import mlp

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ("sac.py", "sac_terl.py", "sac_lzsac.py", "sac_rpc.py")
BATCH = 256
HIDDEN = 256


def count(fn: Callable[[], object]) -> int:
    """Matrix-product FLOPs of one call of ``fn`` (forward and backward)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def script_flops(script: str, env_id: str, output_dir: str) -> tuple[float, int, int]:
    """(FLOPs per env step, obs dim, action dim) of a project script's ``update``."""
    spec = importlib.util.spec_from_file_location(script[:-3], ROOT / "cleanrl_scripts" / script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    captured: dict[str, object] = {}

    class Captured(Exception):
        """Raised by the stand-in loop once the script has built everything."""

    def capture(args: object, **parts: object) -> None:
        captured.update(parts)
        raise Captured

    module.train = capture
    args = module.Args(env_id=env_id, output_dir=output_dir, progress=False)
    try:
        module.main(args)
    except Captured:
        pass
    replay, update, env = captured["replay"], captured["update"], captured["env"]
    obs_dim, action_dim = env.observation_space.shape[0], captured["scaler"].dim
    rng = np.random.default_rng(0)
    for step in range(2 * BATCH):
        obs, next_obs = rng.standard_normal((2, obs_dim), dtype=np.float32)
        action, prev_action = rng.uniform(-1, 1, (2, action_dim)).astype(np.float32)
        replay.add(obs, action, float(rng.random()), next_obs, False, prev_action, step % 100)
    actor_step, critic_step = count(lambda: update(0)), count(lambda: update(1))
    return (actor_step + critic_step) / 2, obs_dim, action_dim


def cleanrl_flops(obs_dim: int, action_dim: int) -> float:
    """FLOPs per env step of CleanRL's SAC schedule with its network shapes."""

    # CleanRL's critics and actor have the project's MLP shapes (its actor's two heads are one
    # 2 * action_dim head here, the same products).
    qf1, qf2, qf1_target, qf2_target = (
        mlp(obs_dim + action_dim, HIDDEN, 1, num_layers=3) for _ in range(4)
    )
    actor = mlp(obs_dim, HIDDEN, 2 * action_dim, num_layers=3)
    obs, next_obs = torch.randn(BATCH, obs_dim), torch.randn(BATCH, obs_dim)
    action = torch.rand(BATCH, action_dim) * 2 - 1

    def policy(x: torch.Tensor) -> torch.Tensor:
        mean, log_std = actor(x).chunk(2, dim=-1)
        return torch.tanh(mean + log_std.exp() * torch.randn_like(mean))

    def critic_update() -> None:
        with torch.no_grad():
            next_action = policy(next_obs)
            qf1_target(torch.cat([next_obs, next_action], 1))
            qf2_target(torch.cat([next_obs, next_action], 1))
        x = torch.cat([obs, action], 1)
        (qf1(x).pow(2).mean() + qf2(x).pow(2).mean()).backward()

    def actor_update() -> None:
        x = torch.cat([obs, policy(obs)], 1)
        torch.min(qf1(x), qf2(x)).mean().backward()
        with torch.no_grad():
            policy(obs)  # the temperature's loss samples the actor again

    # Per two env steps: two critic updates and two actor updates (every second step, twice).
    return (2 * count(critic_update) + 2 * count(actor_update)) / 2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="dm_control/cheetah-run-v0")
    args = parser.parse_args()
    torch.manual_seed(0)
    rows = []
    with tempfile.TemporaryDirectory() as output_dir:
        for script in SCRIPTS:
            flops, obs_dim, action_dim = script_flops(script, args.env_id, output_dir)
            rows.append((script, flops))
    rows.insert(
        0, ("CleanRL sac_continuous_action.py (its schedule)", cleanrl_flops(obs_dim, action_dim))
    )
    cleanrl = rows[0][1]
    print(f"{args.env_id}: obs {obs_dim}, action {action_dim}, batch {BATCH}, hidden {HIDDEN}\n")
    print("| code | GFLOP per env step | vs CleanRL |\n|---|---:|---:|")
    for name, flops in rows:
        print(f"| {name} | {flops / 1e9:.3f} | {flops / cleanrl:.2f}x |")


if __name__ == "__main__":
    main()
