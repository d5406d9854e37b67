"""Trajectory data: containers, generators, splits, standardisation, training batches and the
Lightning datamodule."""

from ssprog.data.generators import step_inputs
from ssprog.data.trajectories import Split, Standardizer, TrajectoryData, split_trajectories

__all__ = ["Split", "Standardizer", "TrajectoryData", "split_trajectories", "step_inputs"]
