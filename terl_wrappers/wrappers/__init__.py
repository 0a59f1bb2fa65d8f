"""Gymnasium wrappers: the TERL reward wrapper."""

from terl_wrappers.wrappers.trajectory_entropy import TrajectoryEntropyWrapper

__all__ = ["TrajectoryEntropyWrapper"]
