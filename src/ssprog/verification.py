"""Verification on the TRUE nonlinear system: steady states under constant inputs (accepted as
stable only where the Jacobian of the true vector field is attracting, on the conservation class
where there is one), the true optimum over the input box (dense grid + local refinement, over
stable steady states only), the regret of a model's u* and a multistability probe (several
initial states at one input)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from scipy.optimize import least_squares, minimize

from ssprog.equilibria import attracting_equilibria, class_basis, max_real_eigenvalues
from ssprog.programming.objectives import Objective
from ssprog.simulate import SteadyStateResult, simulate_to_steady_state
from ssprog.systems.base import System


class NoSteadyState(RuntimeError):
    """The true system did not settle (or left the physical domain) under the input."""


class UnstableSteadyState(NoSteadyState):
    """The simulation stopped at an equilibrium that does not attract (e.g. a saddle reached
    along its stable manifold): ``x`` and the largest real part ``max_real_eig`` there."""

    def __init__(self, message: str, x: np.ndarray, max_real_eig: float) -> None:
        super().__init__(message)
        self.x, self.max_real_eig = x, max_real_eig


@dataclass
class TrueSteadyStates(SteadyStateResult):
    """`SteadyStateResult` with the stability of each settled state: ``max_real_eig`` (B,), the
    largest real part of the Jacobian's spectrum there (on the conservation class), NaN where
    the simulation did not settle."""

    max_real_eig: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def stable(self) -> np.ndarray:
        """Settled, physical and attracting (every eigenvalue with negative real part)."""
        return self.reached & self.physical & (np.nan_to_num(self.max_real_eig, nan=1.0) < 0)

    @property
    def unstable(self) -> np.ndarray:
        """Settled and physical, but not attracting: not a steady state the system keeps."""
        return self.reached & self.physical & ~self.stable


def true_steady_state(
    system: System,
    u: np.ndarray,
    x0: np.ndarray,
    tol: float = 1e-9,
    max_time: float = 1000.0,
    polish: bool = False,
    starts: np.ndarray | None = None,
) -> TrueSteadyStates:
    """Simulate constant inputs ``u`` (B, m) from ``x0`` until steady state.

    For systems with conservation laws, states that have not settled within ``max_time`` (slow
    modes) are finished by `attracting_equilibria` on the class of ``x0``: accepted only where
    the root is attracting on the class and still being approached. With ``polish``, each
    settled state is refined by solving f(x, u) = 0 (on the
    conservation class of ``x0`` when the system has conservation laws) by least squares.
    ``starts`` (B, n): other initial states on the class of ``x0`` (default: ``x0`` for all).
    Every settled state's stability is in ``max_real_eig`` (`TrueSteadyStates.stable`).
    """
    u = np.atleast_2d(np.asarray(u, float))
    begin = x0 if starts is None else np.asarray(starts, float)
    res = simulate_to_steady_state(system, begin, u, tol=tol, max_time=max_time)
    if system.conservation_laws() is not None:  # slow modes: finish by solving on the class
        todo = np.flatnonzero(~res.reached & res.physical)
        if todo.size:
            eq = attracting_equilibria(system, u[todo], x0, res.x[todo], tol)
            res.x[todo[eq.accepted]] = eq.x[eq.accepted]
            res.reached[todo[eq.accepted]] = True
    if polish:
        C = system.conservation_laws()
        totals = None if C is None else C @ np.asarray(x0, float)
        for i in np.flatnonzero(res.reached & res.physical):

            def residual(x, ui=u[i]):
                r = system.rhs(x, ui)
                return r if C is None else np.concatenate([r, C @ x - totals])

            sol = least_squares(residual, res.x[i], xtol=1e-15, ftol=1e-15, gtol=1e-15)
            close = np.max(np.abs(sol.x - res.x[i])) < 1e-4 * (1 + np.abs(res.x[i]).max())
            if sol.success and close:
                res.x[i] = sol.x
    eig = np.full(len(u), np.nan)
    settled = np.flatnonzero(res.reached & res.physical)
    if settled.size:
        eig[settled] = max_real_eigenvalues(system, res.x[settled], u[settled])
    kept = {f.name: getattr(res, f.name) for f in fields(res)}
    return TrueSteadyStates(**kept, max_real_eig=eig)


@dataclass
class TrueOptimum:
    """The best steady-state objective on the true system over the input box."""

    u: np.ndarray
    x: np.ndarray
    value: float
    grid_u: np.ndarray
    grid_x: np.ndarray
    grid_ok: np.ndarray  # settled at a stable steady state (the candidates)
    grid_unstable: np.ndarray | None = None  # settled at an equilibrium that does not attract


def input_grid(bounds, n: int) -> np.ndarray:
    """A regular n^m grid over the box, shape (n^m, m)."""
    axes = [np.linspace(lo, hi, n) for lo, hi in bounds]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(bounds))


def true_optimum(
    system: System,
    objective: Objective,
    x0: np.ndarray,
    n_grid: int = 41,
    n_refine: int = 3,
    tol: float = 1e-9,
    max_time: float = 1000.0,
) -> TrueOptimum:
    """Dense grid of true steady states, then bounded local refinement from the best points;
    only stable steady states are candidates (unstable grid points are in ``grid_unstable``)."""
    bounds = system.input_bounds
    grid = input_grid(bounds, n_grid)
    res = true_steady_state(system, grid, x0, tol=tol, max_time=max_time)
    ok = res.stable
    if not ok.any():
        unstable = int(res.unstable.sum())
        why = f" ({unstable} grid inputs stopped at unstable equilibria)" if unstable else ""
        raise NoSteadyState(f"no stable steady state reached anywhere on the input grid{why}")
    loss = np.where(ok, objective.loss(res.x), np.inf)
    best_u, best_loss = grid[np.argmin(loss)], float(loss.min())

    def f(u: np.ndarray) -> float:
        r = true_steady_state(system, u[None], x0, tol=tol, max_time=max_time, polish=True)
        return float(objective.loss(r.x[0])) if r.stable[0] else 1e300

    for u0 in grid[np.argsort(loss)[:n_refine]]:
        sol = minimize(
            f,
            u0,
            method="L-BFGS-B",
            bounds=bounds,
            options={"eps": 1e-7, "ftol": 1e-14, "gtol": 1e-10, "maxiter": 100},
        )
        if sol.fun < best_loss:
            best_u, best_loss = np.clip(sol.x, *np.array(bounds).T), float(sol.fun)
    final = true_steady_state(system, best_u[None], x0, tol=tol, max_time=max_time, polish=True)
    return TrueOptimum(
        u=best_u,
        x=final.x[0],
        value=float(objective.value(final.x[0])),
        grid_u=grid,
        grid_x=res.x,
        grid_ok=ok,
        grid_unstable=res.unstable,
    )


def steady_state_or_raise(
    system: System, u: np.ndarray, x0: np.ndarray, tol: float = 1e-9, max_time: float = 1000.0
) -> np.ndarray:
    """The true steady state at one input, or `NoSteadyState` saying why there is none
    (`UnstableSteadyState` where the simulation stopped at an equilibrium that does not
    attract)."""
    r = true_steady_state(system, np.atleast_2d(u), x0, tol=tol, max_time=max_time, polish=True)
    if not r.physical[0]:
        raise NoSteadyState(
            f"true system left the physical domain (negative or non-finite state) under u={u}"
        )
    if not r.reached[0]:
        raise NoSteadyState(
            f"no steady state reached under u={np.round(u, 6).tolist()} within "
            f"{max_time:g} time units (tolerance {tol:g})"
        )
    if r.unstable[0]:
        eig = float(r.max_real_eig[0])
        raise UnstableSteadyState(
            f"the true system stopped at an unstable equilibrium "
            f"{np.round(r.x[0], 6).tolist()} under u={np.round(u, 6).tolist()} (largest real "
            f"part of the Jacobian's spectrum {eig:.3g} >= 0: it does not attract)",
            r.x[0],
            eig,
        )
    return r.x[0]


@dataclass
class Multistability:
    """Where initial states drawn around the data settle under one input: the distinct stable
    steady states found (``states`` (k, n)) with how many starts reached each (``counts``),
    and how many starts settled nowhere stable (``unsettled``)."""

    u: np.ndarray
    starts: np.ndarray
    states: np.ndarray
    counts: np.ndarray
    unsettled: int

    @property
    def multistable(self) -> bool:
        """More than one stable steady state under ``u``."""
        return len(self.states) > 1


def probe_starts(
    system: System,
    x0: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    n: int,
    seed: int,
    center: np.ndarray | None = None,
) -> np.ndarray:
    """``n`` initial states (n, n_states) drawn uniformly in the box [low, high] (seeded). With
    conservation laws each is projected onto the class of ``x0`` and, where that leaves the
    non-negative orthant, moved towards ``center`` (a non-negative state on that class;
    default ``x0``) until it is back (the segment stays on the class)."""
    rng = np.random.default_rng(seed)
    x0 = np.asarray(x0, float)
    c = x0 if center is None else np.asarray(center, float)
    pts = rng.uniform(low, high, size=(n, system.n_states))
    C = system.conservation_laws()
    if C is None:
        return pts
    N = class_basis(C, system.n_states)
    pts = x0 + (pts - x0) @ N @ N.T  # orthogonal projection onto {x : C x = C x0}
    if system.nonnegative:
        step = pts - c
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(step < 0, np.maximum(c, 0) / -step, np.inf)  # c + s step >= 0
        pts = c + np.minimum(1.0, room.min(axis=1))[:, None] * step
    return pts


def distinct_states(x: np.ndarray, rtol: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of ``x`` (k, n) up to ``rtol`` (1 + max |x|) in the max norm, in order
    of first appearance, and the index of its distinct row for every row of ``x``."""
    reps: list[np.ndarray] = []
    labels = np.empty(len(x), int)
    for i, xi in enumerate(x):
        for k, r in enumerate(reps):
            if np.max(np.abs(xi - r)) <= rtol * (1 + max(np.abs(xi).max(), np.abs(r).max())):
                labels[i] = k
                break
        else:
            labels[i] = len(reps)
            reps.append(xi)
    return (np.array(reps) if reps else np.empty((0, x.shape[1]))), labels


def multistability(
    system: System,
    u: np.ndarray,
    x0: np.ndarray,
    starts: np.ndarray,
    tol: float = 1e-9,
    max_time: float = 1000.0,
    x_first: np.ndarray | None = None,
) -> Multistability:
    """The stable steady states reached under one input ``u`` (m,) from ``starts`` (k, n) on
    the class of ``x0`` (polished roots); ``x_first``, the steady state from ``x0`` itself,
    comes first when given."""
    u = np.asarray(u, float)
    starts = np.atleast_2d(np.asarray(starts, float))
    r = true_steady_state(
        system,
        np.broadcast_to(u, (len(starts), len(u))),
        x0,
        tol=tol,
        max_time=max_time,
        polish=True,
        starts=starts,
    )
    found = r.x[r.stable]
    if x_first is not None:
        found = np.vstack([np.asarray(x_first, float)[None], found])
    states, labels = distinct_states(found)
    counts = np.bincount(labels[1:] if x_first is not None else labels, minlength=len(states))
    return Multistability(u, starts, states, counts, int((~r.stable).sum()))
