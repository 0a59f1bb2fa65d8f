"""One way to make every task of the paper: DMC through Shimmy, Gymnasium MuJoCo, and others."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

DMC_PREFIX = "dm_control/"


@dataclass(frozen=True)
class TaskInfo:
    """A task of the paper's benchmark (paper table "task description").

    Attributes:
        env_id: Gymnasium id.
        obs_dim: Flat observation size.
        action_dim: Action size.
        alpha: The paper's TERL alpha for this task.
    """

    env_id: str
    obs_dim: int
    action_dim: int
    alpha: float


PAPER_DMC_TASKS: dict[str, TaskInfo] = {
    "hopper-stand": TaskInfo("dm_control/hopper-stand-v0", 15, 4, 1e-5),
    "walker-walk": TaskInfo("dm_control/walker-walk-v0", 24, 6, 1e-4),
    "cheetah-run": TaskInfo("dm_control/cheetah-run-v0", 17, 6, 1e-5),
    "humanoid-walk": TaskInfo("dm_control/humanoid-walk-v0", 67, 21, 1e-5),
    "quadruped-walk": TaskInfo("dm_control/quadruped-walk-v0", 78, 12, 1e-5),
}
"""The paper's five DeepMind Control tasks by short name, with their sizes and alpha."""

OTHER_TASKS_ALPHA = 1e-5
"""The alpha of a task outside :data:`PAPER_DMC_TASKS`: the paper's on H1 walk, its sixth task
(and on every task but walker-walk)."""


def paper_alpha(env_id: str) -> float:
    """The paper's alpha for a task: its entry in :data:`PAPER_DMC_TASKS`, else 1e-5.

    Args:
        env_id: A Gymnasium id (``dm_control/walker-walk-v0``) or a short name of the table
            (``walker-walk``).

    Example:
        >>> paper_alpha("dm_control/walker-walk-v0"), paper_alpha("terl/H1Walk-v0")
        (0.0001, 1e-05)
    """
    for name, task in PAPER_DMC_TASKS.items():
        if env_id in (task.env_id, name):
            return task.alpha
    return OTHER_TASKS_ALPHA


def register_dm_control() -> None:
    """Register Shimmy's ``dm_control/*`` ids with Gymnasium (idempotent)."""
    if not any(env_id.startswith(DMC_PREFIX) for env_id in gym.registry):
        import shimmy

        gym.register_envs(shimmy)


def _to_float32(obs: np.ndarray) -> np.ndarray:
    return np.asarray(obs, dtype=np.float32)


def _float32_observations(env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
    # DtypeObservation would warn about casting the float64 bounds; cast them ourselves.
    box = env.observation_space
    space = spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32)
    return gym.wrappers.TransformObservation(env, _to_float32, space)


def make_env(
    env_id: str,
    *,
    seed: int | None = None,
    render_mode: str | None = None,
    video_folder: str | os.PathLike[str] | None = None,
    video_episode_trigger: Callable[[int], bool] | None = None,
    record_statistics: bool = True,
    terl_alpha: float | None = None,
    terl_kwargs: dict[str, Any] | None = None,
    **make_kwargs: Any,
) -> gym.Env[Any, Any]:
    """Make a task with flat float32 observations, optionally TERL-wrapped and recorded.

    ``dm_control/<domain>-<task>-v0`` ids go through Shimmy; any other registered id (Gymnasium
    MuJoCo such as ``HalfCheetah-v5``, ``Pendulum-v1``, ``terl/H1Walk-v0`` ...) through
    :func:`gymnasium.make`. Dict observations are flattened (keys in the space's order) and every
    observation is cast to float32. The wrappers, inside out: the env, ``FlattenObservation``,
    a float32 cast, ``RecordVideo``, ``RecordEpisodeStatistics`` (so ``info["episode"]``
    holds the *raw* return), then :class:`~terl_wrappers.TrajectoryEntropyWrapper` when
    ``terl_alpha`` is given (its ``info["terl_episode"]`` holds the shaped return).

    Args:
        env_id: A Gymnasium id.
        seed: If given, seeds the action and observation spaces (pass it to ``reset`` too).
        render_mode: Gymnasium render mode; defaults to ``"rgb_array"`` when recording video.
        video_folder: If given, record episodes as MP4 files into this folder.
        video_episode_trigger: Which episodes to record (default: Gymnasium's cubic schedule).
        record_statistics: Add ``RecordEpisodeStatistics``.
        terl_alpha: If given, wrap with ``TrajectoryEntropyWrapper(alpha=terl_alpha)``.
        terl_kwargs: More keyword arguments for the TERL wrapper (e.g. ``seed``, ``device``).
        **make_kwargs: Passed to :func:`gymnasium.make`.

    Raises:
        gymnasium.error.Error: If the id is unknown (the message lists the paper's DMC ids).

    Example:
        >>> from terl_wrappers import make_env
        >>> env = make_env("dm_control/cheetah-run-v0", seed=0)
        >>> env.observation_space.shape, env.observation_space.dtype, env.action_space.shape
        ((17,), dtype('float32'), (6,))
    """
    if env_id.startswith(DMC_PREFIX):
        register_dm_control()
    if video_folder is not None and render_mode is None:
        render_mode = "rgb_array"
    try:
        env = gym.make(env_id, render_mode=render_mode, **make_kwargs)
    except gym.error.Error as err:
        known = ", ".join(t.env_id for t in PAPER_DMC_TASKS.values())
        raise type(err)(f"{err}. The paper's DMC tasks are: {known}") from err

    if not isinstance(env.observation_space, spaces.Box):
        env = gym.wrappers.FlattenObservation(env)
    if env.observation_space.dtype != np.float32:
        env = _float32_observations(env)
    if video_folder is not None:
        env = gym.wrappers.RecordVideo(
            env,
            video_folder=str(Path(video_folder)),
            episode_trigger=video_episode_trigger,
            disable_logger=True,
        )
    if record_statistics:
        env = gym.wrappers.RecordEpisodeStatistics(env)
    if terl_alpha is not None:
        # Imported here: the wrapper brings torch, which the env alone does not need.
        from terl_wrappers.wrappers import TrajectoryEntropyWrapper

        env = TrajectoryEntropyWrapper(env, alpha=terl_alpha, **(terl_kwargs or {}))
    if seed is not None:
        env.action_space.seed(seed)
        env.observation_space.seed(seed)
    return env
