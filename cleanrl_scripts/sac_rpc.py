"""Robust Predictable Control (RPC; Eysenbach et al., NeurIPS 2021) on the TERL paper's SAC core.

RPC limits the bits a policy takes in from its observations. A stochastic encoder
e(z|s) = N(mu(s), sigma(s)) feeds the policy pi(a|z); a latent model m(z'|z, a) predicts the next
latent; the information cost of a step is the KL between what the encoder sees and what the
model predicted,

    c_t = KL( e(.|s_{t+1}) || m(.|z_t, a_t) )     (nats; z_t ~ e(.|s_t), fed to m without gradient)

and the reward becomes r' = r - lambda * c_t, recomputed for every sampled batch. lambda is a dual
variable that holds the mean cost at a budget (``--kl-budget``). The critic Q(s, a) sees the raw
state; the actor, encoder and model are trained together by

    J = E[ beta log pi(a~|z_{t+1}) - Q(s_{t+1}, a~) ] + lambda E[c_t],   z_{t+1} ~ e(.|s_{t+1}),

SAC's actor loss at s_{t+1} plus the information cost (the original's choice).

    python cleanrl_scripts/sac_rpc.py --env-id dm_control/cheetah-run-v0 --total-timesteps 1000000
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import tyro
from torch import nn

from terl_wrappers.layers import mlp, squash_log_std
from terl_wrappers.rl import (
    EVAL_SEED,
    GaussianEncoder,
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
    gaussian_kl,
    make_envs,
    record_training_video,
    setup_torch,
    soft_update,
    write_run_outputs,
)

SCRIPT = "sac_rpc"


@dataclass
class Args(SACArgs):
    """RPC on the SAC core (see SACArgs for the SAC fields)."""

    latent_dim: int = 10
    """size of the latent z (RPC: 10)"""
    rpc_hidden_dim: int = 256
    """width of the encoder's and the latent model's two hidden layers (RPC: 256, whatever
    --hidden-dim gives the actor and critics)"""
    latent_std_min: float = 0.1
    """smallest standard deviation of the encoder and the latent model"""
    latent_std_max: float = 10.0
    """largest standard deviation of the encoder and the latent model"""
    kl_budget: float = 1.0
    """the information cost per step (nats) that lambda holds (RPC: 1.0; 0.3 for HalfCheetah)"""
    lambda_init: float = 1e-6
    """initial lambda, the weight of the information cost"""
    lambda_lr: float = 3e-4
    """learning rate of log lambda (Adam)"""
    lambda_max: float = 1e6
    """log lambda is clipped to [-log lambda_max, log lambda_max]"""

    def validate(self) -> None:
        super().validate()
        if not (math.isfinite(self.kl_budget) and self.kl_budget >= 0):
            raise ValueError(f"--kl-budget must be finite and >= 0, got {self.kl_budget}")
        if self.rpc_hidden_dim < 1:
            raise ValueError("--rpc-hidden-dim must be positive")
        if not 0 < self.lambda_init <= self.lambda_max:
            raise ValueError("need 0 < --lambda-init <= --lambda-max")


class LatentModel(nn.Module):
    """m(z' | z, a): a Gaussian whose mean is z plus a learned step (residual)."""

    def __init__(
        self, latent_dim: int, action_dim: int, hidden_dim: int, std_min: float, std_max: float
    ) -> None:
        super().__init__()
        self.net = mlp(latent_dim + action_dim, hidden_dim, 2 * latent_dim, num_layers=3)
        self.log_std_bounds = (math.log(std_min), math.log(std_max))

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        delta, raw = self.net(torch.cat([z, action], dim=-1)).chunk(2, dim=-1)
        return z + delta, squash_log_std(raw, *self.log_std_bounds).exp()


def main(args: Args) -> dict[str, float]:
    args.validate()
    device = setup_torch(args)
    folder = RunFolder(args, SCRIPT)
    np_rng = np.random.default_rng(args.seed)

    env, eval_env, action_normalizer = make_envs(args)
    obs_dim, action_dim = env.observation_space.shape[0], action_normalizer.dim

    # ---- networks: stochastic encoder, latent model, linear actor head on z, twin critics on s.
    encoder = GaussianEncoder(
        obs_dim, args.latent_dim, args.rpc_hidden_dim, args.latent_std_min, args.latent_std_max
    ).to(device)
    latent_model = LatentModel(
        args.latent_dim, action_dim, args.rpc_hidden_dim, args.latent_std_min, args.latent_std_max
    ).to(device)
    actor = SquashedGaussianActor(
        args.latent_dim,
        action_dim,
        args.hidden_dim,
        args.actor_log_std_min,
        args.actor_log_std_max,
        hidden_layers=0,
    ).to(device)
    critic = TwinQ(obs_dim, action_dim, args.hidden_dim).to(device)
    critic_target = TwinQ(obs_dim, action_dim, args.hidden_dim).to(device)
    critic_target.load_state_dict(critic.state_dict())
    critic_target.requires_grad_(False)
    policy = Policy(actor, encoder=encoder)

    log_temperature = torch.tensor(math.log(args.init_temperature), device=device)
    log_temperature.requires_grad_(args.autotune_temperature)
    target_entropy = -float(action_dim)
    log_lambda = torch.tensor(math.log(args.lambda_init), device=device, requires_grad=True)
    log_lambda_bound = math.log(args.lambda_max)
    # One objective trains actor, encoder and latent model.
    # LeanAdam is torch.optim.Adam(fused=True), bit for bit, with less bookkeeping around the
    # kernel: SAC's many small optimizer steps spend much of their time there (rl/optim.py).
    actor_optimizer = LeanAdam(
        [*actor.parameters(), *encoder.parameters(), *latent_model.parameters()],
        lr=args.policy_lr,
    )
    critic_optimizer = LeanAdam(critic.parameters(), lr=args.q_lr)
    temperature_optimizer = LeanAdam([log_temperature], lr=args.temperature_lr)
    lambda_optimizer = LeanAdam([log_lambda], lr=args.lambda_lr)
    rb = ReplayBuffer(obs_dim, action_dim, args.buffer_size, device, seed=args.seed)

    # ---- what a checkpoint holds: every module, optimizer and tensor, the replay and the RNGs.
    checkpoint = RunCheckpoint(
        folder,
        args,
        stateful={
            "encoder": encoder,
            "latent_model": latent_model,
            "actor": actor,
            "critic": critic,
            "critic_target": critic_target,
            "log_temperature": log_temperature,
            "log_lambda": log_lambda,
            "actor_optimizer": actor_optimizer,
            "critic_optimizer": critic_optimizer,
            "temperature_optimizer": temperature_optimizer,
            "lambda_optimizer": lambda_optimizer,
        },
        replay=rb,
        np_rng=np_rng,
    )

    # ---- the loop: act on a sampled z, store, one update per step after learning_starts.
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
            # Critic every step; actor, encoder, model and lambda every policy_frequency steps.
            actor_step = global_step % args.policy_frequency == 0
            temperature, lam = log_temperature.detach().exp(), log_lambda.detach().exp()
            # Encoder, latent model and policy at s_t and s_{t+1}; with gradients on actor steps,
            # whose objective reuses them (the critic's target only reads them, detached).
            with torch.set_grad_enabled(actor_step):
                mean, std = encoder.distribution(torch.cat([data.obs, data.next_obs]))
                z_all = mean + std * torch.randn_like(mean)
                z, next_z = z_all.chunk(2)
                next_mean, next_std = mean.chunk(2)[1], std.chunk(2)[1]
                prior_mean, prior_std = latent_model(z.detach(), data.action)
                kl = gaussian_kl(next_mean, next_std, prior_mean, prior_std)
                next_action, next_log_pi = actor.sample(next_z)

            # ---- critic: SAC's TD loss with r' = r - lambda KL(e(.|s') || m(.|z, a)).
            with torch.no_grad():
                reward_rpc = data.reward - lam * kl.detach()
                next_q = critic_target(data.next_obs, next_action.detach()).min(0).values
                target_q = reward_rpc + args.gamma * (1.0 - data.terminated) * (
                    next_q - temperature * next_log_pi.detach()
                )
            q = critic(data.obs, data.action)
            # Each member's mean squared TD error, summed over the members.
            critic_loss = critic.num_critics * nn.functional.mse_loss(q, target_q.expand_as(q))
            critic_optimizer.zero_grad(set_to_none=True)
            critic_loss.backward()
            critic_optimizer.step()

            # ---- actor, encoder and latent model: SAC's actor loss at s_{t+1} + lambda * KL.
            if actor_step:
                critic.requires_grad_(False)  # Q passes gradients to the action, not to itself
                q_new = critic(data.next_obs, next_action).min(0).values
                critic.requires_grad_(True)
                actor_loss = (temperature * next_log_pi - q_new).mean() + lam * kl.mean()
                actor_optimizer.zero_grad(set_to_none=True)
                actor_loss.backward()
                actor_optimizer.step()
                actor_next_log_pi = next_log_pi  # for the log: critic-only steps sample anew
                if args.autotune_temperature:
                    entropy_gap = (next_log_pi.detach() + target_entropy).mean()
                    dual_step(temperature_optimizer, log_temperature, entropy_gap)
                # Dual ascent: lambda grows while the mean cost is above the budget.
                dual_step(lambda_optimizer, log_lambda, kl.detach().mean() - args.kl_budget)
                with torch.no_grad():
                    log_lambda.clamp_(-log_lambda_bound, log_lambda_bound)
            if global_step % args.target_network_frequency == 0:
                soft_update(critic_target, critic, args.tau)

            if step % args.log_every == 0:  # statistics are computed on logging steps only
                stats = {
                    "losses/critic_loss": critic_loss,
                    "losses/q_mean": q.mean(),
                    "rpc/kl": kl.mean(),
                }
                if actor_loss is not None:
                    stats["losses/actor_loss"] = actor_loss
                    stats["losses/entropy"] = -actor_next_log_pi.mean()
                    stats["losses/temperature"] = log_temperature.exp()
                    stats["rpc/lambda"] = log_lambda.exp()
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

    # ---- outputs: the policy (deterministic: acts on the encoder's mean), trajectories, summary.
    lam = log_lambda.exp().item()
    return write_run_outputs(
        args,
        SCRIPT,
        folder=folder,
        policy=policy,
        result=result,
        encoder={"kind": "rpc", "config": encoder.config},
        policy_extra={"latent_model": latent_model.state_dict(), "lambda": lam},
        summary_extra={"lambda": lam},
        message=f" (lambda = {lam:.2g})",
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
