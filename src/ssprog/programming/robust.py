"""Robust steady-state programs over an ensemble of Koopman models ("trust in u*").

K member maps (each a `SteadyStateMap` or `ClassSteadyStateMap`) predict K steady states
x_e^k(u) and objective values J_k(u). The robust program optimises one aggregate of them, in
the units of J and with J's sense:

* ``mean``: mean_k J_k (maximised or minimised);
* ``lcb``: maximisation: mean - kappa * std (a lower confidence bound); minimisation: the
  mirror image, mean + kappa * std, minimised;
* ``worst``: maximisation: min_k J_k; minimisation: max_k J_k.

The std is over members with ddof = 0 (the population std, sqrt(mean_k (J_k - mean)^2)):
defined for every K, 0 for K = 1, so a single-member ensemble reduces to the plain program
for every rule. It is not smooth where all members agree (a cone, like |.|); SLSQP still ends
at such a kink within its tolerance.

``worst`` is solved in epigraph form, which is smooth: over (u, s), minimise the level s subject
to s >= loss_k(u) for every member (loss = -J for maximisation, J for minimisation), so the
crossing of two members, where min_k J_k has a kink, is found exactly. Every member's own
constraints (stability of the mixed forms, `map.constraints(margin)`) are imposed together.
All of it reuses `solve_program` (multistart SLSQP, exact autograd gradients) through an
adapter map and objective.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from ssprog.programming.conservation import ClassSteadyStateMap
from ssprog.programming.objectives import Array, Objective
from ssprog.programming.sampling import Sampling, resolve_design
from ssprog.programming.solve import Constraint, ProgramResult, solve_program
from ssprog.programming.steady_state import AssumptionViolation, SteadyStateMap

ROBUST_RULES = ("mean", "lcb", "worst")
MemberMap = SteadyStateMap | ClassSteadyStateMap


def check_rule(rule: str, kappa: float) -> None:
    """Raise `ValueError` (naming the config key) for an unknown rule or a bad kappa."""
    if rule not in ROBUST_RULES:
        raise ValueError(f"program.robust: must be one of {ROBUST_RULES}, got {rule!r}")
    if not (np.isfinite(kappa) and kappa >= 0):
        raise ValueError(f"program.kappa: must be finite and >= 0, got {kappa}")


def member_std(J: torch.Tensor) -> torch.Tensor:
    """Std over the member axis 0 (ddof = 0), with a zero (not NaN) gradient where all
    members agree; NaN stays NaN."""
    var = (J - J.mean(0, keepdim=True)).pow(2).mean(0)
    return torch.where(var > 0, var.clamp_min(1e-300).sqrt(), var * 0)


def aggregate(J: torch.Tensor, rule: str, kappa: float, sense: str) -> torch.Tensor:
    """The robust value of member objectives J (K, ...), in J's units (see the module doc)."""
    if rule == "mean":
        return J.mean(0)
    if rule == "lcb":
        sign = 1.0 if sense == "max" else -1.0
        return J.mean(0) - sign * kappa * member_std(J)
    if rule == "worst":
        return J.amin(0) if sense == "max" else J.amax(0)
    raise ValueError(f"program.robust: must be one of {ROBUST_RULES}, got {rule!r}")


class RobustObjective(Objective):
    """``base``'s robust aggregate over stacked member steady states x (K, ..., n); same sense
    as ``base``, so its inherited ``loss`` is what to minimise."""

    def __init__(self, base: Objective, rule: str = "mean", kappa: float = 1.0) -> None:
        check_rule(rule, kappa)
        self.base, self.rule, self.kappa, self.sense = base, rule, float(kappa), base.sense

    def member_values(self, x: Array) -> Array:
        """J_k for stacked steady states x (K, ..., n): (K, ...)."""
        return self.base.value(x)

    def value(self, x: Array) -> Array:
        if isinstance(x, torch.Tensor):
            return aggregate(self.base.value(x), self.rule, self.kappa, self.sense)
        J = torch.as_tensor(np.asarray(self.base.value(np.asarray(x, float)), float))
        return aggregate(J, self.rule, self.kappa, self.sense).numpy()

    def describe(self) -> str:
        rule = f"lcb (kappa={self.kappa:g})" if self.rule == "lcb" else self.rule
        return f"{rule} over members of {self.base.describe()}"


