"""Trajectory containers, trajectory-wise splits, snapshot matrices and standardisation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass
class TrajectoryData:
    """Sampled trajectories: states X (N, T + 1, n) and inputs U (N, T, m), step dt."""

    X: np.ndarray
    U: np.ndarray
    dt: float
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    def __post_init__(self) -> None:
        self.X = np.asarray(self.X, float)
        self.U = np.asarray(self.U, float)
        if self.X.ndim != 3 or self.U.ndim != 3:
            raise ValueError(f"X and U must be 3-d, got shapes {self.X.shape}, {self.U.shape}")
        if self.U.shape[:2] != (self.X.shape[0], self.X.shape[1] - 1):
            raise ValueError(f"U shape {self.U.shape} does not match X shape {self.X.shape}")
        if not (np.isfinite(self.X).all() and np.isfinite(self.U).all()):
            raise ValueError("trajectory data contains NaN or inf")

    @property
    def n_trajectories(self) -> int:
        """Number of trajectories N."""
        return self.X.shape[0]

    @property
    def n_steps(self) -> int:
        """Transitions per trajectory T."""
        return self.U.shape[1]

    def subset(self, idx: Sequence[int] | np.ndarray) -> TrajectoryData:
        """The trajectories with indices ``idx``."""
        idx = np.asarray(idx, int)
        return TrajectoryData(self.X[idx], self.U[idx], self.dt, self.state_names, self.input_names)

    def rest_states(self, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """Last states (R, n) and inputs (R, m) of the trajectories that end at rest: the last
        step changes the state and the input by at most ``tol`` relative to their size."""

        def rel(a: np.ndarray) -> np.ndarray:
            return np.linalg.norm(a[:, -1] - a[:, -2], axis=1) / np.maximum(
                np.linalg.norm(a[:, -1], axis=1), 1e-12
            )

        if self.n_steps < 2:
            raise ValueError("rest states need trajectories of >= 2 transitions")
        change = np.maximum(rel(self.X), rel(self.U))
        ok = change <= tol
        if not ok.any():
            raise ValueError(
                f"model.rest_tol={tol:g}: none of the {self.n_trajectories} "
                f"training trajectories ends at rest (smallest last-step change "
                f"{change.min():.3g}); lengthen them or set model.rest_weight=0"
            )
        return self.X[ok, -1], self.U[ok, -1]

    def snapshots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Snapshot matrices (Xp, Xf, Up), one column per transition, trajectories appended."""
        n, m = self.X.shape[-1], self.U.shape[-1]
        xp = self.X[:, :-1].reshape(-1, n).T
        xf = self.X[:, 1:].reshape(-1, n).T
        up = self.U.reshape(-1, m).T
        return xp, xf, up


@dataclass
class Split:
    """Trajectory indices of the train, validation and test sets (disjoint)."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray


def split_trajectories(n: int, n_val: int, n_test: int, seed: int = 0) -> Split:
    """Shuffle ``n`` trajectory indices with ``seed`` and split them into train / val / test."""
    if n_val < 0 or n_test < 0 or n - n_val - n_test < 1:
        raise ValueError(
            f"dataset.n_val={n_val} and dataset.n_test={n_test} leave no training "
            f"trajectories out of {n}"
        )
    perm = np.random.default_rng(seed).permutation(n)
    return Split(
        train=np.sort(perm[n_val + n_test :]),
        val=np.sort(perm[:n_val]),
        test=np.sort(perm[n_val : n_val + n_test]),
    )


@dataclass
class Standardizer:
    """Per-dimension affine scaling z = (x - mean) / std, fitted on training data only."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, values: np.ndarray, eps: float = 1e-8) -> Standardizer:
        """Fit on ``values`` (..., d): mean and std over all leading axes."""
        flat = np.asarray(values, float).reshape(-1, values.shape[-1])
        std = flat.std(axis=0)
        return cls(mean=flat.mean(axis=0), std=np.where(std > eps, std, 1.0))

    @classmethod
    def identity(cls, dim: int) -> Standardizer:
        """The scaling that changes nothing."""
        return cls(mean=np.zeros(dim), std=np.ones(dim))

    def transform(self, x):
        """Scale ``x`` (numpy array or torch tensor)."""
        return (x - _like(self.mean, x)) / _like(self.std, x)

    def inverse(self, z):
        """Undo :meth:`transform`."""
        return z * _like(self.std, z) + _like(self.mean, z)

    def to_dict(self) -> dict[str, list[float]]:
        """Plain lists, for JSON."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


def _like(a: np.ndarray, ref):
    """``a`` as the array type and dtype of ``ref`` (numpy or torch)."""
    if isinstance(ref, np.ndarray) or np.isscalar(ref):
        return a
    import torch

    return torch.as_tensor(a, dtype=ref.dtype, device=ref.device)
