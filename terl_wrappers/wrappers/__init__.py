"""Gymnasium wrappers: the TERL reward wrappers (single and vector env) and perturbations."""

from terl_wrappers.wrappers.perturbations import (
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
)
from terl_wrappers.wrappers.trajectory_entropy import TrajectoryEntropyWrapper
from terl_wrappers.wrappers.vector import TrajectoryEntropyVectorWrapper

__all__ = [
    "ActionDelay",
    "ActionNoise",
    "ActuatorStrength",
    "DroppedActions",
    "DroppedObservations",
    "FrictionScale",
    "GravityScale",
    "MassScale",
    "ObservationNoise",
    "RandomPush",
    "StuckActions",
    "TrajectoryEntropyVectorWrapper",
    "TrajectoryEntropyWrapper",
]
