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

from terl_wrappers import make_env
from terl_wrappers.rl import (
    ActionScaler,
    Batch,
    Policy,
    ReplayBuffer,
    RunFolder,
    RunLogger,
    SACArgs,
    SquashedGaussianActor,
    TwinQ,
    episode_seed,
    evaluate,
    load_checkpoint,
    save_checkpoint,
    save_policy,
    setup_torch,
    soft_update,
    write_summary,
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

    env_kwargs = {"max_episode_steps": args.max_episode_steps} if args.max_episode_steps else {}
    env = make_env(args.env_id, **env_kwargs)
    eval_env = make_env(args.env_id, **env_kwargs)
    scaler = ActionScaler(env.action_space)
    obs_dim, action_dim = env.observation_space.shape[0], scaler.dim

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
    fused = device.type in ("cpu", "cuda")
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.policy_lr, fused=fused)
    critic_optimizer = torch.optim.Adam(critic.parameters(), lr=args.q_lr, fused=fused)
    temperature_optimizer = torch.optim.Adam([log_temperature], lr=args.temperature_lr)
    rb = ReplayBuffer(obs_dim, action_dim, args.buffer_size, device, seed=args.seed)

    # ---- resume: restore every piece of state; the run continues at an episode boundary.
    stateful = {
        "actor": actor,
        "critic": critic,
        "critic_target": critic_target,
        "log_temperature": log_temperature,
        "actor_optimizer": actor_optimizer,
        "critic_optimizer": critic_optimizer,
        "temperature_optimizer": temperature_optimizer,
    }
    start_step, episode = 0, 0
    if args.resume:
        start_step, episode = load_checkpoint(
            folder.checkpoint, stateful=stateful, replay=rb, np_rng=np_rng
        )
    log = RunLogger(folder, args, start_step, resumed=args.resume)

    def update_critic(data: Batch) -> dict[str, torch.Tensor]:
        temperature = log_temperature.detach().exp()
        with torch.no_grad():
            next_action, next_log_pi = actor.sample(data.next_obs)
            next_q = critic_target(data.next_obs, next_action).min(0).values
            target_q = data.reward + args.gamma * (1.0 - data.terminated) * (
                next_q - temperature * next_log_pi
            )
        q = critic(data.obs, data.action)
        critic_loss = (q - target_q).pow(2).mean(1).sum()
        critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_optimizer.step()
        return {"losses/critic_loss": critic_loss.detach(), "losses/q_mean": q.detach().mean()}

    def update_actor(obs: torch.Tensor) -> dict[str, torch.Tensor]:
        temperature = log_temperature.detach().exp()
        action, log_pi = actor.sample(obs)
        critic.requires_grad_(False)  # gradients flow through Q to the action only
        q = critic(obs, action).min(0).values
        critic.requires_grad_(True)
        actor_loss = (temperature * log_pi - q).mean()
        actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        actor_optimizer.step()
        stats = {
            "losses/actor_loss": actor_loss.detach(),
            "losses/entropy": -log_pi.detach().mean(),
        }
        if args.autotune_temperature:
            temperature_loss = -(log_temperature * (log_pi.detach() + target_entropy)).mean()
            temperature_optimizer.zero_grad(set_to_none=True)
            temperature_loss.backward()
            temperature_optimizer.step()
            stats["losses/temperature_loss"] = temperature_loss.detach()
        stats["losses/temperature"] = log_temperature.detach().exp()
        return stats

    def checkpoint(step: int) -> None:
        save_checkpoint(
            folder.checkpoint,
            step=step,
            episode=episode,
            args=args,
            stateful=stateful,
            replay=rb,
            np_rng=np_rng,
        )

    # ---- the loop: act, store, update once per step after learning_starts.
    obs, _ = env.reset(seed=episode_seed(args.seed, episode))
    prev_action = np.zeros(action_dim, np.float32)
    episode_return, episode_length = 0.0, 0
    next_checkpoint = (start_step // args.checkpoint_every + 1) * args.checkpoint_every
    stats: dict[str, torch.Tensor] = {}
    for global_step in range(start_step, args.total_timesteps):
        step = global_step + 1  # env steps taken, the x-axis of every log
        if global_step < args.learning_starts:
            action = np_rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)
        else:
            action = policy.act(obs, deterministic=False)
        next_obs, reward, terminated, truncated, _ = env.step(scaler.to_env(action))
        rb.add(obs, action, reward, next_obs, terminated, prev_action)
        obs, prev_action = next_obs, action
        episode_return += float(reward)
        episode_length += 1

        if global_step >= args.learning_starts:
            data = rb.sample(args.batch_size)
            stats.update(update_critic(data))
            if global_step % args.policy_frequency == 0:
                stats.update(update_actor(data.obs))
            if global_step % args.target_network_frequency == 0:
                soft_update(critic_target, critic, args.tau)

        if step % args.log_every == 0:
            log.scalars(step, stats)
            log.sps(step)
        if step % args.eval_every == 0 or step == args.total_timesteps:
            result = evaluate(policy, eval_env, scaler, args.eval_episodes, seed=10**6)
            log.evaluation(step, result.returns)
        log.progress.update(1)

        if terminated or truncated:
            log.episode(step, episode_return, episode_length)
            episode += 1
            obs, _ = env.reset(seed=episode_seed(args.seed, episode))
            prev_action = np.zeros(action_dim, np.float32)
            episode_return, episode_length = 0.0, 0
            if step >= next_checkpoint and step < args.total_timesteps:
                checkpoint(step)
                next_checkpoint = (step // args.checkpoint_every + 1) * args.checkpoint_every

    # ---- outputs: the policy, the final evaluation's trajectories and a summary.
    save_policy(folder.model, policy, algorithm=SCRIPT, env_id=args.env_id)
    result.save(folder.trajectories)
    summary = {
        "algorithm": SCRIPT,
        "env_id": args.env_id,
        "seed": args.seed,
        "steps": args.total_timesteps,
        "eval_return_mean": result.mean_return,
        "eval_return_std": float(result.returns.std()),
    }
    write_summary(folder.summary, summary)
    log.close()
    print(
        f"{SCRIPT} on {args.env_id}: final evaluation return {result.mean_return:.1f} "
        f"+- {result.returns.std():.1f} over {args.eval_episodes} episodes\n"
        f"  logs:         tensorboard --logdir {folder.path}\n"
        f"  policy:       {folder.model}\n"
        f"  trajectories: {folder.trajectories}"
    )
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
