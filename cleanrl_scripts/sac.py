"""Soft Actor-Critic as the TERL paper configures it, in one file (CleanRL style).

The paper's SAC baseline is TERL with alpha = 0 and no encoder. Hyperparameters follow the paper's
table (lr 1e-4, batch 256, actor and target updates every 2 steps, EMA 0.01, learned temperature
from 0.1, log std in [-10, 2], 5000 random steps, one update per env step); the networks follow
pytorch_sac (two hidden layers of 256, orthogonal init, tanh-squashed Gaussian, twin critics).

    python cleanrl_scripts/sac.py --env-id dm_control/cheetah-run-v0 --total-timesteps 1000000
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import tyro
from torch import nn

from terl_wrappers.rl import (
    EVAL_SEED,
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

SCRIPT = "sac"


@dataclass
class Args(SACArgs):
    """SAC on any Box-action Gymnasium task (see SACArgs for every field)."""


def main(args: Args) -> dict[str, float]:
    args.validate()
    device = setup_torch(args)
    folder = RunFolder(args, SCRIPT)
    np_rng = np.random.default_rng(args.seed)

    env, eval_env, action_normalizer = make_envs(args)
    obs_dim, action_dim = env.observation_space.shape[0], action_normalizer.dim

    # ---- networks: the actor sees the raw state; twin critics (one fused module) and targets.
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
            data = rb.sample(args.batch_size)
            # ---- critic: twin Q regressed on the soft TD target of the target critics.
            temperature = log_temperature.detach().exp()
            with torch.no_grad():
                next_action, next_log_pi = actor.sample(data.next_obs)
                next_q = critic_target(data.next_obs, next_action).min(0).values
                target_q = data.reward + args.gamma * (1.0 - data.terminated) * (
                    next_q - temperature * next_log_pi
                )
            q = critic(data.obs, data.action)
            # Each member's mean squared TD error, summed over the members.
            critic_loss = critic.num_critics * nn.functional.mse_loss(q, target_q.expand_as(q))
            critic_optimizer.zero_grad(set_to_none=True)
            critic_loss.backward()
            critic_optimizer.step()

            # ---- actor and temperature, every policy_frequency steps (the paper: 2).
            if global_step % args.policy_frequency == 0:
                pi_action, log_pi = actor.sample(data.obs)
                critic.requires_grad_(False)  # gradients flow through Q to the action only
                q_pi = critic(data.obs, pi_action).min(0).values
                critic.requires_grad_(True)
                actor_loss = (temperature * log_pi - q_pi).mean()
                actor_optimizer.zero_grad(set_to_none=True)
                actor_loss.backward()
                actor_optimizer.step()
                if args.autotune_temperature:
                    entropy_gap = (log_pi.detach() + target_entropy).mean()
                    temperature_loss = -log_temperature.detach() * entropy_gap
                    dual_step(temperature_optimizer, log_temperature, entropy_gap)
            if global_step % args.target_network_frequency == 0:
                soft_update(critic_target, critic, args.tau)

            if step % args.log_every == 0:  # statistics are computed on logging steps only
                stats = {"losses/critic_loss": critic_loss, "losses/q_mean": q.mean()}
                if actor_loss is not None:
                    stats["losses/actor_loss"] = actor_loss
                    stats["losses/entropy"] = -log_pi.mean()
                    if args.autotune_temperature:
                        stats["losses/temperature_loss"] = temperature_loss
                    stats["losses/temperature"] = log_temperature.exp()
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
    return write_run_outputs(args, SCRIPT, folder=folder, policy=policy, result=result)


if __name__ == "__main__":
    main(tyro.cli(Args))