@dataclass
class EnsembleSteadyStateMap:
    """u (physical, (..., m)) -> the members' predicted steady states stacked (K, ..., n),
    differentiable in float64 (torch autograd)."""

    members: Sequence[MemberMap]

    def __post_init__(self) -> None:
        self.members = list(self.members)
        if not self.members:
            raise ValueError("an ensemble needs at least one member map")
        shape = (self.members[0].model.n_states, self.members[0].model.n_inputs)
        for k, mm in enumerate(self.members):
            got = (mm.model.n_states, mm.model.n_inputs)
            if got != shape:
                raise ValueError(
                    f"ensemble member {k}: (n_states, n_inputs) = {got}, member 0 has {shape}"
                )

    def __len__(self) -> int:
        return len(self.members)

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return self.members[0].model.n_inputs

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """Stacked predicted steady states (K, ..., n), physical units."""
        u = torch.as_tensor(u, dtype=torch.float64)
        return torch.stack([mm(u) for mm in self.members])

    def numpy(self, u: np.ndarray) -> np.ndarray:
        """Stacked predicted steady states for a batch of inputs, as numpy."""
        with torch.no_grad():
            return self(torch.as_tensor(np.asarray(u, float))).numpy()

    def check_assumptions(self, max_spectral_radius: float = 1.0) -> list[dict[str, float]]:
        """Every member's `check_assumptions`; raise `AssumptionViolation` naming every
        refusing member's index (0-based) and its reason."""
        facts, refused = [], []
        for k, mm in enumerate(self.members):
            try:
                facts.append(mm.check_assumptions(max_spectral_radius))
            except AssumptionViolation as err:
                refused.append(f"member {k}: {err}")
        if refused:
            raise AssumptionViolation(
                f"ensemble of {len(self)}: {len(refused)} member(s) refused; " + "; ".join(refused)
            )
        return facts

    def refusals(self, max_spectral_radius: float = 1.0) -> dict[int, str]:
        """The index (0-based) of every member whose `check_assumptions` refuses, with its
        reason; empty when every member passes."""
        out = {}
        for k, mm in enumerate(self.members):
            try:
                mm.check_assumptions(max_spectral_radius)
            except AssumptionViolation as err:
                out[k] = str(err)
        return out

    def constraints(self, margin: float | None) -> list[Constraint]:
        """Every member's program constraints g(u) >= 0, all together."""
        return [c for mm in self.members for c in mm.constraints(margin)]


def as_ensemble(
    member_maps: EnsembleSteadyStateMap | Sequence[MemberMap],
) -> EnsembleSteadyStateMap:
    """``member_maps`` as an `EnsembleSteadyStateMap`."""
    if isinstance(member_maps, EnsembleSteadyStateMap):
        return member_maps
    return EnsembleSteadyStateMap(member_maps)


@dataclass
class RobustResult:
    """The robust u*, the members' predictions there, and every member's own u*.

    ``program``: the robust solve (``u_star``, ``x_pred`` = the members' steady states at u*
    (K, n), ``j_pred`` = the robust value, every start; for ``worst`` each start also carries
    its epigraph level ``level0`` / ``level``). ``member_programs``: each member's own
    `solve_program`. ``members``: the indices of the programmed members among those given to
    the job (None: all of them); ``refused``: the members left out, with the reason.
    """

    rule: str
    kappa: float
    u_star: np.ndarray
    robust_value: float
    member_x: np.ndarray
    member_j: np.ndarray
    member_u_star: np.ndarray
    member_j_star: np.ndarray
    sense: str
    program: ProgramResult
    member_programs: list[ProgramResult] = field(default_factory=list)
    assumption_facts: list[dict] = field(default_factory=list)
    members: list[int] | None = None
    refused: dict[int, str] = field(default_factory=dict)

    @property
    def j_mean(self) -> float:
        """Mean of the members' predicted J at u*."""
        return float(np.mean(self.member_j))

    @property
    def j_std(self) -> float:
        """Std (ddof = 0) of the members' predicted J at u*."""
        return float(np.std(self.member_j))

    @property
    def interval(self) -> tuple[float, float]:
        """[min_k, max_k] of the members' predicted J at u*."""
        return float(np.min(self.member_j)), float(np.max(self.member_j))

    @property
    def member_gap(self) -> np.ndarray:
        """Each member's predicted loss of taking the robust u* instead of its own (>= 0 when
        every member's own solve found its optimum)."""
        gap = self.member_j_star - self.member_j
        return gap if self.sense == "max" else -gap

    def to_dict(self) -> dict:
        """Plain lists and floats, for JSON."""
        lo, hi = self.interval
        return {
            "rule": self.rule,
            "kappa": self.kappa,
            "u_star": self.u_star.tolist(),
            "robust_value": self.robust_value,
            "member_j": self.member_j.tolist(),
            "j_mean": self.j_mean,
            "j_std": self.j_std,
            "j_min": lo,
            "j_max": hi,
            "member_x": self.member_x.tolist(),
            "member_u_star": self.member_u_star.tolist(),
            "member_j_star": self.member_j_star.tolist(),
            "member_gap": self.member_gap.tolist(),
            "active_bounds": self.program.active_bounds,
            **({"members": self.members, "refused": self.refused} if self.refused else {}),
        }


