"""Stable-Baselines3 PPO with TERL, and VecNormalize where it belongs: outside TERL.

The stack, inside out (docs/tutorials/ppo.md says why):

    make_vec_env's Monitor      -> rollout/ep_rew_mean: the raw return
    TerlVecEnvWrapper           -> the shaped reward, from one model shared by the sub-envs
    VecNormalize                -> PPO's normalized observations and rewards

With ``VecNormalize`` inside TERL instead, TERL's "raw" reward would be the normalized one and
its predictor would learn on normalized observations (the wrapper warns when it sees a
normalizer inside it). SB3's PPO clips its Gaussian actions to the action space before
``step``, so TERL scores the actions the env really gets.

Run: ``python examples/sb3_ppo_terl.py --env-id HalfCheetah-v5 --total-timesteps 50000``;
logs go to ``--log-dir`` (TensorBoard and CSV).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize

from terl_wrappers import make_env
from terl_wrappers.integrations.sb3 import TerlCallback, TerlVecEnvWrapper


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="dm_control/walker-walk-v0")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--total-timesteps", type=int, default=50_000)
    parser.add_argument("--n-steps", type=int, default=512, help="PPO's steps per sub-env")
    parser.add_argument("--batch-size", type=int, default=64, help="PPO's minibatch size")
    parser.add_argument("--alpha", type=float, default=1e-2, help="TERL's weight of log q")
    parser.add_argument(
        "--terl-learning-starts", type=int, default=1_000, help="pooled transitions first"
    )
    parser.add_argument("--episode-steps", type=int, help="time limit per episode")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--log-dir", type=Path, default=Path("runs/sb3_ppo_terl"))
    parser.add_argument("--torch-threads", type=int, default=1)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Train, save the agent, the normalizer's statistics and the TERL model; a summary."""
    args = parse_args(argv)
    torch.set_num_threads(args.torch_threads)
    limit = {"max_episode_steps": args.episode_steps} if args.episode_steps else {}
    venv = make_vec_env(
        lambda: make_env(args.env_id, record_statistics=False, **limit),
        n_envs=args.n_envs,
        seed=args.seed,
    )
    terl = TerlVecEnvWrapper(
        venv, alpha=args.alpha, learning_starts=args.terl_learning_starts, seed=args.seed
    )
    venv = VecNormalize(terl, gamma=0.99)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    model.set_logger(configure(str(args.log_dir), ["csv", "tensorboard"]))
    callback = TerlCallback()
    model.learn(args.total_timesteps, callback=callback)
    args.log_dir.mkdir(parents=True, exist_ok=True)
    model.save(args.log_dir / "ppo.zip")
    venv.save(str(args.log_dir / "vec_normalize.pkl"))
    terl.save(args.log_dir / "terl_model.pt")
    summary = {
        "steps": float(model.num_timesteps),
        "terl_updates": float(terl.trainer.num_updates),
        # SB3's Monitor sits inside TERL and VecNormalize: these are raw returns.
        "mean_raw_return": float(np.mean([e["r"] for e in model.ep_info_buffer] or [np.nan])),
    }
    print(f"SB3 PPO + TERL on {args.env_id}: {summary}; logs in {args.log_dir}")
    return summary


if __name__ == "__main__":
    main()
