"""terl-wrappers: Trajectory Entropy Reinforcement Learning for any Gymnasium environment."""

from terl_wrappers.entropy_model import (
    EntropyModelConfig,
    NumpyEntropyModel,
    TrajectoryEntropyModel,
)
from terl_wrappers.envs import PAPER_DMC_TASKS, TaskInfo, make_env, paper_alpha
from terl_wrappers.online_trainer import OnlineEntropyTrainer, TrainingConfig
from terl_wrappers.wrappers import (
    ActionNoise,
    MassScale,
    ObservationNoise,
    TrajectoryEntropyVectorWrapper,
    TrajectoryEntropyWrapper,
)

__version__ = "0.1.0"

__all__ = [
    "PAPER_DMC_TASKS",
    "ActionNoise",
    "EntropyModelConfig",
    "MassScale",
    "NumpyEntropyModel",
    "ObservationNoise",
    "OnlineEntropyTrainer",
    "TaskInfo",
    "TrainingConfig",
    "TrajectoryEntropyModel",
    "TrajectoryEntropyVectorWrapper",
    "TrajectoryEntropyWrapper",
    "__version__",
    "make_env",
    "paper_alpha",
]
