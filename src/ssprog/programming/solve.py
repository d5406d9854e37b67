"""Multistart SLSQP over a box of inputs, with exact float64 gradients from torch autograd."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.optimize import minimize

from ssprog.programming.objectives import Objective
from ssprog.programming.sampling import Sampling, grid_points, resolve_design
from ssprog.programming.steady_state import AssumptionViolation

SteadyState = Callable[[torch.Tensor], torch.Tensor]
Constraint = Callable[[torch.Tensor], torch.Tensor]  # g(u) >= 0


@dataclass
class ProgramResult:
    """The best solution over all starts, and every start's outcome."""

    u_star: np.ndarray
    x_pred: np.ndarray
    j_pred: float
    active_bounds: list[str]
    starts: list[dict] = field(default_factory=list)

    @property
    def at_vertex(self) -> bool:
        """Whether every input sits on a bound (u* is a corner of the box)."""
        return len(self.active_bounds) == len(self.u_star)


def _value_and_grad(fn: Callable[[torch.Tensor], torch.Tensor], u: np.ndarray):
    ut = torch.tensor(u, dtype=torch.float64, requires_grad=True)
    out = fn(ut)
    if out.ndim == 0:
        (g,) = torch.autograd.grad(out, ut)
        return float(out.detach()), g.numpy()
    jac = torch.stack([torch.autograd.grad(o, ut, retain_graph=True)[0] for o in out])
    return out.detach().numpy(), jac.numpy()


def start_points(
    bounds: Sequence[tuple[float, float]],
    loss_of_batch: Callable[[np.ndarray], np.ndarray],
    n_grid: int = 11,
    n_best: int = 3,
    corners: bool = True,
    centre: bool = True,
    sampling: Sampling | None = None,
) -> np.ndarray:
    """Box corners, the centre and the ``n_best`` best points of an ``n_grid``^m grid (or of
    the Sobol design of ``sampling``, `ssprog.programming.sampling.Sampling`)."""
    lo, hi = np.array(bounds, float).T
    pts = []
    if corners and len(lo) <= 10:
        pts += list(grid_points(list(zip(lo, hi, strict=True)), 2))
    if centre:
        pts.append((lo + hi) / 2)
    sobol = sampling is not None and resolve_design(sampling.design, len(lo)) == "sobol"
    if (n_grid > 1 or sobol) and n_best > 0:
        grid = (sampling or Sampling()).points(bounds, n_grid)
        losses = np.nan_to_num(loss_of_batch(grid), nan=np.inf)
        pts += list(grid[np.argsort(losses)[:n_best]])
    return np.unique(np.round(np.array(pts), 12), axis=0)


def solve_program(
    steady_state: SteadyState,
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    constraints: Sequence[Constraint] = (),
    n_grid: int = 11,
    n_best: int = 3,
    corners: bool = True,
    centre: bool = True,
    maxiter: int = 200,
    ftol: float = 1e-12,
    sampling: Sampling | None = None,
) -> ProgramResult:
    """Minimise ``objective.loss(steady_state(u))`` over the box with SLSQP from several starts.

    ``constraints`` are g(u) >= 0 functions (torch, float64), passed to SLSQP with exact
    Jacobians. The starts are the box's corners, its centre and the ``n_best`` best points of
    the ``n_grid``^m grid or, with ``sampling`` (`ssprog.programming.sampling.Sampling`), of
    its Sobol design where it resolves to one (`start_points`).
    """
    lo, hi = np.array(bounds, float).T

    def loss(u: torch.Tensor) -> torch.Tensor:
        return objective.loss(steady_state(u))

    def batch_loss(U: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            vals = loss(torch.as_tensor(U, dtype=torch.float64)).numpy()
            if constraints:
                g = torch.stack([c(torch.as_tensor(U)) for c in constraints], -1).numpy()
                vals = np.where(np.all(g.reshape(len(U), -1) >= 0, axis=1), vals, np.inf)
        return vals

    cons = _constraint_dicts(constraints)
    starts = start_points(bounds, batch_loss, n_grid, n_best, corners, centre, sampling)
    records = [_solve_from(u0, loss, lo, hi, constraints, cons, maxiter, ftol) for u0 in starts]
    best = _best_start(records, constraints)
    u_star = np.array(best["u"])
    with torch.no_grad():
        x_pred = steady_state(torch.as_tensor(u_star)).numpy()
    active = _active_bounds(u_star, lo, hi)
    return ProgramResult(
        u_star=u_star,
        x_pred=x_pred,
        j_pred=float(objective.value(x_pred)),
        active_bounds=active,
        starts=records,
    )


def _constraint_dicts(constraints: Sequence[Constraint]) -> list[dict]:
    """SLSQP's inequality constraints, with exact Jacobians, for the g(u) >= 0 functions."""
    return [
        {
            "type": "ineq",
            "fun": (lambda u, c=c: np.atleast_1d(_value_and_grad(c, u)[0])),
            "jac": (lambda u, c=c: np.atleast_2d(_value_and_grad(c, u)[1])),
        }
        for c in constraints
    ]


def _solve_from(
    u0: np.ndarray,
    loss: Callable[[torch.Tensor], torch.Tensor],
    lo: np.ndarray,
    hi: np.ndarray,
    constraints: Sequence[Constraint],
    cons: list[dict],
    maxiter: int,
    ftol: float,
) -> dict:
    """One SLSQP run from ``u0``: its record (``u`` None where the run raised)."""
    try:
        res = minimize(
            lambda u: _value_and_grad(loss, u),
            u0,
            jac=True,
            method="SLSQP",
            bounds=list(zip(lo, hi, strict=True)),
            constraints=cons,
            options={"maxiter": maxiter, "ftol": ftol},
        )
        u = np.clip(res.x, lo, hi)
        feasible = all(
            np.all(np.atleast_1d(_value_and_grad(c, u)[0]) >= -1e-8) for c in constraints
        )
        return {
            "u0": u0.tolist(),
            "u": u.tolist(),
            "loss": float(res.fun),
            "success": bool(res.success),
            "feasible": feasible,
            "message": str(res.message),
            "nit": int(res.nit),
        }
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as err:
        return {
            "u0": u0.tolist(),
            "u": None,
            "loss": float("inf"),
            "success": False,
            "feasible": False,
            "message": str(err),
            "nit": 0,
        }


def _best_start(records: list[dict], constraints: Sequence[Constraint]) -> dict:
    """The feasible finite record of least loss; raises where no start gave one."""
    ok = [r for r in records if r["u"] is not None and r["feasible"] and np.isfinite(r["loss"])]
    if not ok and constraints and not any(r["feasible"] for r in records):
        raise AssumptionViolation(
            f"no feasible input: the program's constraints (the model's stability, "
            f"rho(A(u)) <= 1 - margin) fail at every one of {len(records)} starts and at every "
            "point SLSQP reached; the model is unstable everywhere tried in the box, no u* "
            "is reported"
        )
    if not ok:
        raise RuntimeError(
            "steady-state program failed from every start: "
            + "; ".join(sorted({r["message"] for r in records}))
        )
    return min(ok, key=lambda r: r["loss"])


def _active_bounds(u_star: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    """``u{j}=low`` / ``u{j}=high`` for each input within 1e-6 of the box's span of a bound."""
    span = np.maximum(hi - lo, 1e-12)
    return [
        f"u{j}={'low' if u_star[j] - lo[j] < 1e-6 * span[j] else 'high'}"
        for j in range(len(u_star))
        if min(u_star[j] - lo[j], hi[j] - u_star[j]) < 1e-6 * span[j]
    ]
