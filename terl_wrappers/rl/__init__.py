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
from terl_wrappers.rl.networks import SquashedGaussianActor, TwinQ, soft_update
from terl_wrappers.rl.replay import Batch, ReplayBuffer
from terl_wrappers.rl.run import RunFolder, RunLogger, setup_torch

__all__ = [
    "ActionScaler",
    "Batch",
    "EvalResult",
    "Policy",
    "ReplayBuffer",
    "RunFolder",
    "RunLogger",
    "SACArgs",
    "SquashedGaussianActor",
    "TwinQ",
    "episode_seed",
    "evaluate",
    "load_checkpoint",
    "load_policy",
    "save_checkpoint",
    "save_policy",
    "setup_torch",
    "soft_update",
    "write_summary",
]
