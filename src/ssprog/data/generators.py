"""Training-data generators: simulate a `System` under families of input signals."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import qr

from ssprog.data.trajectories import TrajectoryData
from ssprog.simulate import simulate
from ssprog.systems.base import System


def _initial_states(
    system: System, n: int, low, high, rng: np.random.Generator, on_class: bool = False
) -> np.ndarray:
    low = np.broadcast_to(np.asarray(low, float), (system.n_states,))
    high = np.broadcast_to(np.asarray(high, float), (system.n_states,))
    if np.any(low > high):
        raise ValueError(f"dataset.x0_low {low.tolist()} is above dataset.x0_high {high.tolist()}")
    x = rng.uniform(low, high, size=(n, system.n_states))
    return onto_class(system, x, high - low) if on_class else x


def onto_class(system: System, x: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Move states (n, n_states) onto the conservation class of ``system.x0``: one pivot species
    per law (chosen by QR with column pivoting on the laws weighted by the box ``width``, so the
    species with the widest range that the laws weigh) is solved from the totals; the other
    species keep their values. A pivot that would be negative is an error."""
    key = "dataset.generator.on_class"
    C = system.conservation_laws()
    if C is None:
        raise ValueError(f"{key}: system '{system.name}' has no conservation laws")
    if system.x0 is None:
        raise ValueError(f"{key}: needs system.x0, whose totals define the class")
    totals = C @ np.asarray(system.x0, float)
    piv = qr(C * np.maximum(width, 1e-12), pivoting=True)[2][: len(C)]
    rest = np.setdiff1d(np.arange(system.n_states), piv)
    out = np.array(x, float)
    out[:, piv] = np.linalg.solve(C[:, piv], totals[:, None] - C[:, rest] @ out[:, rest].T).T
    if np.any(out[:, piv] < 0):
        names = [system.state_names[i] for i in piv]
        raise ValueError(
            f"{key}: the other species drawn in dataset.generator.x0_low / x0_high "
            f"exceed the totals {totals.tolist()} of system.x0, so {names} would be "
            "negative: narrow the box"
        )
    return out


