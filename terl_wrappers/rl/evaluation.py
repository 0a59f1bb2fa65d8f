"""Evaluation: episodes of a policy from fixed reset seeds, and what they record.

Every script evaluates with :func:`evaluate` from :data:`EVAL_SEED` on, so the same episodes are
seen at every evaluation and by every run; :class:`EvalResult` holds their returns and the
trajectories (``eval_trajectories.npz``) that the analysis tools read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from terl_wrappers.io import atomic_write
from terl_wrappers.rl.policy import Policy
from terl_wrappers.spaces import ActionNormalizer

EVAL_SEED = 10**6
"""Reset seed of the first evaluation episode (the same episodes at every evaluation)."""


@dataclass
class EvalResult:
    """Evaluation episodes: returns and the trajectories the analysis tools read.

    Attributes:
        returns: Return of each episode, shape ``(episodes,)``.
        lengths: Steps of each episode, shape ``(episodes,)``.
        states: The states the actions were chosen on, all episodes concatenated, ``(N, obs_dim)``.
        actions: The actions sent to the env (its scale), ``(N, action_dim)``.
        rewards: The rewards received, ``(N,)``.
    """

    returns: np.ndarray
    lengths: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray

    @property
    def mean_return(self) -> float:
        """Mean return over the episodes."""
        return float(self.returns.mean())

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an ``.npz``: ``states`` (N, obs_dim), ``actions`` (N, action_dim, the env's
        scale), ``rewards`` (N,), all episodes concatenated, and ``lengths``, ``returns``."""
        arrays = {
            "states": self.states,
            "actions": self.actions,
            "rewards": self.rewards,
            "lengths": self.lengths,
            "returns": self.returns,
        }
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def evaluate(
    policy: Policy,
    env: gym.Env[Any, Any],
    action_normalizer: ActionNormalizer,
    episodes: int,
    seed: int,
    deterministic: bool = True,
) -> EvalResult:
    """Run ``episodes`` episodes (reset seeds ``seed, seed+1, ...``) and record them.

    ``states`` are the observations the actions were chosen on; the next state of the last step
    of an episode is not included.

    Args:
        policy: Acts on one flat observation with normalized actions (``policy.act``).
        env: The environment, with flat observations.
        action_normalizer: Maps the policy's normalized actions to the env's scale.
        episodes: How many episodes.
        seed: Reset seed of the first episode.
        deterministic: Act with the mean action (else sample the policy).
    """
    returns, lengths, states, actions, rewards = [], [], [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        done, total, length = False, 0.0, 0
        while not done:
            action = action_normalizer.to_env(policy.act(obs, deterministic=deterministic))
            next_obs, reward, terminated, truncated, _ = env.step(action)
            states.append(np.asarray(obs, np.float32))
            actions.append(np.asarray(action, np.float32).reshape(-1))
            rewards.append(float(reward))
            total += float(reward)
            length += 1
            obs, done = next_obs, terminated or truncated
        returns.append(total)
        lengths.append(length)
    return EvalResult(
        returns=np.asarray(returns),
        lengths=np.asarray(lengths),
        states=np.stack(states),
        actions=np.stack(actions),
        rewards=np.asarray(rewards, np.float32),
    )
