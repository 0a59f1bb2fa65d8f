"""Stable-Baselines3 SAC with TERL on a DeepMind Control task, rewards relabeled at update time.

Four sub-environments share one TERL model (``TerlVecEnvWrapper``: one batched forward per
step, training on the pooled transitions). ``TerlReplayBuffer`` stores raw rewards and
recomputes ``r* = r + alpha * log q`` with the current model for every sampled batch, as the
paper does; ``TerlCallback`` puts the shaped and the raw return next to SB3's
``rollout/ep_rew_mean`` (which is the raw one: make_vec_env's Monitor sits inside the TERL
wrapper).

Run: ``python examples/sb3_sac_dmc.py --total-timesteps 20000``; logs go to ``--log-dir``
(TensorBoard and CSV).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from terl_wrappers import make_env, paper_alpha
from terl_wrappers.integrations.sb3 import TerlCallback, TerlReplayBuffer, TerlVecEnvWrapper


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="dm_control/cheetah-run-v0")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--total-timesteps", type=int, default=20_000)
    parser.add_argument("--learning-starts", type=int, default=2_000, help="SAC's random steps")
    parser.add_argument(
        "--terl-learning-starts",
        type=int,
        default=1_000,
        help="pooled transitions before TERL trains",
    )
    parser.add_argument("--episode-steps", type=int, default=1000, help="time limit per episode")
    parser.add_argument("--alpha", type=float, default=None, help="default: the paper's")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--log-dir", type=Path, default=Path("runs/sb3_sac_terl"))
    parser.add_argument("--torch-threads", type=int, default=1)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Train, save the agent and the TERL model, and return a short summary."""
    args = parse_args(argv)
    torch.set_num_threads(args.torch_threads)
    alpha = paper_alpha(args.env_id) if args.alpha is None else args.alpha
    venv = make_vec_env(
        lambda: make_env(
            args.env_id, record_statistics=False, max_episode_steps=args.episode_steps
        ),
        n_envs=args.n_envs,
        seed=args.seed,
        monitor_dir=str(args.log_dir / "monitor"),
    )
    venv = TerlVecEnvWrapper(
        venv, alpha=alpha, learning_starts=args.terl_learning_starts, seed=args.seed
    )
    model = SAC(
        "MlpPolicy",
        venv,
        learning_starts=args.learning_starts,
        replay_buffer_class=TerlReplayBuffer,
        seed=args.seed,
        verbose=1,
    )
    model.set_logger(configure(str(args.log_dir), ["stdout", "csv", "tensorboard"]))
    callback = TerlCallback()
    model.learn(args.total_timesteps, callback=callback, log_interval=args.n_envs)
    model.save(args.log_dir / "sac.zip")
    venv.save(args.log_dir / "terl_model.pt")
    summary = {
        "sac_updates": model._n_updates,
        "terl_updates": venv.trainer.num_updates,
        "episodes": model._episode_num,
    }
    print(summary)
    return summary


if __name__ == "__main__":
    main()
