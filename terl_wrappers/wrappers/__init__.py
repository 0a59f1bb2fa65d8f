"""Gymnasium wrappers: the TERL reward wrapper."""

from terl_wrappers.wrappers.perturbations import ActionNoise, MassScale, ObservationNoise
from terl_wrappers.wrappers.trajectory_entropy import TrajectoryEntropyWrapper

__all__ = [
    "ActionNoise",
    "MassScale",
    "ObservationNoise",
    "TrajectoryEntropyWrapper",
]
