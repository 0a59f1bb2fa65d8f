"""Shared test fixtures: small deterministic environments with known structure."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from terl_wrappers.analysis.runs import torch_threads


class PeriodicEnv(gym.Env[np.ndarray, np.ndarray]):
    """A phase that advances by a fixed step; observation ``[sin, cos, episode index]``.

    Actions are ignored by the dynamics, so a policy that plays a fixed function of the phase has
    perfectly predictable actions. ``nan_at`` makes the observation non-finite at those steps.
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        action_low: float | np.ndarray = -1.0,
        action_high: float | np.ndarray = 1.0,
        action_dim: int = 2,
        episode_length: int = 50,
        nan_at: tuple[int, ...] = (),
        nan_reward_at: tuple[int, ...] = (),
    ) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Box(
            action_low, action_high, shape=(action_dim,), dtype=np.float32
        )
        self.episode_length = episode_length
        self.nan_at = set(nan_at)
        self.nan_reward_at = set(nan_reward_at)
        self.episode = -1
        self.t = 0
        self.total_steps = 0

    def _obs(self) -> np.ndarray:
        phase = 0.3 * self.t
        obs = np.array([math.sin(phase), math.cos(phase), self.episode], dtype=np.float32)
        if self.total_steps in self.nan_at:
            obs[0] = np.nan
        return obs

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.t += 1
        self.total_steps += 1
        reward = float(-np.square(action).sum())
        if self.total_steps in self.nan_reward_at:
            reward = math.nan
        return self._obs(), reward, False, self.t >= self.episode_length, {}


def periodic_action(obs: np.ndarray) -> np.ndarray:
    """A predictable policy for :class:`PeriodicEnv`: a fixed function of the phase."""
    s, c = float(obs[0]), float(obs[1])
    return np.array([2 * s * c, c * c - s * s], dtype=np.float32) * 0.8


@pytest.fixture
def periodic_env_cls() -> type[PeriodicEnv]:
    return PeriodicEnv


@pytest.fixture
def periodic_policy():
    return periodic_action


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tests: small updates on a shared 2-core machine gain
    nothing from a second thread, only contention (use with ``pytest.mark.usefixtures``)."""
    with torch_threads(1):
        yield
