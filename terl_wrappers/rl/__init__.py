"""The SAC core shared by the CleanRL-style scripts: networks, replay, evaluation, checkpoints."""

from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.common import (
    ActionScaler,
    EvalResult,
    Policy,
    episode_seed,
    evaluate,
    load_checkpoint,
    load_policy,
    save_checkpoint,
    save_policy,
    write_summary,
)
from terl_wrappers.rl.loop import EVAL_SEED, Stats, finish, make_envs, train
from terl_wrappers.rl.networks import (
    GaussianEncoder,
    SquashedGaussianActor,
    TwinQ,
    gaussian_kl,
    soft_update,
)
from terl_wrappers.rl.optim import LeanAdam, dual_step
from terl_wrappers.rl.replay import Batch, ReplayBuffer
from terl_wrappers.rl.run import RunFolder, RunLogger, setup_torch
from terl_wrappers.rl.sequence_prior import CompressionCost

__all__ = [
    "EVAL_SEED",
    "ActionScaler",
    "Batch",
    "CompressionCost",
    "EvalResult",
    "GaussianEncoder",
    "LeanAdam",
    "Policy",
    "ReplayBuffer",
    "RunFolder",
    "RunLogger",
    "SACArgs",
    "SquashedGaussianActor",
    "Stats",
    "TwinQ",
    "dual_step",
    "episode_seed",
    "evaluate",
    "finish",
    "gaussian_kl",
    "load_checkpoint",
    "load_policy",
    "make_envs",
    "save_checkpoint",
    "save_policy",
    "setup_torch",
    "soft_update",
    "train",
    "write_summary",
]