class _Level(Objective):
    """The epigraph level s (the adapter map's only output), minimised."""

    sense = "min"

    def value(self, x: Array) -> Array:
        return x[..., 0]


@dataclass
class _LevelMap:
    """Adapter for `solve_program` over w = (u, s): returns s (..., 1)."""

    n_inputs: int

    def __call__(self, w: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(w, dtype=torch.float64)[..., self.n_inputs :]


def _on_inputs(c: Constraint, m: int) -> Constraint:
    """A constraint on u as one on w = (u, s)."""
    return lambda w: c(torch.as_tensor(w, dtype=torch.float64)[..., :m])


def _level_constraint(member: MemberMap, objective: Objective, m: int) -> Constraint:
    """g(w) = s - loss_k(u) >= 0: the level bounds member k's loss."""

    def g(w: torch.Tensor) -> torch.Tensor:
        w = torch.as_tensor(w, dtype=torch.float64)
        return w[..., m] - objective.loss(member(w[..., :m]))

    return g


def _level_bounds(
    ens: EnsembleSteadyStateMap,
    objective: Objective,
    bounds: Sequence,
    n_grid: int,
    sampling: Sampling | None = None,
) -> tuple[float, float]:
    """A box for the level s: the members' losses over a grid (or ``sampling``'s Sobol
    design), padded by their span."""
    pts = (sampling or Sampling()).points(bounds, max(n_grid, 2))
    with torch.no_grad():
        L = np.asarray(objective.loss(ens(torch.as_tensor(pts))))
    L = L[np.isfinite(L)]
    if not L.size:
        raise RuntimeError(
            "worst-case program: no member has a finite steady state anywhere on the grid"
        )
    lo, hi = float(L.min()), float(L.max())
    pad = max(hi - lo, 1e-6 * max(1.0, abs(lo), abs(hi)))
    return lo - pad, hi + pad


def _split_level(record: dict, m: int) -> dict:
    """A start record over w = (u, s) as one over u, with the levels kept apart."""
    out = dict(record)
    out["u0"], out["level0"] = record["u0"][:m], record["u0"][m]
    if record["u"] is not None:
        out["u"], out["level"] = record["u"][:m], record["u"][m]
    return out


def _solve_worst(
    ens: EnsembleSteadyStateMap,
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    margin: float | None,
    n_grid: int,
    n_best: int,
    sampling: Sampling | None = None,
) -> tuple[np.ndarray, list[str], list[dict]]:
    """The epigraph program; returns u*, its active input bounds and the starts."""
    m = len(bounds)
    s_lo, s_hi = _level_bounds(ens, objective, bounds, n_grid, sampling)
    cons = [_level_constraint(mm, objective, m) for mm in ens.members]
    cons += [_on_inputs(c, m) for c in ens.constraints(margin)]
    raw = solve_program(
        _LevelMap(m),
        _Level(),
        [*bounds, (s_lo, s_hi)],
        cons,
        n_grid=n_grid,
        n_best=n_best,
        sampling=sampling,
    )
    if raw.u_star[m] - s_lo < 1e-6 * (s_hi - s_lo):
        raise RuntimeError(
            "worst-case program: the epigraph level sits on its lower bound "
            f"{s_lo:.6g}; the members' losses fall below their grid range (n_grid={n_grid})"
        )
    active = [a for a in raw.active_bounds if a.split("=")[0] != f"u{m}"]
    return raw.u_star[:m], active, [_split_level(r, m) for r in raw.starts]


def _solve_member(
    k: int,
    mm: MemberMap,
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    margin: float | None,
    n_grid: int,
    n_best: int,
    sampling: Sampling | None = None,
) -> ProgramResult:
    """Member k's own `solve_program`; a failure is re-raised naming the member."""
    try:
        return solve_program(
            mm,
            objective,
            bounds,
            mm.constraints(margin),
            n_grid=n_grid,
            n_best=n_best,
            sampling=sampling,
        )
    except RuntimeError as err:  # AssumptionViolation, NotConverged are RuntimeErrors
        raise type(err)(f"ensemble member {k}: {err}") from err


def solve_robust_program(
    member_maps: EnsembleSteadyStateMap | Sequence[MemberMap],
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    rule: str = "mean",
    kappa: float = 1.0,
    margin: float | None = None,
    n_grid: int = 11,
    n_best: int = 3,
    max_spectral_radius: float = 1.0,
    sampling: Sampling | None = None,
) -> RobustResult:
    """The robust u* of ``objective`` over the members (``rule``: mean | lcb | worst, see the
    module doc) under every member's constraints, and each member's own u*.

    Every member's `check_assumptions` runs first: a refusing member raises
    `AssumptionViolation` naming its index. ``sampling``: the starts' design
    (`ssprog.programming.sampling.Sampling`, resolved at m inputs; default the grid).
    """
    if sampling is not None:  # the epigraph program's extra level must not change the design
        sampling = replace(sampling, design=resolve_design(sampling.design, len(bounds)))
    check_rule(rule, kappa)
    ens = as_ensemble(member_maps)
    facts = ens.check_assumptions(max_spectral_radius)
    robust = RobustObjective(objective, rule, kappa)
    if rule == "worst":
        u_star, active, starts = _solve_worst(
            ens, objective, bounds, margin, n_grid, n_best, sampling
        )
    else:
        raw = solve_program(
            ens,
            robust,
            bounds,
            ens.constraints(margin),
            n_grid=n_grid,
            n_best=n_best,
            sampling=sampling,
        )
        u_star, active, starts = raw.u_star, raw.active_bounds, raw.starts
    member_x = ens.numpy(u_star)
    value = float(robust.value(member_x))
    program = ProgramResult(u_star, member_x, value, active, starts)
    own = [
        _solve_member(k, mm, objective, bounds, margin, n_grid, n_best, sampling)
        for k, mm in enumerate(ens.members)
    ]
    return RobustResult(
        rule=rule,
        kappa=float(kappa),
        u_star=u_star,
        robust_value=value,
        member_x=member_x,
        member_j=np.asarray(objective.value(member_x), float),
        member_u_star=np.array([p.u_star for p in own]),
        member_j_star=np.array([p.j_pred for p in own]),
        sense=objective.sense,
        program=program,
        member_programs=own,
        assumption_facts=facts,
    )


def predicted_intervals(
    member_maps: EnsembleSteadyStateMap | Sequence[MemberMap],
    objective: Objective,
    U: np.ndarray,
) -> np.ndarray:
    """[min_k J_k(u), max_k J_k(u)] for inputs U (N, m): (N, 2) (NaN where a member has no
    steady state)."""
    J = np.asarray(objective.value(as_ensemble(member_maps).numpy(np.atleast_2d(U))), float)
    return np.stack([J.min(0), J.max(0)], -1)


def interval_coverage(intervals: np.ndarray, truth: np.ndarray, atol: float = 0.0) -> float:
    """Calibration: the fraction of inputs whose true objective lies in its predicted interval
    ([lo - atol, hi + atol]). ``intervals`` (N, 2), ``truth`` (N,); rows with a non-finite
    bound or truth (no steady state) are left out; NaN if none is left."""
    iv, t = np.asarray(intervals, float).reshape(-1, 2), np.asarray(truth, float).reshape(-1)
    if len(iv) != len(t):
        raise ValueError(f"{len(iv)} intervals but {len(t)} true values")
    if np.any(iv[:, 0] > iv[:, 1]):
        raise ValueError("an interval has its lower bound above its upper bound")
    ok = np.isfinite(iv).all(1) & np.isfinite(t)
    if not ok.any():
        return float("nan")
    inside = (iv[ok, 0] - atol <= t[ok]) & (t[ok] <= iv[ok, 1] + atol)
    return float(inside.mean())
