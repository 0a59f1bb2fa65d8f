"""Trajectory Entropy Reinforcement Learning (TERL) on SAC, in one file (CleanRL style).

TERL (You, Wang, Liu) regularizes the entropy of whole action trajectories given the state
trajectory. An encoder z = e(s) and an action predictor q(a_t | z_t, z_{t+1}, a_{t-1}) bound that
entropy from above; the reward becomes

    r*_t = r_t + alpha * log q(a_t | z_t, z_{t+1}, a_{t-1}),

recomputed with the current model for every sampled batch. The critic Q(s, a) sees the raw state
and learns from r*; the policy pi(a | z) acts on z, and actor, encoder and predictor are trained
together by one objective (the paper's actor loss):

    max E[ alpha log q(a_t|z_t,z_{t+1},a_{t-1}) - beta log pi(a~_t|z_t)
           + gamma (Q(s_{t+1}, a~_{t+1}) - beta log pi(a~_{t+1}|z_{t+1})) ],   a~ ~ pi (reparam.)

The gamma term counts only where s_{t+1} is not terminal, as in the TD target (the paper writes
it unmasked: the same on DMC, where nothing terminates). Read literally, the paper scores the
*replayed* a_t under log pi(.|z_t); that term is unbounded below, so by default a fresh sample
a~_t is used (as LZ-SAC, which the paper follows, does). `--actor-objective literal` keeps the
literal reading. With `--autotune-alpha`, alpha becomes a dual variable that holds a target
number of bits per step, beyond the paper's grid search.

    python cleanrl_scripts/sac_terl.py                      # a short demo on walker-walk
    python cleanrl_scripts/sac_terl.py --env-id dm_control/cheetah-run-v0 --total-timesteps 1000000
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import tyro
from torch import nn

from terl_wrappers import EntropyModelConfig, TrajectoryEntropyModel, paper_alpha
from terl_wrappers.dual_ascent import TARGET_BITS_LIMIT, AlphaDualAscent, target_bits_within_limit
from terl_wrappers.entropy_model import LOG_2, trajectory_log_q
from terl_wrappers.rl import (
    EVAL_SEED,
    EvalResult,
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

SCRIPT = "sac_terl"


@dataclass
class Args(SACArgs):
    """TERL on the SAC core (see SACArgs for the SAC fields)."""

    alpha: float | None = None
    """weight of log q in the reward; None takes the paper's (1e-4 walker-walk, 1e-5 others)"""
    terl_lr: float = 1e-4
    """learning rate of the encoder and the action predictor"""
    latent_dim: int = 30
    """size of z = e(s)"""
    terl_hidden_dim: int = 256
    """width of the encoder's and the action predictor's two hidden layers (the paper: 256,
    whatever --hidden-dim gives the actor and critics)"""
    predictor_log_std_min: float = -5.0
    """lower bound of the predictor's log std (bounds log q from above)"""
    predictor_log_std_max: float = 2.0
    """upper bound of the predictor's log std"""
    actor_objective: Literal["resampled", "literal"] = "resampled"
    """the actor loss's entropy term on a fresh sample (resampled) or the replayed a_t (literal)"""
    autotune_alpha: bool = False
    """learn alpha as a dual variable that holds --target-bits per step"""
    target_bits: float = 0.0
    """with --autotune-alpha: the bits per step (-log2 q) to hold; finite, at most 1e6 either
    way (the wrapper's TARGET_BITS_LIMIT)"""
    alpha_lr: float = 3e-4
    """with --autotune-alpha: learning rate of log alpha"""

    def validate(self) -> None:
        super().validate()
        if self.terl_hidden_dim < 1:
            raise ValueError("--terl-hidden-dim must be positive")
        # As the wrapper's target_bits: NaN or a huge gap would make alpha NaN or freeze it.
        if not target_bits_within_limit(self.target_bits):
            raise ValueError(
                f"--target-bits must be a finite number of bits per step within "
                f"+-{TARGET_BITS_LIMIT:g}, got {self.target_bits}"
            )


