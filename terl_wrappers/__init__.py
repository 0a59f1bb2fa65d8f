"""terl-wrappers: Trajectory Entropy Reinforcement Learning for any Gymnasium environment.

The names below are imported on first use: ``import terl_wrappers`` (and so ``terl --help`` and
every ``import terl_wrappers.<module>``) does not pay for torch, Gymnasium and MuJoCo until one
of them is needed. ``terl/H1Walk-v0`` is registered when :mod:`terl_wrappers.envs` is imported
(``make_env`` and ``paper_alpha`` come from there).
"""

from __future__ import annotations

import importlib
import os
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from terl_wrappers.entropy_model import (
        EntropyModelConfig,
        NumpyEntropyModel,
        TrajectoryEntropyModel,
    )
    from terl_wrappers.envs import PAPER_DMC_TASKS, TaskInfo, make_env, paper_alpha
    from terl_wrappers.online_trainer import OnlineEntropyTrainer, TerlConfig, TrainingConfig
    from terl_wrappers.wrappers import (
        ActionDelay,
        ActionNoise,
        ActuatorStrength,
        DroppedActions,
        DroppedObservations,
        FrictionScale,
        GravityScale,
        MassScale,
        ObservationNoise,
        RandomPush,
        StuckActions,
        TrajectoryEntropyVectorWrapper,
        TrajectoryEntropyWrapper,
    )

__version__ = "0.1.0"


def select_mujoco_gl() -> str | None:
    """Choose MuJoCo's rendering backend: ``MUJOCO_GL=egl`` on a machine without a display.

    A backend the user set (``MUJOCO_GL`` in the environment) is kept. MuJoCo and dm_control read
    the variable once, when they are first imported, so the package calls this when it is
    imported, before any of its modules imports MuJoCo; it is the one place that chooses.

    Returns:
        The backend in use, or ``None`` for MuJoCo's default (GLFW, on a display).
    """
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    return os.environ.get("MUJOCO_GL")


select_mujoco_gl()

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    "EntropyModelConfig": "terl_wrappers.entropy_model",
    "NumpyEntropyModel": "terl_wrappers.entropy_model",
    "TrajectoryEntropyModel": "terl_wrappers.entropy_model",
    "PAPER_DMC_TASKS": "terl_wrappers.envs",
    "TaskInfo": "terl_wrappers.envs",
    "make_env": "terl_wrappers.envs",
    "paper_alpha": "terl_wrappers.envs",
    "OnlineEntropyTrainer": "terl_wrappers.online_trainer",
    "TerlConfig": "terl_wrappers.online_trainer",
    "TrainingConfig": "terl_wrappers.online_trainer",
    "ActionDelay": "terl_wrappers.wrappers",
    "ActionNoise": "terl_wrappers.wrappers",
    "ActuatorStrength": "terl_wrappers.wrappers",
    "DroppedActions": "terl_wrappers.wrappers",
    "DroppedObservations": "terl_wrappers.wrappers",
    "FrictionScale": "terl_wrappers.wrappers",
    "GravityScale": "terl_wrappers.wrappers",
    "MassScale": "terl_wrappers.wrappers",
    "ObservationNoise": "terl_wrappers.wrappers",
    "RandomPush": "terl_wrappers.wrappers",
    "StuckActions": "terl_wrappers.wrappers",
    "TrajectoryEntropyVectorWrapper": "terl_wrappers.wrappers",
    "TrajectoryEntropyWrapper": "terl_wrappers.wrappers",
}

__all__ = [
    "PAPER_DMC_TASKS",
    "ActionDelay",
    "ActionNoise",
    "ActuatorStrength",
    "DroppedActions",
    "DroppedObservations",
    "EntropyModelConfig",
    "FrictionScale",
    "GravityScale",
    "MassScale",
    "NumpyEntropyModel",
    "ObservationNoise",
    "OnlineEntropyTrainer",
    "RandomPush",
    "StuckActions",
    "TaskInfo",
    "TerlConfig",
    "TrainingConfig",
    "TrajectoryEntropyModel",
    "TrajectoryEntropyVectorWrapper",
    "TrajectoryEntropyWrapper",
    "__version__",
    "make_env",
    "paper_alpha",
    "select_mujoco_gl",
]


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use (PEP 562) and keep the name here."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
