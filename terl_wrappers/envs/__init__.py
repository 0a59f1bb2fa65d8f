"""Environment construction for the paper's tasks."""

import gymnasium as gym

from terl_wrappers.envs.factory import PAPER_DMC_TASKS, TaskInfo, make_env, paper_alpha

__all__ = ["PAPER_DMC_TASKS", "TaskInfo", "make_env", "paper_alpha"]

if "terl/H1Walk-v0" not in gym.registry:
    gym.register(
        id="terl/H1Walk-v0",
        entry_point="terl_wrappers.envs.h1_walk:H1WalkEnv",
        max_episode_steps=1000,
    )
