"""What a steady-state program must respect besides the input box (`ProgramSpec`): bounds on
the states at steady state (``x4 <= 2``), a linear input cost, and inputs held at fixed values.

* A `StateBound` is an inequality on one state of the steady state: ``slack(x) >= 0`` where it
  holds (``value - x_i`` for ``<=``, ``x_i - value`` for ``>=``). In the program it is an SLSQP
  inequality constraint on the model's predicted steady state, with its exact torch gradient;
  for an ensemble every member's predicted steady state must satisfy it (the safe choice: the
  robust u* is feasible for each member, not only on average).
* The input cost w (one weight per input) turns the objective J into the net objective
  J(u) - w.u for maximisation and J(u) + w.u for minimisation: the cost always adds to the loss.
* Fixed inputs are held (their bounds collapse); the program runs over the other inputs only.

`solve_spec` and `solve_robust_spec` run `solve_program` / `solve_robust_program` over the free
inputs with the cost and the bounds, through an adapter map u_free -> (x_e(u), u) and an
adapter objective on it, and return their results in the whole input space.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from ssprog.programming.objectives import Array, Objective
from ssprog.programming.robust import (
    EnsembleSteadyStateMap,
    MemberMap,
    RobustResult,
    solve_robust_program,
)
from ssprog.programming.sampling import Sampling
from ssprog.programming.solve import (
    Constraint,
    ProgramResult,
    SteadyState,
    _active_bounds,
    solve_program,
)
from ssprog.programming.steady_state import AssumptionViolation

OPERATORS = ("<=", ">=")
_FORM = re.compile(r"^\s*(?P<state>[^<>=!\s]+)\s*(?P<op>[<>=!]+)\s*(?P<value>\S+)\s*$")


@dataclass(frozen=True)
class StateBound:
    """x_e[index] <= value (``op="<="``) or x_e[index] >= value (``op=">="``)."""

    index: int
    op: str
    value: float
    name: str

    def slack(self, x: Array) -> Array:
        """How far the steady states x (..., n) are inside the bound (>= 0: satisfied)."""
        xi = x[..., self.index]
        return self.value - xi if self.op == "<=" else xi - self.value

    def describe(self) -> str:
        """The bound as written: ``x4 <= 2``."""
        return f"{self.name} {self.op} {self.value:g}"


def parse_bound(text: str, state_names: Sequence[str]) -> StateBound:
    """``"x4 <= 2"`` / ``"x1>=0.5"`` / ``"3 <= 2"`` (a state by name or index) as a
    `StateBound`; raises `ValueError` saying what is wrong."""
    m = _FORM.match(str(text))
    if m is None:
        raise ValueError(f"{text!r} is not of the form '<state> <= <number>' or '>= <number>'")
    state, op, raw = m.group("state"), m.group("op"), m.group("value")
    if op not in OPERATORS:
        raise ValueError(f"{text!r}: operator {op!r} is not one of {' or '.join(OPERATORS)}")
    names = list(state_names)
    if state in names:
        index = names.index(state)
    elif state.isdigit() and int(state) < len(names):
        index = int(state)
    else:
        raise ValueError(f"{text!r}: unknown state {state!r} (states: {', '.join(names)})")
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{text!r}: bound {raw!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{text!r}: bound {raw!r} is not a finite number")
    return StateBound(index, op, value, names[index])


@dataclass(frozen=True)
class ProgramSpec:
    """What a program must respect besides the input box (see the module doc): state bounds,
    the input cost w (m,) (None: none) and the fixed inputs (input index -> value)."""

    n_inputs: int
    bounds: tuple[StateBound, ...] = ()
    input_cost: np.ndarray | None = None
    fixed: Mapping[int, float] = field(default_factory=dict)

    @property
    def free(self) -> list[int]:
        """Indices of the inputs the program chooses."""
        return [j for j in range(self.n_inputs) if j not in self.fixed]

    def with_fixed(self, index: int, value: float) -> ProgramSpec:
        """The same spec with input ``index`` held at ``value`` too."""
        return replace(self, fixed={**self.fixed, index: float(value)})

    def box(self, bounds: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
        """The input box with the fixed inputs' bounds collapsed to their values."""
        return [(self.fixed[j],) * 2 if j in self.fixed else tuple(b) for j, b in enumerate(bounds)]

    def full(self, v: Array) -> Array:
        """Free inputs v (..., len(free)) as whole inputs u (..., m), fixed ones filled in."""
        if isinstance(v, torch.Tensor):
            u = v.new_zeros((*v.shape[:-1], self.n_inputs))
        else:
            v = np.asarray(v, float)
            u = np.zeros((*v.shape[:-1], self.n_inputs))
        for k, j in enumerate(self.free):
            u[..., j] = v[..., k]
        for j, value in self.fixed.items():
            u[..., j] = value
        return u

    def cost(self, u: Array) -> Array:
        """w.u for inputs u (..., m) (0 without a cost)."""
        if self.input_cost is None:
            return u[..., 0] * 0
        if isinstance(u, torch.Tensor):
            return u @ torch.as_tensor(self.input_cost, dtype=u.dtype)
        return np.asarray(u, float) @ self.input_cost

    def net_value(self, objective: Objective, x: Array, u: Array) -> Array:
        """The net objective: J(x) - w.u (maximisation) or J(x) + w.u (minimisation)."""
        j, c = objective.value(x), self.cost(u)
        return j - c if objective.sense == "max" else j + c

    def slacks(self, x: np.ndarray) -> np.ndarray:
        """Every bound's slack at the steady states x (..., n): (..., number of bounds)."""
        x = np.asarray(x, float)
        return np.stack([b.slack(x) for b in self.bounds], -1) if self.bounds else x[..., :0]

    def feasible(self, x: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Whether the steady states x (..., n) satisfy every bound (slack >= -tol)."""
        return np.all(self.slacks(x) >= -tol, axis=-1)

    def state_constraints(self, steady_state: SteadyState) -> list[Constraint]:
        """The bounds as g(u) >= 0 on ``steady_state(u)``, one per bound."""
        return [lambda u, b=b: b.slack(steady_state(u)) for b in self.bounds]

    def describe(self, input_names: Sequence[str]) -> dict:
        """The spec in plain JSON form."""
        return {
            "constraints": [b.describe() for b in self.bounds],
            "input_cost": None if self.input_cost is None else self.input_cost.tolist(),
            "fixed_inputs": {input_names[j]: v for j, v in sorted(self.fixed.items())},
        }


def build_spec(
    state_names: Sequence[str],
    input_names: Sequence[str],
    input_bounds: Sequence[tuple[float, float]],
    constraints: Sequence[str] = (),
    input_cost: Sequence[float] | Mapping[str, float] | None = None,
    fixed_inputs: Mapping[str, float] | None = None,
) -> ProgramSpec:
    """A `ProgramSpec` from the ``program`` keys; raises `ValueError` starting with the bad
    key."""
    bounds = []
    for i, text in enumerate(constraints):
        try:
            bounds.append(parse_bound(text, state_names))
        except ValueError as err:
            raise ValueError(f"program.constraints[{i}]: {err}") from None
    names, m = list(input_names), len(input_names)
    weights = None
    if isinstance(input_cost, Mapping):
        unknown = sorted(set(input_cost) - set(names))
        if unknown:
            raise ValueError(
                f"program.input_cost.{unknown[0]}: unknown input (inputs: {', '.join(names)})"
            )
        weights = np.array([float(input_cost.get(n, 0.0)) for n in names])
    elif input_cost is not None:
        weights = np.asarray([float(w) for w in input_cost])
        if len(weights) != m:
            raise ValueError(
                f"program.input_cost: needs one weight per input ({m}: {', '.join(names)}), "
                f"got {len(weights)}"
            )
    fixed = {}
    for name, value in (fixed_inputs or {}).items():
        if name not in names:
            raise ValueError(
                f"program.fixed_inputs.{name}: unknown input (inputs: {', '.join(names)})"
            )
        j = names.index(name)
        lo, hi = input_bounds[j]
        if not lo <= float(value) <= hi:
            raise ValueError(
                f"program.fixed_inputs.{name}: {float(value):g} is outside the input box "
                f"[{lo:g}, {hi:g}]"
            )
        fixed[j] = float(value)
    return ProgramSpec(m, tuple(bounds), weights, fixed)


class _NetObjective(Objective):
    """``base``'s net objective on z = (x, u) (..., n + m), as `ProgramSpec.net_value`."""

    def __init__(self, base: Objective, spec: ProgramSpec, n_states: int) -> None:
        self.base, self.spec, self.n, self.sense = base, spec, n_states, base.sense

    def value(self, z: Array) -> Array:
        return self.spec.net_value(self.base, z[..., : self.n], z[..., self.n :])


@dataclass
class _SpecMap:
    """Free inputs v -> z = (x_e(u), u) with u = ``spec.full(v)``; a member map's constraints
    and checks carried over to v, with the spec's state bounds added."""

    base: MemberMap | SteadyState
    spec: ProgramSpec

    @property
    def model(self):
        """The member's model (an ensemble checks the members' sizes on it)."""
        return self.base.model

    def __call__(self, v: torch.Tensor) -> torch.Tensor:
        u = self.spec.full(torch.as_tensor(v, dtype=torch.float64))
        return torch.cat([self.base(u), u], -1)

    def check_assumptions(self, max_spectral_radius: float = 1.0) -> dict[str, float]:
        """The member's own checks."""
        return self.base.check_assumptions(max_spectral_radius)

    def constraints(self, margin: float | None) -> list[Constraint]:
        """The member's own constraints and the spec's state bounds, on v."""
        own = list(self.base.constraints(margin)) if hasattr(self.base, "constraints") else []
        return [self.on_free(c) for c in own + self.spec.state_constraints(self.base)]

    def on_free(self, c: Constraint) -> Constraint:
        """A constraint on whole u as one on the free inputs v."""
        return lambda v: c(self.spec.full(torch.as_tensor(v, dtype=torch.float64)))


def _full_result(
    raw: ProgramResult,
    spec: ProgramSpec,
    n_states: int,
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
) -> ProgramResult:
    """A result over the free inputs (z = (x, u) predictions) in the whole input space: u*,
    the predicted steady state, its objective J (not net of the cost), starts as whole u;
    held inputs are not named among the active bounds."""
    lo, hi = np.array(bounds, float).T
    u_star = np.asarray(spec.full(raw.u_star), float)
    x_pred = np.asarray(raw.x_pred)[..., :n_states]
    starts = []
    for r in raw.starts:
        s = dict(r, u0=np.asarray(spec.full(np.asarray(r["u0"], float))).tolist())
        if r["u"] is not None:
            s["u"] = np.asarray(spec.full(np.asarray(r["u"], float))).tolist()
        starts.append(s)
    held = {f"u{j}" for j in spec.fixed}
    active = [a for a in _active_bounds(u_star, lo, hi) if a.split("=")[0] not in held]
    j_pred = np.asarray(objective.value(x_pred), float)
    return ProgramResult(u_star, x_pred, float(j_pred.mean()), active, starts)


def _n_states(steady_state: SteadyState, bounds: Sequence[tuple[float, float]]) -> int:
    """The state dimension of a map (from its model, else from one evaluation)."""
    model = getattr(steady_state, "model", None)
    if model is not None:
        return int(model.n_states)
    mid = torch.as_tensor(np.mean(np.array(bounds, float), axis=1))
    with torch.no_grad():
        return int(steady_state(mid).shape[-1])


def _evaluate_only(sm: _SpecMap, net: Objective, cons: Sequence[Constraint]) -> ProgramResult:
    """The 'program' with no free input: its prediction and feasibility at the fixed u."""
    v = torch.zeros(0, dtype=torch.float64)
    with torch.no_grad():
        z = sm(v).numpy()
        g = [float(torch.as_tensor(c(v)).min()) for c in cons]
    if g and min(g) < -1e-8:
        raise AssumptionViolation(
            "no feasible input: every input is fixed and the constraints fail there"
        )
    rec = {
        "u0": [],
        "u": [],
        "loss": float(net.loss(z)),
        "success": True,
        "feasible": True,
        "message": "every input fixed",
        "nit": 0,
    }
    return ProgramResult(np.zeros(0), z, float(net.value(z)), [], [rec])


def solve_spec(
    steady_state: SteadyState,
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    spec: ProgramSpec,
    constraints: Sequence[Constraint] = (),
    n_grid: int = 11,
    n_best: int = 3,
    sampling: Sampling | None = None,
) -> ProgramResult:
    """`solve_program` over the free inputs of ``spec``, maximising (minimising) the net
    objective under the spec's state bounds and ``constraints`` (g(u) >= 0 on whole u), its
    starts from ``sampling`` over the free inputs; the result in whole inputs, ``j_pred`` the
    predicted J without the cost."""
    sm = _SpecMap(steady_state, spec)
    cons = [sm.on_free(c) for c in [*constraints, *spec.state_constraints(steady_state)]]
    n = _n_states(steady_state, bounds)
    free_bounds = [tuple(bounds[j]) for j in spec.free]
    net = _NetObjective(objective, spec, n)
    with _naming_bounds(spec):
        if not free_bounds:  # every input held: nothing to choose
            raw = _evaluate_only(sm, net, cons)
        else:
            raw = solve_program(
                sm, net, free_bounds, cons, n_grid=n_grid, n_best=n_best, sampling=sampling
            )
    return _full_result(raw, spec, n, objective, bounds)


@contextmanager
def _naming_bounds(spec: ProgramSpec) -> Iterator[None]:
    """An infeasible program re-raised naming the spec's state bounds (not only stability)."""
    try:
        yield
    except AssumptionViolation as err:
        if not spec.bounds or "no feasible input" not in str(err):
            raise
        who = str(err).split("no feasible input")[0]  # "ensemble member k: " for a member
        raise AssumptionViolation(
            f"{who}no feasible input: the model's predicted steady state violates "
            f"program.constraints ({', '.join(b.describe() for b in spec.bounds)}) or its own "
            "stability constraints at every start and every point SLSQP reached; no u* is "
            "reported"
        ) from err


def solve_robust_spec(
    member_maps: Sequence[MemberMap],
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    rule: str = "mean",
    kappa: float = 1.0,
    margin: float | None = None,
    n_grid: int = 11,
    n_best: int = 3,
    max_spectral_radius: float = 1.0,
    sampling: Sampling | None = None,
    *,
    spec: ProgramSpec,
) -> RobustResult:
    """`solve_robust_program` over the free inputs, the members' net objectives aggregated by
    ``rule``, every member's predicted steady state within the spec's state bounds; the result
    in whole inputs, the members' J (``member_j``, ``member_j_star``) without the cost, the
    robust value net of it."""
    n = int(member_maps[0].model.n_states)
    ens = EnsembleSteadyStateMap([_SpecMap(mm, spec) for mm in member_maps])
    net = _NetObjective(objective, spec, n)
    free_bounds = [tuple(bounds[j]) for j in spec.free]
    if not free_bounds:
        raise ValueError("program.fixed_inputs: an ensemble program needs at least one free input")
    with _naming_bounds(spec):
        raw = solve_robust_program(
            ens,
            net,
            free_bounds,
            rule,
            kappa,
            margin,
            n_grid,
            n_best,
            max_spectral_radius,
            sampling=sampling,
        )
    program = replace(
        _full_result(raw.program, spec, n, objective, bounds), j_pred=raw.program.j_pred
    )
    own = [_full_result(p, spec, n, objective, bounds) for p in raw.member_programs]
    return replace(
        raw,
        u_star=program.u_star,
        member_x=program.x_pred,
        member_j=np.asarray(objective.value(program.x_pred), float),
        member_u_star=np.array([p.u_star for p in own]),
        member_j_star=np.array([p.j_pred for p in own]),
        program=program,
        member_programs=own,
    )
