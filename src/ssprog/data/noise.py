"""Gaussian measurement noise on simulated states (``dataset.noise``, ``dataset.noise_kind``).

``relative``: the noise on state i has standard deviation ``sigma * std_i``, std_i the standard
deviation of state i over every sample of the noise-free dataset (one number per state, so a
state near zero is as noisy as elsewhere, as an instrument's noise floor is, and the level is
comparable across states of different magnitude). ``absolute``: standard deviation ``sigma``
in the states' units. Inputs are not perturbed (they are set, not measured).
"""

from __future__ import annotations

import numpy as np

from ssprog.data.trajectories import TrajectoryData

NOISE_KINDS = ("relative", "absolute")

#: the noise draws' own stream of the job seed (the generator and the split use the seed alone)
NOISE_STREAM = 0x6E6F6973


def noise_std(X: np.ndarray, sigma: float, kind: str) -> np.ndarray:
    """The noise's standard deviation per state (n,) for states ``X`` (..., n)."""
    if kind not in NOISE_KINDS:
        raise ValueError(f"dataset.noise_kind: must be one of {list(NOISE_KINDS)}, got {kind!r}")
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"dataset.noise: must be a finite number >= 0, got {sigma}")
    n = X.shape[-1]
    if kind == "absolute":
        return np.full(n, float(sigma))
    return float(sigma) * np.asarray(X, float).reshape(-1, n).std(axis=0)


def with_noise(data: TrajectoryData, sigma: float, kind: str, seed: int) -> TrajectoryData:
    """``data`` with Gaussian noise added to every sample of the states (seeded by ``seed``;
    trajectory k's noise depends only on the seed and k's place, not on any split)."""
    scale = noise_std(data.X, sigma, kind)
    eps = np.random.default_rng([NOISE_STREAM, seed]).standard_normal(data.X.shape)
    return TrajectoryData(data.X + eps * scale, data.U, data.dt, data.state_names, data.input_names)
