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
    Batch,
    LeanAdam,
    Policy,
    ReplayBuffer,
    RunFolder,
    SACArgs,
    SquashedGaussianActor,
    Stats,
    TwinQ,
    dual_step,
    finish,
    make_envs,
    setup_torch,
    soft_update,
    train,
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

    env, eval_env, scaler = make_envs(args)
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
    actor_optimizer = LeanAdam(actor.parameters(), lr=args.policy_lr)
    critic_optimizer = LeanAdam(critic.parameters(), lr=args.q_lr)
    temperature_optimizer = LeanAdam([log_temperature], lr=args.temperature_lr)
    rb = ReplayBuffer(obs_dim, action_dim, args.buffer_size, device, seed=args.seed)

    # ---- what a checkpoint holds (the replay buffer and the RNGs are added by the loop).
    stateful = {
        "actor": actor,
        "critic": critic,
        "critic_target": critic_target,
        "log_temperature": log_temperature,
        "actor_optimizer": actor_optimizer,
        "critic_optimizer": critic_optimizer,
        "temperature_optimizer": temperature_optimizer,
    }

    def update_critic(data: Batch) -> Stats:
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
        # Statistics as callables: the loop computes them only on logging steps.
        return {"losses/critic_loss": lambda: critic_loss, "losses/q_mean": lambda: q.mean()}

    def update_actor(obs: torch.Tensor) -> Stats:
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
            "losses/actor_loss": lambda: actor_loss,
            "losses/entropy": lambda: -log_pi.mean(),
        }
        if args.autotune_temperature:
            entropy_gap = (log_pi.detach() + target_entropy).mean()
            temperature_loss = -log_temperature.detach() * entropy_gap
            dual_step(temperature_optimizer, log_temperature, entropy_gap)
            stats["losses/temperature_loss"] = lambda: temperature_loss
        stats["losses/temperature"] = lambda: log_temperature.exp()
        return stats

    def update(global_step: int) -> Stats:
        """One SAC step: the critic every step, actor and targets every 2 (the paper's table)."""
        data = rb.sample(args.batch_size)
        stats = update_critic(data)
        if global_step % args.policy_frequency == 0:
            stats.update(update_actor(data.obs))
        if global_step % args.target_network_frequency == 0:
            soft_update(critic_target, critic, args.tau)
        return stats

    # ---- the loop (act, store, update once per step after learning_starts, evaluate, checkpoint).
    result, _ = train(
        args,
        folder=folder,
        env=env,
        eval_env=eval_env,
        scaler=scaler,
        policy=policy,
        replay=rb,
        stateful=stateful,
        np_rng=np_rng,
        update=update,
    )
    # ---- outputs: the policy, the final evaluation's trajectories and a summary.
    return finish(args, SCRIPT, folder=folder, policy=policy, result=result)


if __name__ == "__main__":
    main(tyro.cli(Args))
