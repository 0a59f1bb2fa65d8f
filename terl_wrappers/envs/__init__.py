"""Environment construction for the paper's tasks."""

from terl_wrappers.envs.factory import PAPER_DMC_TASKS, TaskInfo, make_env, paper_alpha

__all__ = ["PAPER_DMC_TASKS", "TaskInfo", "make_env", "paper_alpha"]
