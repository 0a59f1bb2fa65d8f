"""PPO with TERL's reward wrapper, in CleanRL's single-file style: the whole algorithm below.

The agent is plain PPO (clipped surrogate, GAE, a Gaussian policy with a state-independent log
std, CleanRL's continuous-action settings). TERL enters only through the environment:
:class:`~terl_wrappers.TrajectoryEntropyVectorWrapper` adds ``alpha * log q(a_t | z_t, z_{t+1},
a_{t-1})`` to each sub-environment's reward and trains its encoder and predictor on the pooled
transitions. Where it sits among PPO's usual wrappers matters (docs/tutorials/ppo.md):

    sub-envs with RecordEpisodeStatistics   -> info["episode"]: the raw return
    TrajectoryEntropyVectorWrapper          -> the shaped reward; info["terl_episode"]
    ClipAction                              -> TERL scores the actions the env really gets
    NormalizeObservation, NormalizeReward   -> PPO's inputs; TERL's "raw" stays raw

    python examples/ppo_terl.py --env-id dm_control/walker-walk-v0 --total-timesteps 100000
    python examples/ppo_terl.py --env-id HalfCheetah-v5 --alpha 0   # PPO alone, same loop
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro
from torch import nn
from torch.distributions import Normal
from torch.utils.tensorboard import SummaryWriter

from terl_wrappers import TrajectoryEntropyVectorWrapper, make_env
from terl_wrappers.episodes import finished_episodes
from terl_wrappers.rl.args import check_run_name


@dataclass
class Args:
    """PPO (CleanRL's continuous-action settings) on a task, with TERL's reward wrapper."""

    env_id: str = "dm_control/walker-walk-v0"
    """the task (a DMC id through Shimmy, or a Gymnasium id such as HalfCheetah-v5)"""
    seed: int = 1
    """seed of the agent, the envs and the wrapper's model"""
    total_timesteps: int = 100_000
    """environment steps, over all sub-environments"""
    num_envs: int = 1
    """parallel sub-environments (one shared TERL model)"""
    num_steps: int = 2048
    """steps per sub-environment in each rollout"""
    learning_rate: float = 3e-4
    """Adam's learning rate, annealed linearly to 0"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE's lambda"""
    num_minibatches: int = 32
    """minibatches per epoch"""
    update_epochs: int = 10
    """epochs over each rollout"""
    clip_coef: float = 0.2
    """PPO's ratio clip"""
    ent_coef: float = 0.0
    """weight of the policy's entropy in the loss"""
    vf_coef: float = 0.5
    """weight of the value loss"""
    max_grad_norm: float = 0.5
    """gradient clip"""
    alpha: float = 1e-2
    """TERL's weight of log q (0: plain PPO, the wrapper only measures)"""
    terl_learning_starts: int = 1_000
    """pooled transitions before the wrapper trains (no bonus until its first update)"""
    max_episode_steps: int | None = None
    """override the task's episode length (for quick tests)"""
    output_dir: str = "runs"
    """folder of the run folders"""
    run_name: str | None = None
    """the run's folder name; default <task>__ppo_terl__seed<seed>"""
    torch_threads: int = 1
    """torch CPU threads"""

    def validate(self) -> None:
        """Raise ValueError for settings that cannot work, before anything starts."""
        for name in ("total_timesteps", "num_envs", "num_steps", "num_minibatches"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be positive")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValueError("--num-envs x --num-steps must be a multiple of --num-minibatches")
        if self.alpha < 0:
            raise ValueError("--alpha must be >= 0")
        check_run_name(self.run_name)


def make_envs(args: Args) -> tuple[gym.vector.VectorEnv, TrajectoryEntropyVectorWrapper]:
    """The sub-environments, TERL, then PPO's clipping and normalizers; and the TERL wrapper."""
    limit = {"max_episode_steps": args.max_episode_steps} if args.max_episode_steps else {}
    envs = gym.vector.SyncVectorEnv(
        [lambda: make_env(args.env_id, **limit) for _ in range(args.num_envs)]
    )
    terl = TrajectoryEntropyVectorWrapper(
        envs, alpha=args.alpha, learning_starts=args.terl_learning_starts, seed=args.seed
    )
    envs = gym.wrappers.vector.ClipAction(terl)
    envs = gym.wrappers.vector.NormalizeObservation(envs)
    envs = gym.wrappers.vector.TransformObservation(envs, lambda obs: np.clip(obs, -10, 10))
    envs = gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)
    return gym.wrappers.vector.TransformReward(envs, lambda r: np.clip(r, -10, 10)), terl


def layer(inputs: int, outputs: int, std: float = np.sqrt(2)) -> nn.Linear:
    """An orthogonally initialized linear layer, zero bias (PPO's usual initialization)."""
    linear = nn.Linear(inputs, outputs)
    nn.init.orthogonal_(linear.weight, std)
    nn.init.zeros_(linear.bias)
    return linear


class Agent(nn.Module):
    """Separate 64-64 tanh MLPs for the value and the Gaussian policy's mean."""

    def __init__(self, obs_dim: int, action_dim: int) -> None:
        super().__init__()
        self.critic = nn.Sequential(
            layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, 1, std=1.0)
        )
        self.actor_mean = nn.Sequential(
            layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, action_dim, 0.01)
        )
        self.actor_log_std = nn.Parameter(torch.zeros(1, action_dim))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)

    def act(
        self, obs: torch.Tensor, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """An action (sampled unless given), its log-probability, the entropy, the value."""
        mean = self.actor_mean(obs)
        dist = Normal(mean, self.actor_log_std.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(-1), dist.entropy().sum(-1), self.value(obs)


def main(args: Args) -> dict[str, float]:
    args.validate()
    torch.set_num_threads(args.torch_threads)
    task = args.env_id.split("/")[-1].removesuffix("-v0")
    folder = Path(args.output_dir) / (args.run_name or f"{task}__ppo_terl__seed{args.seed}")
    writer = SummaryWriter(str(folder))
    writer.add_text("hyperparameters", "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items()))
    torch.manual_seed(args.seed)

    envs, terl = make_envs(args)
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    action_dim = int(np.prod(envs.single_action_space.shape))
    agent = Agent(obs_dim, action_dim)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    batch_size = args.num_envs * args.num_steps
    minibatch_size = batch_size // args.num_minibatches
    num_iterations = max(1, args.total_timesteps // batch_size)
    shape = (args.num_steps, args.num_envs)
    observations = torch.zeros((*shape, obs_dim))
    actions = torch.zeros((*shape, action_dim))
    log_probs, rewards, dones, values = (torch.zeros(shape) for _ in range(4))

    next_obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(next_obs, dtype=torch.float32)
    next_done = torch.zeros(args.num_envs)
    global_step, start = 0, time.time()
    raw_returns: list[float] = []
    for iteration in range(1, num_iterations + 1):
        for group in optimizer.param_groups:
            group["lr"] = args.learning_rate * (1.0 - (iteration - 1) / num_iterations)

        for step in range(args.num_steps):
            global_step += args.num_envs
            observations[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                action, log_prob, _, value = agent.act(next_obs)
            actions[step], log_probs[step], values[step] = action, log_prob, value
            next_obs, reward, terminated, truncated, infos = envs.step(action.numpy())
            rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
            next_done = torch.as_tensor(np.logical_or(terminated, truncated), dtype=torch.float32)
            next_obs = torch.as_tensor(next_obs, dtype=torch.float32)
            # The raw return (RecordEpisodeStatistics, inside TERL) and TERL's shaped one.
            for episode in finished_episodes(infos):
                raw_returns.append(episode.raw_return)
                writer.add_scalar("charts/episodic_return", episode.raw_return, global_step)
                writer.add_scalar("charts/shaped_return", episode.shaped_return, global_step)
                writer.add_scalar("charts/episodic_length", episode.length, global_step)
                writer.add_scalar("terl/bits_per_step", episode.bits_per_step, global_step)

        # Generalized advantage estimation, bootstrapped from the value of the last observation.
        with torch.no_grad():
            next_value = agent.value(next_obs)
            advantages = torch.zeros(shape)
            last = torch.zeros(args.num_envs)
            for t in reversed(range(args.num_steps)):
                not_done = 1.0 - (next_done if t == args.num_steps - 1 else dones[t + 1])
                following = next_value if t == args.num_steps - 1 else values[t + 1]
                delta = rewards[t] + args.gamma * following * not_done - values[t]
                last = delta + args.gamma * args.gae_lambda * not_done * last
                advantages[t] = last
            returns = advantages + values

        b_obs, b_actions = observations.reshape(-1, obs_dim), actions.reshape(-1, action_dim)
        b_log_probs, b_advantages = log_probs.reshape(-1), advantages.reshape(-1)
        b_returns, b_values = returns.reshape(-1), values.reshape(-1)
        for _epoch in range(args.update_epochs):
            order = torch.randperm(batch_size)
            for first in range(0, batch_size, minibatch_size):
                index = order[first : first + minibatch_size]
                _, new_log_prob, entropy, new_value = agent.act(b_obs[index], b_actions[index])
                ratio = (new_log_prob - b_log_probs[index]).exp()
                adv = b_advantages[index]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                policy_loss = torch.max(
                    -adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                ).mean()
                # The value loss clipped around the rollout's values, as CleanRL does.
                clipped = b_values[index] + (new_value - b_values[index]).clamp(
                    -args.clip_coef, args.clip_coef
                )
                value_loss = (
                    0.5
                    * torch.max(
                        (new_value - b_returns[index]) ** 2, (clipped - b_returns[index]) ** 2
                    ).mean()
                )
                loss = policy_loss - args.ent_coef * entropy.mean() + args.vf_coef * value_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

        writer.add_scalar("losses/policy_loss", policy_loss.item(), global_step)
        writer.add_scalar("losses/value_loss", value_loss.item(), global_step)
        writer.add_scalar("terl/alpha", terl.alpha, global_step)
        writer.add_scalar("charts/SPS", global_step / (time.time() - start), global_step)

    envs.close()
    writer.close()
    summary = {
        "steps": float(global_step),
        "episodes": float(len(raw_returns)),
        "mean_raw_return_last_10": float(np.mean(raw_returns[-10:])) if raw_returns else np.nan,
    }
    print(
        f"PPO + TERL (alpha {args.alpha:g}) on {args.env_id}: {global_step} steps, "
        f"{len(raw_returns)} episodes, last 10 raw returns {summary['mean_raw_return_last_10']:.1f}"
        f"; TensorBoard logs in {folder}"
    )
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
