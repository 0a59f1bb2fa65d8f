"""The outer loop every SAC-based script shares: act, store, update, log, evaluate, checkpoint.

A script builds its networks and writes its ``update(global_step)`` (the algorithm: which losses,
in which order); :func:`train` runs the same environment loop around it for all of them, so that
evaluation, checkpoints, resume and outputs behave identically across sac.py, sac_terl.py,
sac_lzsac.py and sac_rpc.py.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from terl_wrappers.envs import make_env
from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.common import (
    ActionScaler,
    EvalResult,
    Policy,
    episode_seed,
    evaluate,
    load_checkpoint,
    save_checkpoint,
    save_policy,
    write_summary,
)
from terl_wrappers.rl.replay import ReplayBuffer
from terl_wrappers.rl.run import RunFolder, RunLogger

EVAL_SEED = 10**6
"""Reset seed of the first evaluation episode (the same episodes at every evaluation)."""

Statistic = float | torch.Tensor | Callable[[], float | torch.Tensor]
"""A logged value: a number, a tensor, or a callable that gives one when it is logged."""
Stats = dict[str, Statistic]
"""What a script's ``update`` returns: TensorBoard tag to :data:`Statistic`."""
Update = Callable[[int], Stats]
EvalScalars = Callable[[EvalResult], dict[str, float]]


def make_envs(args: SACArgs) -> tuple[gym.Env[Any, Any], gym.Env[Any, Any], ActionScaler]:
    """The training env, a separate evaluation env, and the action scaler of ``args.env_id``.

    Raises:
        TypeError: If the task's action space is not a Box.
        ValueError: If an action bound is infinite.
    """
    kwargs = {"max_episode_steps": args.max_episode_steps} if args.max_episode_steps else {}
    env = make_env(args.env_id, **kwargs)
    eval_env = make_env(args.env_id, **kwargs)
    return env, eval_env, ActionScaler(env.action_space)


def _next_multiple(step: int, every: int) -> int:
    return (step // every + 1) * every


def train(
    args: SACArgs,
    *,
    folder: RunFolder,
    env: gym.Env[Any, Any],
    eval_env: gym.Env[Any, Any],
    scaler: ActionScaler,
    policy: Policy,
    replay: ReplayBuffer,
    stateful: dict[str, Any],
    np_rng: np.random.Generator,
    update: Update,
    evaluation_scalars: EvalScalars | None = None,
) -> tuple[EvalResult, dict[str, float]]:
    """Run the environment loop around a script's ``update`` and return the final evaluation.

    Uniformly random actions until ``args.learning_starts``, then the stochastic policy, with one
    call of ``update(global_step)`` per env step. Every training episode is reset with its own
    seed, and checkpoints are written at the first episode end after every
    ``args.checkpoint_every`` steps, so ``--resume`` replays exactly what the uninterrupted run
    would have done.

    Args:
        args: The run's arguments.
        folder: The run folder (logs and the checkpoint go there).
        env: Training env (flat observations).
        eval_env: Evaluation env, the same task.
        scaler: Maps the policy's ``[-1, 1]`` actions onto the env's bounds.
        policy: What acts.
        replay: Where transitions go (the script's ``update`` samples from it).
        stateful: Every module, optimizer and tensor a checkpoint must hold.
        np_rng: The generator of the random warm-up actions (checkpointed).
        update: One gradient step at ``global_step``; returns scalars for TensorBoard. Tensors
            are read, and callables called, only every ``args.log_every`` steps, so the loop
            neither waits on a device nor computes statistics it does not log.
        evaluation_scalars: More scalars from an evaluation (e.g. TERL's bits per step),
            logged under the same step.

    Returns:
        The final evaluation and its extra scalars.
    """
    start_step, episode = 0, 0
    if args.resume:
        start_step, episode = load_checkpoint(
            folder.checkpoint, stateful=stateful, replay=replay, np_rng=np_rng
        )
    log = RunLogger(folder, args, start_step, resumed=args.resume)
    action_dim = scaler.dim

    obs, _ = env.reset(seed=episode_seed(args.seed, episode))
    prev_action = np.zeros(action_dim, np.float32)
    episode_return, episode_length = 0.0, 0
    next_checkpoint = _next_multiple(start_step, args.checkpoint_every)
    stats: Stats = {}
    result, extra = None, {}
    for global_step in range(start_step, args.total_timesteps):
        step = global_step + 1  # env steps taken, the x-axis of every log
        if global_step < args.learning_starts:
            action = np_rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)
        else:
            action = policy.act(obs, deterministic=False)
        next_obs, reward, terminated, truncated, _ = env.step(scaler.to_env(action))
        replay.add(obs, action, reward, next_obs, terminated, prev_action, episode_length)
        obs, prev_action = next_obs, action
        episode_return += float(reward)
        episode_length += 1

        if global_step >= args.learning_starts:
            stats.update(update(global_step))

        if step % args.log_every == 0:
            log.scalars(step, stats)
            log.sps(step)
        if step % args.eval_every == 0 or step == args.total_timesteps:
            result = evaluate(policy, eval_env, scaler, args.eval_episodes, seed=EVAL_SEED)
            extra = evaluation_scalars(result) if evaluation_scalars else {}
            log.evaluation(step, result.returns)
            log.scalars(step, extra)
        log.progress.update(1)

        if terminated or truncated:
            log.episode(step, episode_return, episode_length)
            episode += 1
            obs, _ = env.reset(seed=episode_seed(args.seed, episode))
            prev_action = np.zeros(action_dim, np.float32)
            episode_return, episode_length = 0.0, 0
            if next_checkpoint <= step < args.total_timesteps:
                save_checkpoint(
                    folder.checkpoint,
                    step=step,
                    episode=episode,
                    args=args,
                    stateful=stateful,
                    replay=replay,
                    np_rng=np_rng,
                )
                next_checkpoint = _next_multiple(step, args.checkpoint_every)
    if result is None:  # resumed at or past --total-timesteps (it was lowered): evaluate now
        result = evaluate(policy, eval_env, scaler, args.eval_episodes, seed=EVAL_SEED)
        extra = evaluation_scalars(result) if evaluation_scalars else {}
        log.evaluation(start_step, result.returns)
        log.scalars(start_step, extra)
    log.close()
    return result, extra


