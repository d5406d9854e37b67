"""Training-data generators: simulate a `System` under families of input signals."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ssprog.data.trajectories import TrajectoryData
from ssprog.simulate import rk4
from ssprog.systems.base import System


def _initial_states(system: System, n: int, low, high, rng: np.random.Generator) -> np.ndarray:
    low = np.broadcast_to(np.asarray(low, float), (system.n_states,))
    high = np.broadcast_to(np.asarray(high, float), (system.n_states,))
    if np.any(low > high):
        raise ValueError(f"dataset.x0_low {low.tolist()} is above dataset.x0_high {high.tolist()}")
    return rng.uniform(low, high, size=(n, system.n_states))


def step_inputs(
    system: System,
    n_trajectories: int = 100,
    n_steps: int = 100,
    x0_low: float | Sequence[float] = 0.0,
    x0_high: float | Sequence[float] = 10.0,
    substeps: int = 2,
    seed: int = 0,
) -> TrajectoryData:
    """Trajectories from random initial states, each under its own random constant input.

    Inputs are uniform in the system's input box; ``n_steps`` samples are taken per trajectory
    (so each holds ``n_steps - 1`` transitions, as in the paper's 100 time steps).
    """
    if n_trajectories < 1:
        raise ValueError(f"dataset.n_trajectories must be >= 1, got {n_trajectories}")
    if n_steps < 2:
        raise ValueError(f"dataset.n_steps must be >= 2, got {n_steps}")
    rng = np.random.default_rng(seed)
    x0 = _initial_states(system, n_trajectories, x0_low, x0_high, rng)
    u = rng.uniform(system.input_low, system.input_high, size=(n_trajectories, system.n_inputs))
    X = rk4(system, x0, u, n_steps - 1, substeps=substeps)
    U = np.repeat(u[:, None], n_steps - 1, axis=1)
    return TrajectoryData(X, U, system.dt, system.state_names, system.input_names)
