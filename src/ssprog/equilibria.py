"""Equilibria of a `System` on a conservation class {x : C x = C x0}.

Along conserved directions the Jacobian of f has zero eigenvalues, so an equilibrium is at best
hyperbolic *on its class*. `solve_on_class` finds a root of f(., u) with the totals of x0 held
fixed (least squares on [f(x, u); C x - C x0]) and `class_spectrum` gives the
eigenvalues of the Jacobian restricted to the class (N^T J N, N an orthonormal basis of ker C).
`attracting_equilibria` accepts a root as the steady state reached from x0 only when it is
physical, solves f = 0 to tolerance, is attracting on the class (all restricted eigenvalues with
negative real part) and the simulated trajectory keeps approaching it. `max_real_eigenvalues`
gives the same test for a batch of states (every steady state the verification accepts; without
conservation laws the class is the whole state space).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import null_space
from scipy.optimize import least_squares

from ssprog.simulate import simulate
from ssprog.systems.base import System


def class_basis(C: np.ndarray | None, n: int) -> np.ndarray:
    """Orthonormal basis (n, n - r) of the directions that keep every total C x fixed."""
    return np.eye(n) if C is None else null_space(np.atleast_2d(C))


def jacobian(system: System, x: np.ndarray, u: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Jacobian df/dx at one state x (n,) under input u (m,): the system's own
    `System.jacobian` where it overrides it, else central differences of step h max(1, |x|)."""
    if type(system).jacobian is not System.jacobian:
        return np.asarray(system.jacobian(np.asarray(x, float), np.asarray(u, float)))
    n = len(x)
    step = h * np.maximum(1.0, np.abs(x))
    pts = np.concatenate([x + np.diag(step), x - np.diag(step)])
    f = system.rhs(pts, np.broadcast_to(u, (2 * n, len(u))))
    return ((f[:n] - f[n:]) / (2 * step[:, None])).T


