"""Gymnasium wrappers: the TERL reward wrappers (single and vector env) and perturbations."""

from terl_wrappers.wrappers.perturbations import ActionNoise, MassScale, ObservationNoise
from terl_wrappers.wrappers.trajectory_entropy import TrajectoryEntropyWrapper
from terl_wrappers.wrappers.vector import TrajectoryEntropyVectorWrapper

__all__ = [
    "ActionNoise",
    "MassScale",
    "ObservationNoise",
    "TrajectoryEntropyVectorWrapper",
    "TrajectoryEntropyWrapper",
]
