"""Verification on the TRUE nonlinear system: steady states under constant inputs (accepted as
stable only where the Jacobian of the true vector field is attracting, on the conservation class
where there is one), the true optimum over the input box (dense grid + local refinement, over
stable steady states only), the regret of a model's u* and a multistability probe (several
initial states at one input)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import torch
from scipy.optimize import least_squares, minimize

from ssprog.equilibria import (
    attracting_equilibria,
    class_basis,
    max_real_eigenvalues,
    newton_roots,
    solve_on_class,
    steady_state_sensitivity,
)
from ssprog.programming.objectives import Objective
from ssprog.programming.sampling import grid_points, resolve_design, sobol_points
from ssprog.programming.spec import ProgramSpec
from ssprog.simulate import SteadyStateResult, simulate, simulate_to_steady_state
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
    if system.steady_state == "root":
        res = _settle_by_roots(system, u, begin, x0, tol, max_time)
    else:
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


def _settle_by_roots(
    system: System, u: np.ndarray, begin: np.ndarray, x0: np.ndarray, tol: float, max_time: float
) -> SteadyStateResult:
    """``system.steady_state=root``: simulate ``settle_time`` (the system's integrator), then
    batched Newton on f(x, u) = 0 on the class of ``x0``; a root is taken where it is physical,
    attracting on the class and the vector field at the simulated state points towards it (the
    trajectory is heading there). The other inputs are simulated on for the rest of
    ``max_time`` as ``steady_state=simulate`` does."""
    x = np.broadcast_to(np.asarray(begin, float), (len(u), system.n_states)).copy()
    settle = min(system.settle_time, max_time)
    steps = int(np.ceil(settle / system.dt)) if settle > 0 else 0
    physical = system.is_physical(x)
    if steps:
        with np.errstate(over="ignore", invalid="ignore"):
            traj = simulate(system, x, u, steps, dt=settle / steps)
        physical = np.all(system.is_physical(traj), axis=1)
        x = traj[:, -1]
    C = system.conservation_laws()
    totals = None if C is None else C @ np.asarray(x0, float)
    roots = newton_roots(system, u, x, totals, tol=tol)
    for i in np.flatnonzero(~roots.converged & physical):  # Levenberg-Marquardt where stuck
        with np.errstate(over="ignore", invalid="ignore"):
            xi = solve_on_class(system, u[i], x[i], totals)
            rate = np.abs(system.rhs(xi, u[i])).max() / (1 + np.abs(xi).max())
        if rate < tol:
            roots.x[i], roots.converged[i] = xi, True
    with np.errstate(over="ignore", invalid="ignore"):
        f = system.rhs(x, u)
        heading = np.einsum("bi,bi->b", f, roots.x - x) > 0
        at_rest = np.abs(f).max(axis=1) / (1 + np.abs(x).max(axis=1)) < tol  # settled already
    ok = roots.converged & physical & system.is_physical(roots.x) & (heading | at_rest)
    ok[ok] = max_real_eigenvalues(system, roots.x[ok], u[ok]) < 0
    out = SteadyStateResult(x=roots.x, reached=ok, physical=physical.copy(), n_steps=steps)
    rest = np.flatnonzero(~ok & physical)
    if rest.size:
        left = max_time - settle
        more = simulate_to_steady_state(system, x[rest], u[rest], tol=tol, max_time=left)
        out.x[rest], out.reached[rest], out.physical[rest] = more.x, more.reached, more.physical
        out.n_steps = steps + more.n_steps
    out.x[~ok & ~physical] = x[~ok & ~physical]
    return out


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
    design: str = "grid"  # grid_u: the n^m grid or a Sobol design (`true_optimum`'s design)


def input_grid(bounds, n: int) -> np.ndarray:
    """A regular n^m grid over the box, shape (n^m, m)."""
    return grid_points(bounds, n)


def true_optimum(
    system: System,
    objective: Objective,
    x0: np.ndarray,
    n_grid: int = 41,
    n_refine: int = 3,
    tol: float = 1e-9,
    max_time: float = 1000.0,
    spec: ProgramSpec | None = None,
    design: str = "grid",
    n_sobol: int = 2048,
    seed: int = 0,
) -> TrueOptimum:
    """Dense grid of true steady states, then bounded local refinement from the best points;
    only stable steady states are candidates (unstable grid points are in ``grid_unstable``).
    ``design`` (`ssprog.programming.sampling.DESIGNS`): ``grid`` (the ``n_grid``^m grid,
    refined by L-BFGS-B on finite differences) or ``sobol`` (``n_sobol`` scrambled Sobol
    points drawn with ``seed``, refined by SLSQP with exact gradients,
    `refine_with_gradients`); ``auto``: grid for m <= 2, sobol above.
    ``spec`` (`ssprog.programming.spec.ProgramSpec`): its fixed inputs are held, its input
    cost is in the loss and only steady states within its state bounds are candidates
    (`refine_spec`); ``value`` stays J, without the cost."""
    bounds = system.input_bounds if spec is None else spec.box(system.input_bounds)
    sobol = resolve_design(design, system.n_inputs) == "sobol"
    grid = sobol_points(bounds, n_sobol, seed) if sobol else input_grid(bounds, n_grid)
    if spec is not None:  # a held input's collapsed axis repeats every point
        grid = np.unique(grid, axis=0)
    res = true_steady_state(system, grid, x0, tol=tol, max_time=max_time)
    ok = res.stable
    if not ok.any():
        unstable = int(res.unstable.sum())
        why = f" ({unstable} grid inputs stopped at unstable equilibria)" if unstable else ""
        raise NoSteadyState(f"no stable steady state reached anywhere on the input grid{why}")
    loss = np.where(ok, objective.loss(res.x), np.inf)
    if spec is not None:
        loss = spec_loss(objective, spec, res.x, grid, ok)
    best_u, best_loss = grid[np.argmin(loss)], float(loss.min())

    def f(u: np.ndarray) -> float:
        r = true_steady_state(system, u[None], x0, tol=tol, max_time=max_time, polish=True)
        return float(objective.loss(r.x[0])) if r.stable[0] else 1e300

    refine_from = grid[np.argsort(loss)[:n_refine]]
    if spec is not None:  # the net loss, under the state bounds
        best_u, best_loss = refine_spec(
            system, objective, spec, x0, refine_from, (best_u, best_loss), tol, max_time
        )
        refine_from = refine_from[:0]
    elif sobol:  # SLSQP on the implicit-function gradient of the true steady state
        near = res.x[np.argsort(loss)[:n_refine]]  # their simulated states: warm starts
        best_u, best_loss = refine_with_gradients(
            system, objective, x0, refine_from, (best_u, best_loss), tol, max_time, near=near
        )
        refine_from = refine_from[:0]
    for u0 in refine_from:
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
        design="sobol" if sobol else "grid",
    )


class _Unsettled(RuntimeError):
    """No stable true steady state at a point SLSQP asked for (that start is dropped)."""


def refine_with_gradients(
    system: System,
    objective: Objective,
    x0: np.ndarray,
    starts: np.ndarray,
    best: tuple[np.ndarray, float],
    tol: float = 1e-9,
    max_time: float = 1000.0,
    maxiter: int = 100,
    near: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Bounded SLSQP from each of ``starts`` (B, m) with exact gradients of the true steady
    state: x(u) is continued from the previous point's root (`solve_on_class` on the class of
    ``x0``, from ``near`` (B, n), the starts' simulated states, at first; simulated from
    ``x0`` where that root is not an attracting one), dx/du by the implicit-function theorem
    (`steady_state_sensitivity`), dJ/dx by autograd. The end points are simulated again from
    ``x0`` (one batch) and count only where that steady state is stable; returns the best
    (u, loss), ``best`` if none beats it."""
    C = system.conservation_laws()
    totals = None if C is None else C @ np.asarray(x0, float)
    lo, hi = np.array(system.input_bounds, float).T

    def simulated(u: np.ndarray) -> np.ndarray | None:
        r = true_steady_state(system, u[None], x0, tol=tol, max_time=max_time, polish=True)
        return r.x[0] if r.stable[0] else None

    def root(u: np.ndarray, x_near: np.ndarray) -> np.ndarray:
        x = solve_on_class(system, u, x_near, totals)
        rate = np.abs(system.rhs(x, u)).max() / (1 + np.abs(x).max())
        if rate < tol and system.is_physical(x) and max_real_eigenvalues(system, x, u)[0] < 0:
            return x
        x = simulated(u)
        if x is None:
            raise _Unsettled(f"no stable true steady state at u={u.tolist()}")
        return x

    starts = np.atleast_2d(np.asarray(starts, float))
    if near is None:
        near = true_steady_state(system, starts, x0, tol=tol, max_time=max_time).x
    ends = []
    for u0, x_start in zip(starts, near, strict=True):
        last = {"x": x_start}

        def value_and_grad(u: np.ndarray, last=last) -> tuple[float, np.ndarray]:
            u = np.clip(u, lo, hi)
            last["x"] = x = root(u, last["x"])
            xt = torch.tensor(x, requires_grad=True)
            loss = objective.loss(xt)
            (dldx,) = torch.autograd.grad(loss, xt)
            return float(loss.detach()), dldx.numpy() @ steady_state_sensitivity(system, x, u)

        try:
            sol = minimize(
                value_and_grad,
                u0,
                jac=True,
                method="SLSQP",
                bounds=list(zip(lo, hi, strict=True)),
                options={"maxiter": maxiter, "ftol": 1e-13},
            )
        except (_Unsettled, np.linalg.LinAlgError, ValueError):
            continue
        ends.append(np.clip(sol.x, lo, hi))
    best_u, best_loss = best
    if not ends:
        return best_u, best_loss
    ends = np.array(ends)
    r = true_steady_state(system, ends, x0, tol=tol, max_time=max_time, polish=True)
    loss = np.where(r.stable, objective.loss(r.x), np.inf)
    if loss.min() < best_loss:
        best_u, best_loss = ends[np.argmin(loss)], float(loss.min())
    return best_u, best_loss


class Infeasible(NoSteadyState):
    """No true steady state on the input grid satisfies the program's state bounds."""


def spec_loss(
    objective: Objective, spec: ProgramSpec, x: np.ndarray, u: np.ndarray, ok: np.ndarray
) -> np.ndarray:
    """The net loss (loss + input cost) at true steady states x (B, n) under u (B, m); inf
    where not ``ok`` or outside the spec's state bounds (`Infeasible` where that is all)."""
    feasible = ok & spec.feasible(x)
    if ok.any() and not feasible.any():
        raise Infeasible(
            "no stable true steady state on the input grid satisfies program.constraints "
            f"({', '.join(b.describe() for b in spec.bounds)})"
        )
    return np.where(feasible, objective.loss(x) + spec.cost(u), np.inf)


def refine_spec(
    system: System,
    objective: Objective,
    spec: ProgramSpec,
    x0: np.ndarray,
    starts: np.ndarray,
    best: tuple[np.ndarray, float],
    tol: float = 1e-9,
    max_time: float = 1000.0,
) -> tuple[np.ndarray, float]:
    """Local refinement of the net loss over the free inputs from each of ``starts`` (B, m):
    L-BFGS-B, or SLSQP with the state bounds as constraints on the true (polished) steady
    state, finite differences throughout; returns the best (u, loss), ``best`` if none beats
    it. A point counts only where its steady state is stable and within the bounds (1e-9)."""
    free = spec.free
    if not free:
        return best
    box = [system.input_bounds[j] for j in free]
    cache: dict[tuple, tuple[np.ndarray, bool]] = {}

    def at(v: np.ndarray) -> tuple[np.ndarray, bool]:
        u = spec.full(np.clip(v, *np.array(box).T))
        key = tuple(np.round(u, 15))
        if key not in cache:
            r = true_steady_state(system, u[None], x0, tol=tol, max_time=max_time, polish=True)
            cache[key] = (r.x[0], bool(r.stable[0]))
        return cache[key]

    def f(v: np.ndarray) -> float:
        x, stable = at(v)
        return float(objective.loss(x) + spec.cost(spec.full(v))) if stable else 1e300

    def g(v: np.ndarray) -> np.ndarray:
        x, stable = at(v)
        return spec.slacks(x) if stable else -np.ones(len(spec.bounds))

    best_u, best_loss = best
    for u0 in starts:
        v0 = np.asarray(u0, float)[free]
        if spec.bounds:
            sol = minimize(
                f,
                v0,
                method="SLSQP",
                bounds=box,
                constraints=[{"type": "ineq", "fun": g}],
                options={"eps": 1e-7, "ftol": 1e-14, "maxiter": 100},
            )
        else:
            sol = minimize(
                f,
                v0,
                method="L-BFGS-B",
                bounds=box,
                options={"eps": 1e-7, "ftol": 1e-14, "gtol": 1e-10, "maxiter": 100},
            )
        v = np.clip(sol.x, *np.array(box).T)
        ok = not spec.bounds or bool(np.all(g(v) >= -1e-9))
        if ok and f(v) < best_loss:
            best_u, best_loss = spec.full(v), f(v)
    return best_u, best_loss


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
