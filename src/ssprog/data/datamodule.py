"""LightningDataModule serving scaled trajectory windows (train) and whole trajectories (eval)."""

from __future__ import annotations

from collections.abc import Iterator

import lightning as L
import numpy as np
import torch
from torch.utils.data import BatchSampler, DataLoader, RandomSampler, TensorDataset

from ssprog.data.trajectories import Standardizer, TrajectoryData


def windows(data: TrajectoryData, length: int) -> tuple[np.ndarray, np.ndarray]:
    """All windows of ``length`` transitions: states (W, length + 1, n), inputs (W, length, m)."""
    length = min(length, data.n_steps)
    starts = range(data.n_steps - length + 1)
    xs = np.concatenate([data.X[:, s : s + length + 1] for s in starts])
    us = np.concatenate([data.U[:, s : s + length] for s in starts])
    return xs, us


class TensorBatches:
    """Batches of tensors indexed directly (no DataLoader, no per-sample collate): the batches
    of ``BatchSampler(sampler, batch_size)``; one seed draw per epoch from ``generator`` as a
    single-process DataLoader makes, so that the batches equal the DataLoader's."""

    def __init__(
        self,
        tensors: list[torch.Tensor],
        sampler: RandomSampler,
        batch_size: int,
        generator: torch.Generator,
    ) -> None:
        self.tensors, self.generator = tensors, generator
        self.batches = BatchSampler(sampler, batch_size, drop_last=False)

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self) -> Iterator[list[torch.Tensor]]:
        order = iter(self.batches)
        torch.empty((), dtype=torch.int64).random_(generator=self.generator)  # as DataLoader
        for idx in order:
            i = torch.as_tensor(idx)
            yield [t[i] for t in self.tensors]


class TrajectoryDataModule(L.LightningDataModule):
    """Train on windows of ``window`` transitions; validate / test on whole trajectories.

    ``windows_per_epoch`` (None: all windows, reshuffled each epoch): that many windows per
    epoch, drawn without replacement from all of them (more than there are: whole
    reshufflings, then the rest), from the seeded generator. ``tensor_batches``: the same
    batches indexed from tensors (`TensorBatches`) instead of through a DataLoader."""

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
        if windows_per_epoch is not None and windows_per_epoch < 1:
            raise ValueError(
                f"trainer.windows_per_epoch: >= 1 or null (all windows), got {windows_per_epoch}"
            )
        self.train, self.val, self.test = train, val, test
        self.x_scaler, self.u_scaler = x_scaler, u_scaler
        self.window, self.batch_size, self.seed = window, batch_size, seed
        self.windows_per_epoch, self.tensor_batches = windows_per_epoch, tensor_batches

    def _scaled(self, x: np.ndarray, u: np.ndarray) -> list[torch.Tensor]:
        return [
            torch.as_tensor(self.x_scaler.transform(x), dtype=torch.float32),
            torch.as_tensor(self.u_scaler.transform(u), dtype=torch.float32),
        ]

    def train_dataloader(self) -> DataLoader | TensorBatches:
        tensors = self._scaled(*windows(self.train, self.window))
        ds = TensorDataset(*tensors)
        gen = torch.Generator().manual_seed(self.seed)
        if self.windows_per_epoch is None and not self.tensor_batches:  # the default
            return DataLoader(
                ds, batch_size=self.batch_size, shuffle=True, generator=gen, num_workers=0
            )
        sampler = RandomSampler(ds, num_samples=self.windows_per_epoch, generator=gen)
        if self.tensor_batches:
            return TensorBatches(tensors, sampler, self.batch_size, gen)
        return DataLoader(
            ds, batch_size=self.batch_size, sampler=sampler, generator=gen, num_workers=0
        )

    def _whole(self, data: TrajectoryData) -> DataLoader:
        z, v = self._scaled(data.X, data.U)
        ds = TensorDataset(z, v, torch.as_tensor(data.X, dtype=torch.float32))
        return DataLoader(ds, batch_size=len(ds), num_workers=0)

    def val_dataloader(self) -> DataLoader:
        return self._whole(self.val)

    def test_dataloader(self) -> DataLoader:
        return self._whole(self.test)
