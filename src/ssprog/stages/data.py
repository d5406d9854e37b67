"""Stage 1: the trajectories of a job, split into train / validation / test, and the scalers."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ssprog.data.noise import noise_std, with_noise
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
    #: the measurement noise's standard deviation per state on train / val (None: noise-free)
    noise_std: np.ndarray | None = None
    noise: float = 0.0  # its level, as configured (dataset.noise, dataset.noise_kind)
    noise_kind: str = "relative"

    def noise_note(self) -> str | None:
        """What noise the training / validation states carry, for the run's summary."""
        if self.noise_std is None:
            return None
        if self.noise_kind == "absolute":
            return f"training / validation states with Gaussian noise of std {self.noise:.3g}"
        return (
            f"training / validation states with Gaussian noise of {self.noise:.3g} x each "
            "state's std"
        )

    def split_lists(self) -> dict[str, list[int]]:
        """The trajectory indices of each part (``split.json``)."""
        s = self.split
        return {"train": s.train.tolist(), "val": s.val.tolist(), "test": s.test.tolist()}


def prepare_data(
    source: DataSource,
    system: System,
    n_val: int,
    n_test: int,
    seed: int,
    noise: float = 0.0,
    noise_kind: str = "relative",
) -> PreparedData:
    """Simulate or load the trajectories (``source(system=..., seed=...)``), split them by
    ``seed`` and standardise on the training part.

    ``noise`` > 0: Gaussian measurement noise (`ssprog.data.noise`, seeded by ``seed``) on the
    states of the training and validation trajectories; the test trajectories stay noise-free,
    so the test error is against the noise-free truth."""
    data = source(system=system, seed=seed)
    split = split_trajectories(data.n_trajectories, n_val, n_test, seed=seed)
    measured, scale = data, None
    if noise > 0:
        measured = with_noise(data, noise, noise_kind, seed)
        scale = noise_std(data.X, noise, noise_kind)
    train, val = (measured.subset(i) for i in (split.train, split.val))
    test = data.subset(split.test)
    x_scaler, u_scaler = Standardizer.fit(train.X), Standardizer.fit(train.U)
    return PreparedData(train, val, test, split, x_scaler, u_scaler, scale, noise, noise_kind)