def main(args: Args) -> dict[str, float]:
    args.validate()
    alpha_init = paper_alpha(args.env_id) if args.alpha is None else args.alpha
    if not (math.isfinite(alpha_init) and alpha_init >= 0):
        raise ValueError(f"--alpha must be finite and >= 0, got {alpha_init}")
    if args.autotune_alpha and alpha_init <= 0:
        raise ValueError("--autotune-alpha needs a positive starting --alpha")
    device = setup_torch(args)
    folder = RunFolder(args, SCRIPT)
    np_rng = np.random.default_rng(args.seed)

    env, eval_env, action_normalizer = make_envs(args)
    obs_dim, action_dim = env.observation_space.shape[0], action_normalizer.dim

    # ---- networks: encoder + predictor (the entropy model), actor on z, twin critics on s.
    model = TrajectoryEntropyModel(
        EntropyModelConfig(
            obs_dim=obs_dim,
            action_dim=action_dim,
            latent_dim=args.latent_dim,
            hidden_dim=args.terl_hidden_dim,
            log_std_min=args.predictor_log_std_min,
            log_std_max=args.predictor_log_std_max,
        )
    ).to(device)
    actor = SquashedGaussianActor(
        args.latent_dim,
        action_dim,
        args.hidden_dim,
        args.actor_log_std_min,
        args.actor_log_std_max,
    ).to(device)
    critic = TwinQ(obs_dim, action_dim, args.hidden_dim).to(device)
    critic_target = TwinQ(obs_dim, action_dim, args.hidden_dim).to(device)
    critic_target.load_state_dict(critic.state_dict())
    critic_target.requires_grad_(False)
    policy = Policy(actor, encoder=model.encoder)

    log_temperature = torch.tensor(math.log(args.init_temperature), device=device)
    log_temperature.requires_grad_(args.autotune_temperature)
    target_entropy = -float(action_dim)
    # log(0) = -inf keeps alpha = 0 exact (TERL with alpha = 0 is SAC on z).
    log_alpha = torch.tensor(math.log(alpha_init) if alpha_init > 0 else -math.inf, device=device)
    log_alpha.requires_grad_(args.autotune_alpha)
    # One objective trains actor, encoder and predictor: one optimizer, two learning rates.
    # LeanAdam is torch.optim.Adam(fused=True), bit for bit, with less bookkeeping around the
    # kernel: SAC's many small optimizer steps spend much of their time there (rl/optim.py).
    actor_optimizer = LeanAdam(
        [
            {"params": actor.parameters(), "lr": args.policy_lr},
            {"params": model.parameters(), "lr": args.terl_lr},
        ],
    )
    critic_optimizer = LeanAdam(critic.parameters(), lr=args.q_lr)
    temperature_optimizer = LeanAdam([log_temperature], lr=args.temperature_lr)
    alpha_optimizer = LeanAdam([log_alpha], lr=args.alpha_lr)
    # --autotune-alpha: the wrapper's dual ascent, with its bounds (alpha in [1e-8, 1]).
    alpha_dual = AlphaDualAscent(log_alpha, alpha_optimizer, args.target_bits)
    rb = ReplayBuffer(obs_dim, action_dim, args.buffer_size, device, seed=args.seed)

    # ---- what a checkpoint holds: every module, optimizer and tensor, the replay and the RNGs.
    checkpoint = RunCheckpoint(
        folder,
        args,
        stateful={
            "model": model,
            "actor": actor,
            "critic": critic,
            "critic_target": critic_target,
            "log_temperature": log_temperature,
            "log_alpha": log_alpha,
            "actor_optimizer": actor_optimizer,
            "critic_optimizer": critic_optimizer,
            "temperature_optimizer": temperature_optimizer,
            "alpha_optimizer": alpha_optimizer,
        },
        replay=rb,
        np_rng=np_rng,
    )

    def evaluation_bits(result: EvalResult) -> float:
        """Bits per step of the evaluation's actions under the current predictor."""
        normalized = np.stack([action_normalizer.to_normalized(a) for a in result.actions])
        log_q = trajectory_log_q(model, result.states, normalized, result.lengths)
        return float(-log_q.mean() / LOG_2)

    # ---- the loop: act on z, store (with a_{t-1}), one update per step after learning_starts.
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
            # Critic every step; actor, encoder, predictor (and the duals) every policy_frequency.
            actor_step = global_step % args.policy_frequency == 0
            temperature, alpha = log_temperature.detach().exp(), log_alpha.detach().exp()
            # Encoder, predictor and policy at s_t and s_{t+1}; with gradients on actor steps,
            # whose objective reuses them (the critic's target only reads them, detached).
            with torch.set_grad_enabled(actor_step):
                latent = model.encode(torch.cat([data.obs, data.next_obs]))
                z, next_z = latent.chunk(2)
                log_q = model.log_prob_latent(z, data.action, next_z, data.prev_action)
                if actor_step and args.actor_objective == "resampled":
                    # a~_{t+1} and the objective's fresh a~_t ~ pi(.|z_t) in one pass over [z; z'].
                    actions, log_pis = actor.sample(latent)
                    next_action = actions.chunk(2)[1]
                    log_pi, next_log_pi = log_pis.chunk(2)
                else:
                    next_action, next_log_pi = actor.sample(next_z)

            # ---- critic: SAC's TD loss with r* = r + alpha log q(a_t | z_t, z_{t+1}, a_{t-1}).
            with torch.no_grad():
                bonus = alpha * log_q.detach()
                reward_star = data.reward + bonus
                next_q = critic_target(data.next_obs, next_action.detach()).min(0).values
                target_q = reward_star + args.gamma * (1.0 - data.terminated) * (
                    next_q - temperature * next_log_pi.detach()
                )
            q = critic(data.obs, data.action)
            # Each member's mean squared TD error, summed over the members.
            critic_loss = critic.num_critics * nn.functional.mse_loss(q, target_q.expand_as(q))
            critic_optimizer.zero_grad(set_to_none=True)
            critic_loss.backward()
            critic_optimizer.step()

            # ---- actor, encoder and predictor: the paper's joint objective, maximized.
            if actor_step:
                if args.actor_objective == "literal":
                    log_pi = actor.log_prob(z, data.action)  # the replayed a_t, as written
                # (resampled: log_pi is that of the fresh a~_t, drawn above with a~_{t+1})
                critic.requires_grad_(False)  # Q passes gradients to the action, not to itself
                next_q_online = critic(data.next_obs, next_action).min(0).values
                critic.requires_grad_(True)
                # The value of s_{t+1} counts only where the episode goes on, as in the target.
                objective = (
                    alpha * log_q
                    - temperature * log_pi
                    + args.gamma
                    * (1.0 - data.terminated)
                    * (next_q_online - temperature * next_log_pi)
                )
                actor_loss = -objective.mean()
                actor_optimizer.zero_grad(set_to_none=True)
                actor_loss.backward()
                actor_optimizer.step()
                actor_next_log_pi = next_log_pi  # for the log: critic-only steps sample anew
                if args.autotune_temperature:
                    # Fresh samples at s_{t+1} under both objectives (the literal log_pi is
                    # not a sample).
                    entropy_gap = (next_log_pi.detach() + target_entropy).mean()
                    dual_step(temperature_optimizer, log_temperature, entropy_gap)
                if args.autotune_alpha:
                    # Dual ascent: alpha grows while the bits per step exceed the target.
                    alpha_dual.step(-log_q.detach().mean() / LOG_2)
            if global_step % args.target_network_frequency == 0:
                soft_update(critic_target, critic, args.tau)

            if step % args.log_every == 0:  # statistics are computed on logging steps only
                stats = {
                    "losses/critic_loss": critic_loss,
                    "losses/q_mean": q.mean(),
                    "terl/log_q": log_q.mean(),
                    "terl/bits_per_step": -log_q.mean() / LOG_2,
                    "terl/bonus_share": bonus.abs().mean() / (reward_star.abs().mean() + 1e-12),
                }
                if actor_loss is not None:
                    stats["losses/actor_loss"] = actor_loss
                    stats["losses/entropy"] = -actor_next_log_pi.mean()
                    stats["losses/temperature"] = log_temperature.exp()
                    stats["terl/alpha"] = log_alpha.exp()
                log.scalars(step, stats)
        if step % args.log_every == 0:
            log.sps(step)
        if step % args.eval_every == 0 or step == args.total_timesteps:
            result = evaluate(
                policy, eval_env, action_normalizer, args.eval_episodes, seed=EVAL_SEED
            )
            eval_bits = evaluation_bits(result)
            log.evaluation(step, result.returns)
            log.scalars(step, {"eval/bits_per_step": eval_bits})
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

    # ---- outputs: the policy (with the whole entropy model), trajectories and a summary.
    alpha = log_alpha.exp().item()
    return write_run_outputs(
        args,
        SCRIPT,
        folder=folder,
        policy=policy,
        result=result,
        encoder={"kind": "terl", "config": model.config.to_dict()},
        policy_extra={"entropy_model": model.state_dict(), "alpha": alpha},
        summary_extra={"alpha": alpha, "eval_bits_per_step": eval_bits},
        message=(
            f"; the policy's actions cost {eval_bits:.2f} bits per step under the learned "
            f"predictor (alpha = {alpha:.2g})"
        ),
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
