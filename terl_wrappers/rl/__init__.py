"""The SAC core shared by the CleanRL-style scripts, one module a concept.

* ``args``: the flags every script shares (:class:`SACArgs`);
* ``networks``, ``optim``, ``replay``, ``sequence_prior``: actor, critics and encoders, the lean
  Adam, the replay buffer, LZ-SAC's compression cost;
* ``policy``: what a trained run acts with, the encoder it runs on, ``model.pt``;
* ``evaluation``: evaluation episodes and their trajectories;
* ``checkpoint``: ``checkpoint.pt``, everything ``--resume`` needs;
* ``run_folder``: the run's folder and the outputs a finished run writes there;
* ``logger``, ``tracking``: TensorBoard scalars and the progress bar, Weights & Biases;
* ``environments``, ``torch_setup``: the envs a run acts in, torch's seed, threads and device;
* ``external``: policies of other libraries.

The dual step of the scripts' temperatures and constraints is :mod:`terl_wrappers.dual_ascent`'s,
shared with the TERL wrappers.
"""

from terl_wrappers.dual_ascent import dual_step
from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.checkpoint import RunCheckpoint, load_checkpoint, save_checkpoint
from terl_wrappers.rl.environments import episode_seed, make_envs, record_training_video
from terl_wrappers.rl.evaluation import EVAL_SEED, EvalResult, evaluate
from terl_wrappers.rl.logger import RunLogger
from terl_wrappers.rl.networks import (
    GaussianEncoder,
    SquashedGaussianActor,
    TwinQ,
    gaussian_kl,
    soft_update,
)
from terl_wrappers.rl.optim import LeanAdam
from terl_wrappers.rl.policy import Policy, load_policy, save_policy
from terl_wrappers.rl.replay import Batch, ReplayBuffer
from terl_wrappers.rl.run_folder import RunFolder, write_run_outputs, write_summary
from terl_wrappers.rl.sequence_prior import CompressionCost
from terl_wrappers.rl.torch_setup import setup_torch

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
    "gaussian_kl",
    "load_checkpoint",
    "load_policy",
    "make_envs",
    "record_training_video",
    "save_checkpoint",
    "save_policy",
    "setup_torch",
    "soft_update",
    "write_run_outputs",
    "write_summary",
]
