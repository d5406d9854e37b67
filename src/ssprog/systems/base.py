"""The `System` base class: a controlled ODE dx/dt = f(x, u) with named states and inputs."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence

import numpy as np

#: ``system.steady_state`` choices: how the verification finds true steady states
STEADY_STATE_METHODS = ("simulate", "root")
#: ``system.integrator`` choices: fixed-step RK4, or scipy's implicit BDF / Radau (stiff systems)
#: (``cvode``: libroadrunner, SBML systems only: `ssprog.systems.sbml.SBMLSystem`)
INTEGRATORS = ("rk4", "bdf", "radau", "cvode")


class System(ABC):
    """A controlled nonlinear ODE with named states, named inputs, parameters and an input box.

    Subclasses set ``state_names``, ``input_names`` and ``default_params`` and implement
    :meth:`rhs`, vectorised over leading batch dimensions. ``state_units`` / ``input_units``
    (one unit for all, or one per state / input), ``time_unit`` and ``state_descriptions``
    (optional long names) only label figures. ``nonnegative``: the states are concentrations
    (a system of signed states sets it False); ``state_bounds``: optional plausible
    [low, high] per state (None on either side: unbounded). ``integrator``: how the data
    generators simulate it, one of `INTEGRATORS` (``rk4``: fixed steps, the default; ``bdf`` /
    ``radau``: scipy's adaptive implicit methods, for stiff systems). ``steady_state``: how the
    verification finds true steady states, one of `STEADY_STATE_METHODS` (``simulate``: RK4
    until the state stops moving; ``root``: ``settle_time`` time units of simulation with the
    integrator, then batched Newton on f(x, u) = 0, accepted where the root attracts and the
    trajectory heads to it, the rest simulated as before).
    """

    name: str = "system"
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    default_params: Mapping[str, float] = {}
    state_units: str | tuple[str, ...] = "a.u."
    input_units: str | tuple[str, ...] = "a.u."
    time_unit: str = "a.u."
    state_descriptions: tuple[str, ...] = ()
    nonnegative: bool = True
    #: how the data generators draw input values in the box: ``linear`` or ``log`` (uniform in
    #: log u, for inducers spanning decades; `ssprog.systems.sbml.SBMLSystem` sets it)
    input_scale: str = "linear"
    #: whether ``integrator="cvode"`` is available (a ``simulate_cvode`` method)
    supports_cvode: bool = False

    def __init__(
        self,
        params: Mapping[str, float] | None = None,
        input_low: Sequence[float] | float = 0.0,
        input_high: Sequence[float] | float = 1.0,
        dt: float = 0.1,
        x0: Sequence[float] | None = None,
        max_step: float | None = None,
        state_bounds: Sequence[Sequence[float | None]] | None = None,
        integrator: str = "rk4",
        steady_state: str = "simulate",
        settle_time: float | None = None,
    ) -> None:
        given = dict(params or {})
        unknown = sorted(set(given) - set(self.default_params))
        if unknown:
            raise ValueError(
                f"system.params.{unknown[0]}: unknown parameter for system '{self.name}' "
                f"(known: {', '.join(self.default_params)})"
            )
        self.params: dict[str, float] = {**self.default_params, **given}
        for key, value in self.params.items():
            if not np.isfinite(float(value)):
                raise ValueError(f"system.params.{key}: must be a finite number, got {value!r}")
            self.params[key] = float(value)
        self.input_low = np.broadcast_to(np.asarray(input_low, float), (self.n_inputs,)).copy()
        self.input_high = np.broadcast_to(np.asarray(input_high, float), (self.n_inputs,)).copy()
        for j in range(self.n_inputs):
            if not self.input_low[j] <= self.input_high[j]:
                raise ValueError(
                    f"system.input_low[{j}]={self.input_low[j]} is above "
                    f"system.input_high[{j}]={self.input_high[j]}"
                )
        if not dt > 0:
            raise ValueError(f"system.dt: must be > 0, got {dt}")
        self.dt = float(dt)
        if max_step is not None and not max_step > 0:
            raise ValueError(f"system.max_step: must be > 0 or null, got {max_step}")
        self.max_step = None if max_step is None else float(max_step)  # RK4 stability limit
        self.x0 = None if x0 is None else np.asarray(x0, float)
        if self.x0 is not None and self.x0.shape != (self.n_states,):
            raise ValueError(
                f"system.x0: expected {self.n_states} values, got shape {self.x0.shape}"
            )
        self.state_bounds = _state_bounds(state_bounds, self.n_states)
        if integrator not in INTEGRATORS:
            raise ValueError(
                f"system.integrator: must be one of {list(INTEGRATORS)}, got {integrator!r}"
            )
        if integrator == "cvode" and not self.supports_cvode:
            raise ValueError(
                "system.integrator: cvode (libroadrunner) needs an SBML system (system=sbml); "
                f"'{self.name}' supports {', '.join(INTEGRATORS[:-1])}"
            )
        self.integrator = integrator
        if steady_state not in STEADY_STATE_METHODS:
            raise ValueError(
                f"system.steady_state: must be one of {list(STEADY_STATE_METHODS)}, "
                f"got {steady_state!r}"
            )
        self.steady_state = steady_state
        if settle_time is not None and not settle_time >= 0:
            raise ValueError(f"system.settle_time: must be >= 0 or null, got {settle_time}")
        self.settle_time = 10 * self.dt if settle_time is None else float(settle_time)

    @property
    def n_states(self) -> int:
        """State dimension n."""
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        """Input dimension m."""
        return len(self.input_names)

    @property
    def input_bounds(self) -> list[tuple[float, float]]:
        """The input box as a list of (low, high) pairs, as scipy.optimize expects."""
        return list(zip(self.input_low.tolist(), self.input_high.tolist(), strict=True))

    @abstractmethod
    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt for states ``x`` (..., n) under inputs ``u`` (..., m)."""

    def jacobian(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """df/dx (..., n, n) at states ``x`` (..., n) and inputs ``u`` (..., m), by central
        differences in one batched `rhs` call (subclasses may give it analytically)."""
        x = np.asarray(x, float)
        u = np.broadcast_to(np.asarray(u, float), (*x.shape[:-1], self.n_inputs))
        return _central_differences(lambda xs, k: self.rhs(xs, np.concatenate([u[None]] * k)), x)

    def input_jacobian(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """df/du (..., n, m) at states ``x`` (..., n) and inputs ``u`` (..., m), by central
        differences in one batched `rhs` call (subclasses may give it analytically)."""
        u = np.asarray(u, float)
        x = np.broadcast_to(np.asarray(x, float), (*u.shape[:-1], self.n_states))
        return _central_differences(lambda us, k: self.rhs(np.concatenate([x[None]] * k), us), u)

    def state_index(self, target: str | int) -> int:
        """Index of a state given by name (``"x3"``) or integer index; errors name the target."""
        if isinstance(target, (int, np.integer)) and not isinstance(target, bool):
            if 0 <= int(target) < self.n_states:
                return int(target)
        elif isinstance(target, str):
            if target in self.state_names:
                return self.state_names.index(target)
            if target.lstrip("-").isdigit():
                return self.state_index(int(target))
        raise ValueError(
            f"unknown target state {target!r} for system '{self.name}' "
            f"(states: {', '.join(self.state_names)})"
        )

    def state_unit(self, i: int) -> str:
        """The unit of state ``i`` (figure labels)."""
        units = self.state_units
        return units if isinstance(units, str) else units[i]

    def input_unit(self, j: int) -> str:
        """The unit of input ``j`` (figure labels)."""
        units = self.input_units
        return units if isinstance(units, str) else units[j]

    def state_label(self, i: int) -> str:
        """An axis label for state ``i``: name, long name if any, unit (``x6 DNA:R (a.u.)``)."""
        desc = self.state_descriptions[i] if i < len(self.state_descriptions) else ""
        return f"{self.state_names[i]}{f' {desc}' if desc else ''} ({self.state_unit(i)})"

    def input_label(self, j: int) -> str:
        """An axis label for input ``j``: name and unit (``u0 (a.u.)``)."""
        return f"{self.input_names[j]} ({self.input_unit(j)})"

    def plausibility(self, x: np.ndarray, tol: float = 1e-9) -> dict[str, list[str]]:
        """The states of one steady state ``x`` (n,) that cannot be: ``negative`` (where the
        system is `nonnegative`, below -``tol``) and ``out_of_bounds`` (``state_bounds``)."""
        x = np.asarray(x, float)
        names = self.state_names
        negative = [names[i] for i in np.flatnonzero(x < -tol)] if self.nonnegative else []
        out: list[str] = []
        if self.state_bounds is not None:
            lo, hi = self.state_bounds.T
            out = [names[i] for i in np.flatnonzero((x < lo - tol) | (x > hi + tol))]
        return {"negative": negative, "out_of_bounds": out}

    def conservation_laws(self) -> np.ndarray | None:
        """Rows c with c @ f(x, u) == 0 for all x, u (conserved totals), or None."""
        return None

    def is_physical(self, x: np.ndarray) -> np.ndarray:
        """Whether states are finite and non-negative (concentrations), per batch element."""
        x = np.asarray(x)
        return np.all(np.isfinite(x), axis=-1) & np.all(x >= -1e-9, axis=-1)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={self.n_states}, m={self.n_inputs}, dt={self.dt})"


def _central_differences(f, z: np.ndarray) -> np.ndarray:
    """d f / d z (..., n_out, k) of ``f(zs, 2k)`` (f at the 2k stacked points ``zs`` (2k, ..., k):
    z plus, then minus, a step along each coordinate), with steps cbrt(eps) max(1, |z|)."""
    k = z.shape[-1]
    h = np.cbrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(z))  # (..., k)
    step = h[None] * np.eye(k).reshape(k, *([1] * (z.ndim - 1)), k)  # (k, ..., k)
    f_at = f(np.concatenate([z + step, z - step]), 2 * k)
    d = (f_at[:k] - f_at[k:]) / (2 * np.moveaxis(h, -1, 0)[..., None])  # (k: column j, ..., i)
    return np.moveaxis(d, 0, -1)


def _state_bounds(bounds: Sequence[Sequence[float | None]] | None, n: int) -> np.ndarray | None:
    """``system.state_bounds`` as an (n, 2) array (None: -inf / inf), checked."""
    if bounds is None:
        return None
    expected = f"system.state_bounds: expected {n} pairs [low, high] (numbers or null) or null"
    try:
        rows = [list(b) for b in bounds]
        if len(rows) != n or any(len(r) != 2 for r in rows):
            raise ValueError(expected)
        out = np.array(
            [[-np.inf if lo is None else lo, np.inf if hi is None else hi] for lo, hi in rows],
            float,
        )
    except (TypeError, ValueError):
        raise ValueError(f"{expected}, got {bounds!r}") from None
    for i, (lo, hi) in enumerate(out):
        if np.isnan(lo) or np.isnan(hi) or not lo <= hi:
            raise ValueError(f"system.state_bounds[{i}]: low {lo} must not exceed high {hi}")
    return out
