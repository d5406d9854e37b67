"""LightningDataModule serving scaled trajectory windows (train) and whole trajectories (eval)."""

from __future__ import annotations

import lightning as L
import torch
from torch.utils.data import DataLoader, TensorDataset

from ssprog.data.batches import TensorBatches, check_windows_per_epoch, scaled, train_batches
from ssprog.data.trajectories import Standardizer, TrajectoryData


class TrajectoryDataModule(L.LightningDataModule):
    """Train on windows of ``window`` transitions (`train_batches`); validate / test on whole
    trajectories."""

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
        windows_per_epoch: int | None = None,
        tensor_batches: bool = False,
    ) -> None:
        super().__init__()
        check_windows_per_epoch(windows_per_epoch)  # named before training starts
        self.train, self.val, self.test = train, val, test
        self.x_scaler, self.u_scaler = x_scaler, u_scaler
        self.window, self.batch_size, self.seed = window, batch_size, seed
        self.windows_per_epoch, self.tensor_batches = windows_per_epoch, tensor_batches

    def train_dataloader(self) -> DataLoader | TensorBatches:
        return train_batches(
            self.train,
            self.x_scaler,
            self.u_scaler,
            self.window,
            self.batch_size,
            self.seed,
            self.windows_per_epoch,
            self.tensor_batches,
        )

    def _whole(self, data: TrajectoryData) -> DataLoader:
        z, v = scaled(data.X, data.U, self.x_scaler, self.u_scaler)
        ds = TensorDataset(z, v, torch.as_tensor(data.X, dtype=torch.float32))
        return DataLoader(ds, batch_size=len(ds), num_workers=0)

    def val_dataloader(self) -> DataLoader:
        return self._whole(self.val)

    def test_dataloader(self) -> DataLoader:
        return self._whole(self.test)