def _draw_inputs(system: System, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Inputs uniform in the box, or log-uniform where ``system.input_scale`` is ``log``."""
    if getattr(system, "input_scale", "linear") == "log":
        low, high = np.log(system.input_low), np.log(system.input_high)
        return np.exp(rng.uniform(low, high, size=shape))
    return rng.uniform(system.input_low, system.input_high, size=shape)


def _check_counts(n_trajectories: int, n_steps: int) -> None:
    if n_trajectories < 1:
        raise ValueError(f"dataset.n_trajectories must be >= 1, got {n_trajectories}")
    if n_steps < 2:
        raise ValueError(f"dataset.n_steps must be >= 2, got {n_steps}")


def step_inputs(
    system: System,
    n_trajectories: int = 100,
    n_steps: int = 100,
    x0_low: float | Sequence[float] = 0.0,
    x0_high: float | Sequence[float] = 10.0,
    substeps: int = 2,
    seed: int = 0,
    n_unforced: int = 0,
    on_class: bool = False,
) -> TrajectoryData:
    """Trajectories from random initial states, each under its own random constant input,
    then ``n_unforced`` more with u = 0 (for two-stage DMDc).

    Inputs are uniform in the system's input box (log-uniform where ``system.input_scale`` is
    ``log``); ``n_steps`` samples are taken per trajectory
    (so each holds ``n_steps - 1`` transitions, as in the paper's 100 time steps).
    ``on_class``: initial states on the conservation class of ``system.x0`` (`onto_class`).
    Simulated with ``system.integrator`` (`ssprog.simulate.simulate`; ``substeps``: RK4 only).
    """
    _check_counts(n_trajectories, n_steps)
    rng = np.random.default_rng(seed)
    x0 = _initial_states(system, n_trajectories, x0_low, x0_high, rng, on_class)
    u = _draw_inputs(system, rng, (n_trajectories, system.n_inputs))
    if n_unforced < 0:
        raise ValueError(f"dataset.n_unforced must be >= 0, got {n_unforced}")
    x0 = np.vstack([x0, _initial_states(system, n_unforced, x0_low, x0_high, rng, on_class)])
    u = np.vstack([u, np.zeros((n_unforced, system.n_inputs))])
    X = simulate(system, x0, u, n_steps - 1, substeps=substeps)
    U = np.repeat(u[:, None], n_steps - 1, axis=1)
    return TrajectoryData(X, U, system.dt, system.state_names, system.input_names)


RAMP_STARTS = ("random", "low", "below")


def check_ramp_options(system: System, input_scale: str, start: str) -> None:
    """Refuse unknown ``input_scale`` / ``start`` values of `ramp_inputs` (naming the key)."""
    if input_scale not in ("linear", "log"):
        raise ValueError(
            f"dataset.generator.input_scale: must be 'linear' or 'log', got {input_scale!r}"
        )
    if start not in RAMP_STARTS:
        raise ValueError(
            f"dataset.generator.start: must be one of {list(RAMP_STARTS)}, got {start!r}"
        )
    if input_scale == "log" and np.any(np.asarray(system.input_low) <= 0):
        raise ValueError(
            "dataset.generator.input_scale: log needs system.input_low > 0, got "
            f"{np.asarray(system.input_low).tolist()}"
        )


def ramp_inputs(
    system: System,
    n_trajectories: int = 80,
    n_steps: int = 1000,
    x0_low: float | Sequence[float] = 0.0,
    x0_high: float | Sequence[float] = 1.0,
    tau_low: float = 100.0,
    tau_high: float = 2000.0,
    substeps: int = 1,
    seed: int = 0,
    input_scale: str = "linear",
    start: str = "random",
    on_class: bool = False,
) -> TrajectoryData:
    """Trajectories from random initial states, each under its own saturating ramp.

    Input j of trajectory i is u(t) = a + (b - a)(1 - exp(-t / tau)) with a <= b the sorted pair
    of two draws in the input box, uniform (``input_scale="linear"``) or log-uniform (``"log"``,
    for inducer doses spanning decades: low end values become as common as high ones), and tau
    log-uniform in [tau_low, tau_high] (time units): continuous,
    monotonically increasing and inside the box. ``start="low"``: every ramp starts at the
    box's lower bound (inducer added at t = 0) and rises to one such draw, so the end values are
    uniform (or log-uniform) instead of the larger of two draws. ``start="below"``: the end value
    is one draw and the start value is uniform (log-uniform) between the lower bound and it, so
    end values are uniform and starts still vary. The simulation (``system.integrator``,
    `ssprog.simulate.simulate`) evaluates u(t) inside every RK4 stage or solver step; the
    recorded per-step input is its value at the middle of each
    sample interval. ``on_class``: initial states on the conservation class of ``system.x0``
    (`onto_class`), so every trajectory has the totals the program is solved for. A system
    with ``input_scale="log"`` (``system.input_scale``) draws log-uniformly whatever this says.
    """
    _check_counts(n_trajectories, n_steps)
    if not 0 < tau_low <= tau_high:
        raise ValueError(
            f"dataset.tau_low / tau_high: need 0 < tau_low <= tau_high, got {tau_low}, {tau_high}"
        )
    if getattr(system, "input_scale", "linear") == "log":
        input_scale = "log"  # the system's inducers span decades (system.input_scale)
    check_ramp_options(system, input_scale, start)
    rng = np.random.default_rng(seed)
    x0 = _initial_states(system, n_trajectories, x0_low, x0_high, rng, on_class)
    shape = (n_trajectories, system.n_inputs)
    warp, unwarp = (np.log, np.exp) if input_scale == "log" else (np.asarray, np.asarray)
    draws = unwarp(rng.uniform(warp(system.input_low), warp(system.input_high), size=(2, *shape)))
    floor = np.broadcast_to(np.asarray(system.input_low, float), shape)
    if start == "low":
        lo, hi = floor, draws[0]
    elif start == "below":  # the second draw, as a fraction of its range, placed below the end
        hi = draws[0]
        frac = (warp(draws[1]) - warp(floor)) / (warp(system.input_high) - warp(floor))
        lo = unwarp(warp(floor) + frac * (warp(hi) - warp(floor)))
    else:
        lo, hi = np.sort(draws, axis=0)
    rise = hi - lo
    tau = np.exp(rng.uniform(np.log(tau_low), np.log(tau_high), size=shape))

    def u(t: float) -> np.ndarray:
        return lo + rise * -np.expm1(-t / tau)

    X = simulate(system, x0, u, n_steps - 1, substeps=substeps)
    mid = (np.arange(n_steps - 1) + 0.5) * system.dt
    U = np.stack([u(t) for t in mid], axis=1)
    return TrajectoryData(X, U, system.dt, system.state_names, system.input_names)
