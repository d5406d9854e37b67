"""Training batches of scaled trajectory windows, without Lightning: the windows, the seeded
epoch of batches (a DataLoader, or `TensorBatches` indexed from tensors) and scaled tensors."""

from __future__ import annotations

from collections.abc import Iterator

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


def scaled(
    x: np.ndarray, u: np.ndarray, x_scaler: Standardizer, u_scaler: Standardizer
) -> list[torch.Tensor]:
    """States and inputs standardised, as float32 tensors."""
    return [
        torch.as_tensor(x_scaler.transform(x), dtype=torch.float32),
        torch.as_tensor(u_scaler.transform(u), dtype=torch.float32),
    ]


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


def check_windows_per_epoch(windows_per_epoch: int | None) -> None:
    """ValueError naming ``trainer.windows_per_epoch`` unless it is >= 1 or None."""
    if windows_per_epoch is not None and windows_per_epoch < 1:
        raise ValueError(
            f"trainer.windows_per_epoch: >= 1 or null (all windows), got {windows_per_epoch}"
        )


def train_batches(
    train: TrajectoryData,
    x_scaler: Standardizer,
    u_scaler: Standardizer,
    window: int,
    batch_size: int,
    seed: int,
    windows_per_epoch: int | None = None,
    tensor_batches: bool = False,
) -> DataLoader | TensorBatches:
    """An epoch of shuffled batches of ``train``'s windows, drawn from a generator seeded with
    ``seed``. ``windows_per_epoch`` (None: all windows, reshuffled each epoch): that many
    windows per epoch, drawn without replacement from all of them (more than there are: whole
    reshufflings, then the rest). ``tensor_batches``: the same batches as `TensorBatches`."""
    check_windows_per_epoch(windows_per_epoch)
    tensors = scaled(*windows(train, window), x_scaler, u_scaler)
    ds = TensorDataset(*tensors)
    gen = torch.Generator().manual_seed(seed)
    if windows_per_epoch is None and not tensor_batches:  # the default
        return DataLoader(ds, batch_size=batch_size, shuffle=True, generator=gen, num_workers=0)
    sampler = RandomSampler(ds, num_samples=windows_per_epoch, generator=gen)
    if tensor_batches:
        return TensorBatches(tensors, sampler, batch_size, gen)
    return DataLoader(ds, batch_size=batch_size, sampler=sampler, generator=gen, num_workers=0)
