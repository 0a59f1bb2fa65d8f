"""The SAC core shared by the CleanRL-style scripts: networks, replay, evaluation, checkpoints."""

from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.common import (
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
from terl_wrappers.rl.networks import (
    GaussianEncoder,
    SquashedGaussianActor,
    TwinQ,
    gaussian_kl,
    soft_update,
)
from terl_wrappers.rl.optim import LeanAdam, dual_step
from terl_wrappers.rl.replay import Batch, ReplayBuffer
from terl_wrappers.rl.run import (
    EVAL_SEED,
    RunCheckpoint,
    RunFolder,
    RunLogger,
    finish,
    make_envs,
    record_training_video,
    setup_torch,
)
from terl_wrappers.rl.sequence_prior import CompressionCost

__all__ = [
    "EVAL_SEED",
    "Batch",
    "CompressionCost",
    "EvalResult",
    "GaussianEncoder",
    "LeanAdam",
    "Policy",
    "ReplayBuffer",
    "RunCheckpoint",
    "RunFolder",
    "RunLogger",
    "SACArgs",
    "SquashedGaussianActor",
    "TwinQ",
    "dual_step",
    "episode_seed",
    "evaluate",
    "finish",
    "gaussian_kl",
    "load_checkpoint",
    "load_policy",
    "make_envs",
    "record_training_video",
    "save_checkpoint",
    "save_policy",
    "setup_torch",
    "soft_update",
    "write_summary",
]
