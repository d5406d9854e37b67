"""Verification on the TRUE nonlinear system: steady states under constant inputs, the true
optimum over the input box (dense grid + local refinement) and the regret of a model's u*."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, minimize

from ssprog.equilibria import attracting_equilibria
from ssprog.programming.objectives import Objective
from ssprog.simulate import SteadyStateResult, simulate_to_steady_state
from ssprog.systems.base import System


class NoSteadyState(RuntimeError):
    """The true system did not settle (or left the physical domain) under the input."""


def true_steady_state(
    system: System,
    u: np.ndarray,
    x0: np.ndarray,
    tol: float = 1e-9,
    max_time: float = 1000.0,
    polish: bool = False,
) -> SteadyStateResult:
    """Simulate constant inputs ``u`` (B, m) from ``x0`` until steady state.

    For systems with conservation laws, states that have not settled within ``max_time`` (slow
    modes) are finished by `attracting_equilibria` on the class of ``x0``: accepted only where
    the root is attracting on the class and still being approached. With ``polish``, each
    settled state is refined by solving f(x, u) = 0 (on the
    conservation class of ``x0`` when the system has conservation laws) by least squares.
    """
    u = np.atleast_2d(np.asarray(u, float))
    res = simulate_to_steady_state(system, x0, u, tol=tol, max_time=max_time)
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
    return res


@dataclass
class TrueOptimum:
    """The best steady-state objective on the true system over the input box."""

    u: np.ndarray
    x: np.ndarray
    value: float
    grid_u: np.ndarray
    grid_x: np.ndarray
    grid_ok: np.ndarray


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
    """Dense grid of true steady states, then bounded local refinement from the best points."""
    bounds = system.input_bounds
    grid = input_grid(bounds, n_grid)
    res = true_steady_state(system, grid, x0, tol=tol, max_time=max_time)
    ok = res.reached & res.physical
    if not ok.any():
        raise NoSteadyState("no steady state reached anywhere on the input grid")
    loss = np.where(ok, objective.loss(res.x), np.inf)
    best_u, best_loss = grid[np.argmin(loss)], float(loss.min())

    def f(u: np.ndarray) -> float:
        r = true_steady_state(system, u[None], x0, tol=tol, max_time=max_time, polish=True)
        return float(objective.loss(r.x[0])) if (r.reached & r.physical)[0] else 1e300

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
    )


def steady_state_or_raise(
    system: System, u: np.ndarray, x0: np.ndarray, tol: float = 1e-9, max_time: float = 1000.0
) -> np.ndarray:
    """The true steady state at one input, or `NoSteadyState` saying why there is none."""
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
    return r.x[0]