def class_spectrum(system: System, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Eigenvalues of the Jacobian restricted to the conservation class through x."""
    N = class_basis(system.conservation_laws(), system.n_states)
    return np.linalg.eigvals(N.T @ jacobian(system, x, u) @ N)


def max_real_eigenvalues(system: System, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Largest real part of the class-restricted spectrum at each state ``x`` (B, n) under
    ``u`` (B, m), from one batched `System.jacobian` call; NaN where x is not finite."""
    x = np.atleast_2d(np.asarray(x, float))
    u = np.broadcast_to(np.asarray(u, float), (len(x), system.n_inputs))
    out = np.full(len(x), np.nan)
    finite = np.all(np.isfinite(x), axis=1)
    if finite.any():
        N = class_basis(system.conservation_laws(), system.n_states)
        with np.errstate(over="ignore", invalid="ignore"):
            J = np.asarray(system.jacobian(x[finite], u[finite]))
        ok = np.all(np.isfinite(J), axis=(1, 2))
        eig = np.full(len(J), np.nan)
        if ok.any():
            eig[ok] = np.linalg.eigvals(N.T @ J[ok] @ N).real.max(axis=1)
        out[finite] = eig
    return out


def solve_on_class(
    system: System, u: np.ndarray, x_start: np.ndarray, totals: np.ndarray | None
) -> np.ndarray:
    """A root of f(., u) near ``x_start`` with C x = ``totals`` (Levenberg-Marquardt on
    [f(x, u); C x - totals], central-difference Jacobian); the caller checks it is physical."""
    C = system.conservation_laws()

    def residual(x: np.ndarray) -> np.ndarray:
        r = system.rhs(x, u)
        return r if C is None else np.concatenate([r, C @ x - totals])

    def jac(x: np.ndarray) -> np.ndarray:
        J = jacobian(system, x, u)
        return J if C is None else np.vstack([J, C])

    sol = least_squares(
        residual,
        np.asarray(x_start, float),
        jac=jac,
        method="lm",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=100 * system.n_states,
    )
    return sol.x


@dataclass
class ClassEquilibria:
    """Roots found for a batch of inputs and why each was accepted or not."""

    x: np.ndarray  # (B, n) roots (NaN where the solve failed)
    accepted: np.ndarray  # bool (B,)
    max_real_eig: np.ndarray  # (B,) largest real part of the class-restricted spectrum
    residual: np.ndarray  # (B,) max |f(x, u)| / (1 + max |x_end|)


def attracting_equilibria(
    system: System,
    u: np.ndarray,
    x0: np.ndarray,
    x_end: np.ndarray,
    tol: float,
    check_steps: int = 20,
) -> ClassEquilibria:
    """Solve on the class of ``x0`` from the simulated states ``x_end`` (B, n) for inputs
    ``u`` (B, m) and accept the roots that are attracting and being approached.

    ``tol`` bounds the rate max |f| / (1 + max |x_end|) at the root, as for a settled
    simulation, on the scale of the simulated state: a near-root far out (where every rate is
    small but not zero, e.g. a repressor that keeps growing) does not pass.
    """
    C = system.conservation_laws()
    totals = None if C is None else C @ np.asarray(x0, float)
    B = len(u)
    xs = np.full((B, system.n_states), np.nan)
    eig = np.full(B, np.nan)
    res = np.full(B, np.inf)
    for i in range(B):
        if not np.all(np.isfinite(x_end[i])):
            continue
        try:
            xs[i] = solve_on_class(system, u[i], x_end[i], totals)
        except (ValueError, FloatingPointError):
            continue
        res[i] = np.abs(system.rhs(xs[i], u[i])).max() / (1 + np.abs(x_end[i]).max())
        eig[i] = class_spectrum(system, xs[i], u[i]).real.max()
    good = np.isfinite(res) & (res < tol) & (eig < 0) & system.is_physical(np.nan_to_num(xs))
    if C is not None:
        good &= np.all(np.abs(xs @ C.T - totals) < 1e-8 * (1 + np.abs(totals)), axis=1)
    if good.any():  # the trajectory must keep approaching the root it is credited with
        idx = np.flatnonzero(good)
        later = simulate(system, x_end[idx], u[idx], check_steps)[:, -1]  # system.integrator
        before = np.linalg.norm(x_end[idx] - xs[idx], axis=1)
        after = np.linalg.norm(later - xs[idx], axis=1)
        good[idx] = after <= before + 1e-12 * (1 + np.abs(xs[idx]).max(axis=1))
    return ClassEquilibria(x=xs, accepted=good, max_real_eig=eig, residual=res)


@dataclass
class Roots:
    """Batched Newton roots of f(., u) on a conservation class."""

    x: np.ndarray  # (B, n) last iterates
    converged: np.ndarray  # bool (B,): max |f| / (1 + max |x|) below tol
    residual: np.ndarray  # (B,) that scaled rate at the last iterate


def newton_roots(
    system: System,
    u: np.ndarray,
    x_start: np.ndarray,
    totals: np.ndarray | None = None,
    tol: float = 1e-9,
    max_iter: int = 50,
) -> Roots:
    """Roots of f(x, u) = 0 for a batch of inputs ``u`` (B, m) from ``x_start`` (B, n), by
    damped Newton steps in the coordinates of the conservation class (x = x_c + N y, with
    C x = ``totals``; the class Jacobian N^T J N is square there), all inputs at once.

    Steps are halved until |f|_2 falls, and kept inside the non-negative orthant for
    `System.nonnegative` systems (fraction to the boundary); the caller checks the roots are
    physical, attracting and approached (`attracting_equilibria` does that for one at a time).
    """
    u = np.atleast_2d(np.asarray(u, float))
    x = np.array(x_start, float, copy=True)
    C = system.conservation_laws()
    N = class_basis(C, system.n_states)
    if C is not None and totals is not None:  # start exactly on the class
        x = x + (np.asarray(totals, float) - x @ C.T) @ np.linalg.pinv(C).T

    def rates(x: np.ndarray, uu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The scaled max rate (the convergence test) and |f|_2 (the merit Newton lowers)."""
        with np.errstate(over="ignore", invalid="ignore"):
            f = system.rhs(x, uu)
            r = np.abs(f).max(axis=-1) / (1 + np.abs(x).max(axis=-1))
            m = np.linalg.norm(f, axis=-1)
        bad = ~(np.isfinite(r) & np.isfinite(m))
        return np.where(bad, np.inf, r), np.where(bad, np.inf, m)

    rate, merit = rates(x, u)
    active = np.isfinite(rate) & (rate >= tol)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        xa, ua = x[idx], u[idx]
        with np.errstate(over="ignore", invalid="ignore"):
            f = system.rhs(xa, ua) @ N  # (b, k)
            A = N.T @ np.asarray(system.jacobian(xa, ua)) @ N  # (b, k, k)
        ok = np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(f), axis=1)
        step = np.zeros_like(xa)
        if ok.any():
            dy = -np.einsum("bij,bj->bi", np.linalg.pinv(A[ok]), f[ok])
            step[ok] = dy @ N.T
        alpha = np.ones(len(idx))
        if system.nonnegative:  # fraction to the boundary: positive states stay positive
            floor = 1e-12 * (1 + np.abs(xa).max(axis=1, keepdims=True))
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where((step < 0) & (xa > floor), 0.995 * xa / -step, np.inf)
            alpha = np.minimum(1.0, room.min(axis=1))
        new_rate, new_merit = np.full(len(idx), np.inf), np.full(len(idx), np.inf)
        trial = xa.copy()
        pending = ok.copy()
        for _halving in range(30):
            if not pending.any():
                break
            p = np.flatnonzero(pending)
            trial[p] = xa[p] + alpha[p, None] * step[p]
            new_rate[p], new_merit[p] = rates(trial[p], ua[p])
            better = new_merit[p] < merit[idx[p]]
            pending[p[better]] = False
            alpha[p[~better]] /= 2
        moved = ok & ~pending
        x[idx[moved]] = trial[moved]
        rate[idx[moved]], merit[idx[moved]] = new_rate[moved], new_merit[moved]
        active[idx[~moved]] = False  # no step lowers the rate: stop there
        active &= rate >= tol
    return Roots(x=x, converged=rate < tol, residual=rate)


def steady_state_sensitivity(system: System, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """dx/du (n, m) of the steady state x (n,) of f(x, u) = 0 under u (m,), by the implicit-
    function theorem on the conservation class: dx/du = -N (N^T J_x N)^-1 N^T J_u (J_x from
    `System.jacobian`, J_u from `System.input_jacobian`; the totals C x are fixed by x0, and
    C J_x = C J_u = 0, so nothing is lost by the projection)."""
    x, u = np.asarray(x, float), np.asarray(u, float)
    N = class_basis(system.conservation_laws(), system.n_states)
    Jx = np.asarray(system.jacobian(x, u))
    Ju = np.asarray(system.input_jacobian(x, u))
    return -N @ np.linalg.solve(N.T @ Jx @ N, N.T @ Ju)