def finish(
    args: SACArgs,
    script: str,
    *,
    folder: RunFolder,
    policy: Policy,
    result: EvalResult,
    encoder: dict[str, Any] | None = None,
    policy_extra: dict[str, Any] | None = None,
    summary_extra: dict[str, Any] | None = None,
    message: str = "",
) -> dict[str, Any]:
    """Write the run's outputs (``model.pt``, trajectories, ``summary.json``) and say where.

    Args:
        args: The run's arguments.
        script: The script's name, recorded as the algorithm.
        folder: The run folder.
        policy: The trained policy.
        result: The final evaluation.
        encoder: How :func:`~terl_wrappers.rl.load_policy` rebuilds ``policy.encoder``.
        policy_extra: More state for ``model.pt`` (e.g. the whole entropy model).
        summary_extra: More numbers for ``summary.json``.
        message: Appended to the first printed line (what else the run learned).

    Returns:
        The summary.
    """
    save_policy(
        folder.model,
        policy,
        algorithm=script,
        env_id=args.env_id,
        encoder=encoder,
        extra=policy_extra,
    )
    result.save(folder.trajectories)
    summary = {
        "algorithm": script,
        "env_id": args.env_id,
        "seed": args.seed,
        "steps": args.total_timesteps,
        "eval_return_mean": result.mean_return,
        "eval_return_std": float(result.returns.std()),
        **(summary_extra or {}),
    }
    write_summary(folder.summary, summary)
    print(
        f"{script} on {args.env_id}: final evaluation return {result.mean_return:.1f} "
        f"+- {result.returns.std():.1f} over {args.eval_episodes} episodes{message}\n"
        f"  logs:         tensorboard --logdir {folder.path}\n"
        f"  plots:        terl plot learning {folder.path} --tag charts/episodic_return "
        f"-o {folder.path / 'returns'}\n"
        f"  policy:       {folder.model}\n"
        f"  trajectories: {folder.trajectories}"
    )
    return summary
