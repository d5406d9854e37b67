"""Integration of a `System`, vectorised over all trajectories at once: fixed-step RK4, and
scipy's adaptive implicit methods on the stacked system for stiff systems (`stiff`)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.sparse import bsr_matrix

from ssprog.systems.base import System

InputSignal = np.ndarray | Callable[[float], np.ndarray]

log = logging.getLogger(__name__)
#: batches of at least this many inputs (grids) report their progress ...
PROGRESS_MIN_INPUTS = 256
#: ... at most this often (seconds of wall time)
PROGRESS_EVERY_S = 5.0


def _input_at(u: InputSignal, k: int, t: float) -> np.ndarray:
    """Input at sample step ``k`` / time ``t``: constant (N, m), per-step (N, T, m), or u(t)."""
    if callable(u):
        return np.asarray(u(t), float)
    return u[:, k] if u.ndim == 3 else u


def _signal(u: InputSignal) -> Callable[[float], np.ndarray]:
    """``u`` as a function of time: a callable as given (float64), a constant array held."""
    if callable(u):
        return lambda t: np.asarray(u(t), float)
    return lambda _t: u


def rk4(
    system: System,
    x0: np.ndarray,
    u: InputSignal,
    n_steps: int,
    dt: float | None = None,
    substeps: int = 1,
) -> np.ndarray:
    """Integrate ``system`` from ``x0`` (N, n) for ``n_steps`` samples of length ``dt``.

    ``u`` is a constant input (N, m) or (m,), a zero-order-hold sequence (N, n_steps, m), or a
    callable ``u(t) -> (N, m)`` evaluated inside each RK4 stage (time-varying inputs). Each
    sample interval is split into ``substeps`` RK4 steps, more where the system sets a
    ``max_step`` (stiff systems). Returns states (N, n_steps + 1, n) in float64.
    """
    dt = system.dt if dt is None else float(dt)
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if getattr(system, "max_step", None):
        substeps = max(substeps, int(np.ceil(dt / system.max_step - 1e-9)))
    if n_steps < 0 or substeps < 1:
        raise ValueError(f"need n_steps >= 0 and substeps >= 1, got {n_steps}, {substeps}")
    x = np.atleast_2d(np.asarray(x0, dtype=np.float64)).copy()
    if not callable(u):
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = np.broadcast_to(u, (x.shape[0], u.shape[0]))
        if u.ndim == 3 and u.shape[1] < n_steps:
            raise ValueError(f"input sequence has {u.shape[1]} steps, need {n_steps}")
    h = dt / substeps
    out = np.empty((x.shape[0], n_steps + 1, x.shape[1]))
    out[:, 0] = x
    f = system.rhs
    for k in range(n_steps):
        for s in range(substeps):
            t = k * dt + s * h
            if callable(u):
                u1, u2, u3 = _input_at(u, k, t), _input_at(u, k, t + h / 2), _input_at(u, k, t + h)
            else:
                u1 = u2 = u3 = _input_at(u, k, t)
            k1 = f(x, u1)
            k2 = f(x + h / 2 * k1, u2)
            k3 = f(x + h / 2 * k2, u2)
            k4 = f(x + h * k3, u3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[:, k + 1] = x
    return out


#: solve_ivp method of each stiff ``system.integrator``
STIFF_METHODS = {"bdf": "BDF", "radau": "Radau"}
#: tolerances of the stiff path: per trajectory within 1e-5 relative of a rtol 1e-10 reference
STIFF_RTOL = 1e-8
STIFF_ATOL = 1e-10


def simulate(
    system: System,
    x0: np.ndarray,
    u: InputSignal,
    n_steps: int,
    dt: float | None = None,
    substeps: int = 1,
) -> np.ndarray:
    """`rk4`, `stiff` or libroadrunner's CVODE (SBML systems: ``simulate_cvode``), as
    ``system.integrator`` says (``substeps``: RK4 only)."""
    if system.integrator == "rk4":
        return rk4(system, x0, u, n_steps, dt=dt, substeps=substeps)
    if system.integrator == "cvode":
        return system.simulate_cvode(x0, u, n_steps, dt=dt)
    return stiff(system, x0, u, n_steps, dt=dt, method=system.integrator)


def stiff(
    system: System,
    x0: np.ndarray,
    u: InputSignal,
    n_steps: int,
    dt: float | None = None,
    method: str = "bdf",
    rtol: float = STIFF_RTOL,
    atol: float = STIFF_ATOL,
) -> np.ndarray:
    """`rk4`'s contract with scipy's implicit ``method`` (``bdf`` / ``radau``) in place of RK4.

    All N trajectories form one stacked ODE of N n states with a block-diagonal sparse Jacobian
    (`System.jacobian`), solved adaptively. A callable ``u(t)`` is evaluated inside the solver;
    a zero-order-hold sequence (N, n_steps, m) restarts the solver wherever the input changes,
    so each sample interval is integrated under its own input. Returns (N, n_steps + 1, n).
    """
    dt = system.dt if dt is None else float(dt)
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if n_steps < 0:
        raise ValueError(f"need n_steps >= 0, got {n_steps}")
    if method not in STIFF_METHODS:
        raise ValueError(f"method must be one of {list(STIFF_METHODS)}, got {method!r}")
    x = np.atleast_2d(np.asarray(x0, dtype=np.float64)).copy()
    N, n = x.shape
    out = np.empty((N, n_steps + 1, n))
    out[:, 0] = x
    if n_steps == 0 or N == 0:  # nothing to solve (solve_ivp cannot take an empty state)
        return out
    if callable(u):
        pieces = [(0, n_steps, u)]
    else:
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = np.broadcast_to(u, (N, u.shape[0]))
        if u.ndim == 2:
            pieces = [(0, n_steps, u)]
        else:
            if u.shape[1] < n_steps:
                raise ValueError(f"input sequence has {u.shape[1]} steps, need {n_steps}")
            change = [0, *(k for k in range(1, n_steps) if np.any(u[:, k] != u[:, k - 1]))]
            ends = [*change[1:], n_steps]
            pieces = [(a, b, u[:, a]) for a, b in zip(change, ends, strict=True)]
    block = (np.arange(N), np.arange(N + 1))
    for start, stop, ui in pieces:
        at = _signal(ui)

        def fun(t: float, y: np.ndarray, at=at) -> np.ndarray:
            return system.rhs(y.reshape(N, n), at(t)).ravel()

        def jac(t: float, y: np.ndarray, at=at) -> bsr_matrix:
            J = system.jacobian(y.reshape(N, n), at(t))
            return bsr_matrix((J, *block), shape=(N * n, N * n))

        t_eval = np.arange(start, stop + 1) * dt
        sol = solve_ivp(
            fun,
            (t_eval[0], t_eval[-1]),
            x.ravel(),
            method=STIFF_METHODS[method],
            t_eval=t_eval,
            rtol=rtol,
            atol=atol,
            jac=jac,
        )
        if not sol.success:
            raise RuntimeError(
                f"system.integrator={method}: {sol.message} (sample steps {start}-{stop})"
            )
        out[:, start + 1 : stop + 1] = sol.y[:, 1:].T.reshape(-1, N, n).transpose(1, 0, 2)
        x = out[:, stop]
    return out


@dataclass
class SteadyStateResult:
    """Outcome of simulating constant inputs until the state stops changing."""

    x: np.ndarray  # final states (N, n)
    reached: np.ndarray  # bool (N,): step-to-step change fell below tolerance
    physical: np.ndarray  # bool (N,): stayed finite and non-negative
    n_steps: int  # sample steps simulated
    trajectory: np.ndarray | None = None  # (N, T + 1, n) when requested


def simulate_to_steady_state(
    system: System,
    x0: np.ndarray,
    u: np.ndarray,
    tol: float = 1e-8,
    max_time: float = 500.0,
    chunk_steps: int = 200,
    substeps: int = 1,
    keep_trajectory: bool = False,
) -> SteadyStateResult:
    """Simulate constant inputs ``u`` (N, m) from ``x0`` (N, n) or (n,) until steady state.

    Steady state is reached when the relative step-to-step change
    ``max|x_{k+1} - x_k| / (1 + max|x_k|)`` divided by dt falls below ``tol``.
    Simulation stops after ``max_time`` time units if it is not reached.
    """
    u = np.atleast_2d(np.asarray(u, float))
    x = np.broadcast_to(np.asarray(x0, float), (u.shape[0], system.n_states)).copy()
    max_steps = int(np.ceil(max_time / system.dt))
    reached = np.zeros(u.shape[0], bool)
    physical = np.ones(u.shape[0], bool)
    pieces = [x[:, None]] if keep_trajectory else []
    done = 0
    report = u.shape[0] >= PROGRESS_MIN_INPUTS
    last_report = time.monotonic()
    with np.errstate(over="ignore", invalid="ignore"):
        while done < max_steps:
            steps = min(chunk_steps, max_steps - done)
            traj = rk4(system, x, u, steps, substeps=substeps)
            done += steps
            physical &= np.all(system.is_physical(traj), axis=1)
            last = np.abs(traj[:, -1] - traj[:, -2]).max(axis=-1)
            scale = 1.0 + np.abs(traj[:, -1]).max(axis=-1)
            reached = np.isfinite(last) & (last / scale / system.dt < tol)
            x = traj[:, -1]
            if keep_trajectory:
                pieces.append(traj[:, 1:])
            if np.all(reached | ~physical):
                break
            if report and time.monotonic() - last_report >= PROGRESS_EVERY_S:
                last_report = time.monotonic()
                log.info(
                    "steady states: %d of %d inputs settled after %g of at most %g time units",
                    int(reached.sum()),
                    len(reached),
                    done * system.dt,
                    max_time,
                )
    trajectory = np.concatenate(pieces, axis=1) if keep_trajectory else None
    return SteadyStateResult(
        x=x, reached=reached, physical=physical, n_steps=done, trajectory=trajectory
    )
