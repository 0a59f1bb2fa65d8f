"""LZ-SAC (Saanum et al., NeurIPS 2023) on the TERL paper's SAC core, in one file (CleanRL style).

LZ-SAC replaces SAC's uniform action prior with a sequence prior: actions that keep the agent's
action sequence compressible are rewarded. With ``cost(a_seq, a)`` the (negative) number of bytes
``a`` adds to the lz4-compressed history ``a_seq`` of the last L actions (L drawn in [3, 49] at
every update), the critic's target and the actor's loss become

    y = r + gamma * (min_i Q'_i(s', a') - beta log pi(a'|s') + beta cost(a_{t-L+1..t}, a')),
    J_pi = E[ beta log pi(a~|s) - Q(s, a~) - beta cost(a_{t-L..t-1}, a~) ],   a~ ~ pi(.|s).

The histories are windows of consecutive replayed actions that never reach into another
episode. The cost is piecewise constant in the action, so it passes no gradient to the actor:
in J_pi it shifts the loss, not the update. Unlike the original code, the temperature is
learned as in our SAC, the targets start as copies of the critics, and the compression runs
batched from one buffer.

    python cleanrl_scripts/sac_lzsac.py --env-id dm_control/cheetah-run-v0 --total-timesteps 1000000
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import tyro
from torch import nn

from terl_wrappers.rl import (
    EVAL_SEED,
    CompressionCost,
    LeanAdam,
    Policy,
    ReplayBuffer,
    RunCheckpoint,
    RunFolder,
    RunLogger,
    SACArgs,
    SquashedGaussianActor,
    TwinQ,
    dual_step,
    episode_seed,
    evaluate,
    make_envs,
    record_training_video,
    setup_torch,
    soft_update,
    write_run_outputs,
)

SCRIPT = "sac_lzsac"


@dataclass
class Args(SACArgs):
    """LZ-SAC on the SAC core (see SACArgs for the SAC fields)."""

    codec: Literal["lz4", "zlib", "bz2"] = "lz4"
    """compressor of the action history (lz4 frames, as the original; zlib and bz2 are slower)"""
    history_min: int = 3
    """shortest action history L (drawn uniformly in [history_min, history_max] per update)"""
    history_max: int = 49
    """longest action history L"""
    quantization: float = 100.0
    """actions are compressed as floor(quantization * a), as float32"""

    def validate(self) -> None:
        super().validate()
        if not 1 <= self.history_min <= self.history_max:
            raise ValueError("need 1 <= --history-min <= --history-max")


def main(args: Args) -> dict[str, float]:
    args.validate()
    device = setup_torch(args)
    folder = RunFolder(args, SCRIPT)
    np_rng = np.random.default_rng(args.seed)

    env, eval_env, action_normalizer = make_envs(args)
    obs_dim, action_dim = env.observation_space.shape[0], action_normalizer.dim
    cost = CompressionCost(args.codec, args.quantization)

    # ---- networks: SAC's (actor on the raw state, fused twin critics and their targets).
    actor = SquashedGaussianActor(
        obs_dim, action_dim, args.hidden_dim, args.actor_log_std_min, args.actor_log_std_max
    ).to(device)
    critic = TwinQ(obs_dim, action_dim, args.hidden_dim).to(device)
    critic_target = TwinQ(obs_dim, action_dim, args.hidden_dim).to(device)
    critic_target.load_state_dict(critic.state_dict())
    critic_target.requires_grad_(False)
    policy = Policy(actor)

    log_temperature = torch.tensor(math.log(args.init_temperature), device=device)
    log_temperature.requires_grad_(args.autotune_temperature)
    target_entropy = -float(action_dim)
    # LeanAdam is torch.optim.Adam(fused=True), bit for bit, with less bookkeeping around the
    # kernel: SAC's many small optimizer steps spend much of their time there (rl/optim.py).
    actor_optimizer = LeanAdam(actor.parameters(), lr=args.policy_lr)
    critic_optimizer = LeanAdam(critic.parameters(), lr=args.q_lr)
    temperature_optimizer = LeanAdam([log_temperature], lr=args.temperature_lr)
    rb = ReplayBuffer(obs_dim, action_dim, args.buffer_size, device, seed=args.seed)

    # ---- what a checkpoint holds: every module, optimizer and tensor, the replay and the RNGs.
    checkpoint = RunCheckpoint(
        folder,
        args,
        stateful={
            "actor": actor,
            "critic": critic,
            "critic_target": critic_target,
            "log_temperature": log_temperature,
            "actor_optimizer": actor_optimizer,
            "critic_optimizer": critic_optimizer,
            "temperature_optimizer": temperature_optimizer,
        },
        replay=rb,
        np_rng=np_rng,
    )

    def sequence_cost(history: np.ndarray, valid: np.ndarray, action: torch.Tensor) -> torch.Tensor:
        """cost(history, action) in bytes, as a tensor beside ``action`` (no gradient)."""
        costs = cost(history, valid, action.detach().cpu().numpy())
        return torch.from_numpy(costs).to(action.device)

    # ---- the loop: random actions until learning_starts, then the policy and one update per step.
    start_step, episode = checkpoint.load() if folder.resume else (0, 0)
    if args.capture_video:  # training episodes 0, N, 2N, ... as MP4 in the run's videos/
        env = record_training_video(env, folder, args.capture_video_every, first_episode=episode)
    log = RunLogger(folder, args, start_step)
    obs, _ = env.reset(seed=episode_seed(args.seed, episode))  # every episode has its own seed
    prev_action = np.zeros(action_dim, np.float32)
    episode_return, episode_length = 0.0, 0
    next_checkpoint = (start_step // args.checkpoint_every + 1) * args.checkpoint_every
    actor_loss = None  # the actor's statistics are logged from its first update on
    for global_step in range(start_step, args.total_timesteps):
        step = global_step + 1  # env steps taken, the x-axis of every log
        if global_step < args.learning_starts:
            action = np_rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)
        else:
            action = policy.act(obs, deterministic=False)
        next_obs, reward, terminated, truncated, _ = env.step(action_normalizer.to_env(action))
        rb.add(obs, action, reward, next_obs, terminated, prev_action, episode_length)
        obs, prev_action = next_obs, action
        episode_return += float(reward)
        episode_length += 1

        if global_step >= args.learning_starts:
            idx = rb.sample_indices(args.batch_size)
            data = rb.gather(idx)
            # A fresh history length per update; windows[:, i] is a_{t-L+i}, and before_t
            # actions precede a_t within its episode.
            length = int(np_rng.integers(args.history_min, args.history_max + 1))
            windows, before_t = rb.action_windows(idx, length)

            # ---- critic: the soft TD target plus the cost of a' after the history up to a_t.
            temperature = log_temperature.detach().exp()
            with torch.no_grad():
                next_action, next_log_pi = actor.sample(data.next_obs)
                next_valid = np.minimum(before_t + 1, length)  # at s_{t+1} a_t ends the history
                bonus = temperature * sequence_cost(windows[:, 1:], next_valid, next_action)
                next_q = critic_target(data.next_obs, next_action).min(0).values
                target_q = data.reward + args.gamma * (1.0 - data.terminated) * (
                    next_q - temperature * next_log_pi + bonus
                )
            q = critic(data.obs, data.action)
            # Each member's mean squared TD error, summed over the members.
            critic_loss = critic.num_critics * nn.functional.mse_loss(q, target_q.expand_as(q))
            critic_optimizer.zero_grad(set_to_none=True)
            critic_loss.backward()
            critic_optimizer.step()

            # ---- actor and temperature, every policy_frequency steps; at s_t the history
            # ends with a_{t-1}.
            if global_step % args.policy_frequency == 0:
                pi_action, log_pi = actor.sample(data.obs)
                critic.requires_grad_(False)  # gradients flow through Q to the action only
                q_pi = critic(data.obs, pi_action).min(0).values
                critic.requires_grad_(True)
                action_cost = sequence_cost(windows[:, :-1], before_t, pi_action)
                actor_loss = (temperature * log_pi - q_pi - temperature * action_cost).mean()
                actor_optimizer.zero_grad(set_to_none=True)
                actor_loss.backward()
                actor_optimizer.step()
                if args.autotune_temperature:
                    entropy_gap = (log_pi.detach() + target_entropy).mean()
                    dual_step(temperature_optimizer, log_temperature, entropy_gap)
            if global_step % args.target_network_frequency == 0:
                soft_update(critic_target, critic, args.tau)

            if step % args.log_every == 0:  # statistics are computed on logging steps only
                stats = {
                    "losses/critic_loss": critic_loss,
                    "losses/q_mean": q.mean(),
                    "lz/bonus": bonus.mean(),
                }
                if actor_loss is not None:
                    stats["losses/actor_loss"] = actor_loss
                    stats["losses/entropy"] = -log_pi.mean()
                    stats["lz/bytes_per_action"] = -action_cost.mean()
                    stats["losses/temperature"] = log_temperature.exp()
                stats["lz/history_length"] = length
                log.scalars(step, stats)
        if step % args.log_every == 0:
            log.sps(step)
        if step % args.eval_every == 0 or step == args.total_timesteps:
            result = evaluate(
                policy, eval_env, action_normalizer, args.eval_episodes, seed=EVAL_SEED
            )
            log.evaluation(step, result.returns)
        log.progress.update(1)

        if terminated or truncated:
            log.episode(step, episode_return, episode_length)
            episode += 1
            obs, _ = env.reset(seed=episode_seed(args.seed, episode))
            prev_action = np.zeros(action_dim, np.float32)
            episode_return, episode_length = 0.0, 0
            # At the first episode end after every checkpoint_every steps: a resumed run
            # replays exactly what this one would have done.
            if next_checkpoint <= step < args.total_timesteps:
                checkpoint.save(step, episode)
                next_checkpoint = (step // args.checkpoint_every + 1) * args.checkpoint_every
    log.close()
    env.close()  # also writes a training video still being recorded
    eval_env.close()

    # ---- outputs: the policy, the final evaluation's trajectories and a summary.
    summary_extra = {"codec": args.codec}
    return write_run_outputs(
        args, SCRIPT, folder=folder, policy=policy, result=result, summary_extra=summary_extra
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
