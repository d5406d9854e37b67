"""Stage 1: the trajectories of a job, split into train / validation / test, and the scalers."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ssprog.data.trajectories import Split, Standardizer, TrajectoryData, split_trajectories
from ssprog.systems.base import System

#: simulates or loads a job's trajectories: (system, seed) -> data
DataSource = Callable[..., TrajectoryData]


@dataclass(frozen=True)
class PreparedData:
    """The split trajectories and the scalers fitted on the training part."""

    train: TrajectoryData
    val: TrajectoryData
    test: TrajectoryData
    split: Split
    x_scaler: Standardizer
    u_scaler: Standardizer

    def split_lists(self) -> dict[str, list[int]]:
        """The trajectory indices of each part (``split.json``)."""
        s = self.split
        return {"train": s.train.tolist(), "val": s.val.tolist(), "test": s.test.tolist()}


def prepare_data(
    source: DataSource, system: System, n_val: int, n_test: int, seed: int
) -> PreparedData:
    """Simulate or load the trajectories (``source(system=..., seed=...)``), split them by
    ``seed`` and standardise on the training part."""
    data = source(system=system, seed=seed)
    split = split_trajectories(data.n_trajectories, n_val, n_test, seed=seed)
    train, val, test = (data.subset(i) for i in (split.train, split.val, split.test))
    return PreparedData(
        train, val, test, split, Standardizer.fit(train.X), Standardizer.fit(train.U)
    )
