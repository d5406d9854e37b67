"""LightningDataModule serving scaled trajectory windows (train) and whole trajectories (eval)."""

from __future__ import annotations

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, TensorDataset

from ssprog.data.trajectories import Standardizer, TrajectoryData


def windows(data: TrajectoryData, length: int) -> tuple[np.ndarray, np.ndarray]:
    """All windows of ``length`` transitions: states (W, length + 1, n), inputs (W, length, m)."""
    length = min(length, data.n_steps)
    starts = range(data.n_steps - length + 1)
    xs = np.concatenate([data.X[:, s : s + length + 1] for s in starts])
    us = np.concatenate([data.U[:, s : s + length] for s in starts])
    return xs, us


class TrajectoryDataModule(L.LightningDataModule):
    """Train on windows of ``window`` transitions; validate / test on whole trajectories."""

    def __init__(
        self,
        train: TrajectoryData,
        val: TrajectoryData,
        test: TrajectoryData,
        x_scaler: Standardizer,
        u_scaler: Standardizer,
        window: int = 30,
        batch_size: int = 256,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.train, self.val, self.test = train, val, test
        self.x_scaler, self.u_scaler = x_scaler, u_scaler
        self.window, self.batch_size, self.seed = window, batch_size, seed

    def _scaled(self, x: np.ndarray, u: np.ndarray) -> list[torch.Tensor]:
        return [
            torch.as_tensor(self.x_scaler.transform(x), dtype=torch.float32),
            torch.as_tensor(self.u_scaler.transform(u), dtype=torch.float32),
        ]

    def train_dataloader(self) -> DataLoader:
        ds = TensorDataset(*self._scaled(*windows(self.train, self.window)))
        gen = torch.Generator().manual_seed(self.seed)
        return DataLoader(
            ds, batch_size=self.batch_size, shuffle=True, generator=gen, num_workers=0
        )

    def _whole(self, data: TrajectoryData) -> DataLoader:
        z, v = self._scaled(data.X, data.U)
        ds = TensorDataset(z, v, torch.as_tensor(data.X, dtype=torch.float32))
        return DataLoader(ds, batch_size=len(ds), num_workers=0)

    def val_dataloader(self) -> DataLoader:
        return self._whole(self.val)

    def test_dataloader(self) -> DataLoader:
        return self._whole(self.test)
