"""Matrix-product FLOPs per environment step of each SAC variant, counted by torch.

The speed targets compare env steps per second, so they hide how much arithmetic each code does
per step. This counts it: torch's ``FlopCounterMode`` (matrix products, forward and backward)
around two short real runs of each project script (its own ``main``, its own loop) that differ
only in how many steps they train after ``learning_starts``; the difference over the extra
steps is the arithmetic of one env step of training: the updates (the actor every second step)
and the acting. Both runs end with the same one-episode evaluation, which cancels. Work that a
script does in NumPy (e.g. acting through a NumPy copy of the actor) is not counted.

CleanRL's ``sac_continuous_action.py`` cannot be imported (it runs at import), so its schedule is
rebuilt here from its source, with its network shapes: per env step one critic update (the
actor at s', both target critics, both critics with their backward), and every second step two
actor updates (the actor and both critics with the backward through the critics' weights, as
CleanRL does not freeze them, then the actor again without gradient for the temperature).

    python benchmarks/update_flops.py [--env-id dm_control/cheetah-run-v0] [--scripts sac.py ...]

Prints a Markdown table; nothing is written. ``flops_per_step()`` is what
``bench_sac_speed.py`` multiplies by each script's steps per second.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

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


def _load_script(script: str):
    spec = importlib.util.spec_from_file_location(script[:-3], ROOT / "cleanrl_scripts" / script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


#: Steps trained after learning_starts by the shorter and the longer run (both even: the actor
#: updates every second step).
SHORT, LONG = 4, 12


def script_flops(script: str, env_id: str, output_dir: str) -> float:
    """FLOPs per env step of a project script, from two real runs.

    A first, uncounted short run warms what the code does once per process (the critics' head
    checks its fast backward against the batched product at its first call), so that both
    counted runs do the same per-step work.
    """
    module = _load_script(script)
    totals = []
    for run, extra in enumerate((SHORT, SHORT, LONG)):
        args = module.Args(
            env_id=env_id,
            output_dir=output_dir,
            run_name=f"{script[:-3]}-{run}-{extra}",
            progress=False,
            learning_starts=BATCH,
            batch_size=BATCH,
            total_timesteps=BATCH + extra,
            eval_every=10**9,
            eval_episodes=1,
            checkpoint_every=10**9,
            max_episode_steps=20,
            torch_threads=1,
        )
        with contextlib.redirect_stdout(io.StringIO()):  # the scripts' own reports
            totals.append(count(lambda args=args: module.main(args)))
    return (totals[2] - totals[1]) / (LONG - SHORT)


def flops_per_step(
    env_id: str = "dm_control/cheetah-run-v0", scripts: Sequence[str] = SCRIPTS
) -> dict[str, float]:
    """FLOPs per env step of CleanRL's schedule (key ``"cleanrl"``) and of each of ``scripts``
    (file names in ``cleanrl_scripts/``, keyed so)."""
    unknown = sorted(set(scripts) - set(SCRIPTS))
    if unknown:
        raise ValueError(f"unknown scripts {unknown}; known: {', '.join(SCRIPTS)}")
    from terl_wrappers.envs import make_env

    env = make_env(env_id)
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    env.close()
    torch.manual_seed(0)
    flops: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as output_dir:
        for script in scripts:
            flops[script] = script_flops(script, env_id, output_dir)
    return {"cleanrl": cleanrl_flops(obs_dim, action_dim), **flops}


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="dm_control/cheetah-run-v0")
    parser.add_argument(
        "--scripts", nargs="+", default=list(SCRIPTS), choices=SCRIPTS, help="scripts to count"
    )
    args = parser.parse_args(argv)
    flops = flops_per_step(args.env_id, args.scripts)
    cleanrl = flops["cleanrl"]
    print(f"{args.env_id}: batch {BATCH}, hidden {HIDDEN}\n")
    print("| code | GFLOP per env step | vs CleanRL |\n|---|---:|---:|")
    for name, value in flops.items():
        label = "CleanRL sac_continuous_action.py (its schedule)" if name == "cleanrl" else name
        print(f"| {label} | {value / 1e9:.3f} | {value / cleanrl:.2f}x |")


if __name__ == "__main__":
    main()
