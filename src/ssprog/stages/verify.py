"""Stage 5: u* applied to the TRUE nonlinear system, against the true optimum and against the
model's predictions at random inputs; the state reached at u* must attract (else ``unstable``),
and initial states drawn around the verification's states probe u* for other stable steady
states (``multistable``)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ssprog.equilibria import max_real_eigenvalues
from ssprog.programming.objectives import Objective
from ssprog.programming.sampling import resolve_design
from ssprog.programming.spec import ProgramSpec
from ssprog.simulate import SteadyStateResult
from ssprog.stages.program import Programmed
from ssprog.systems.base import System
from ssprog.verification import (
    Multistability,
    TrueOptimum,
    UnstableSteadyState,
    multistability,
    probe_starts,
    steady_state_or_raise,
    true_steady_state,
)

#: the true optimum of the job and whether it came from a cache
OptimumSource = Callable[[], tuple[TrueOptimum, bool]]
log = logging.getLogger(__name__)
#: `Verified.status`: u* settles at the one stable steady state found; the state reached from
#: x0 at u* does not attract (no regret); several stable steady states at u* (the regret is the
#: one from x0)
OK, UNSTABLE, MULTISTABLE = "ok", "unstable", "multistable"


@dataclass(frozen=True)
class VerifySettings:
    """The ``program.verify`` group (no defaults here: the config schema holds them)."""

    tol: float
    max_time: float
    true_grid: int
    n_refine: int
    n_random: int
    n_initial_states: int
    # the true optimum's search design (`ssprog.verification.true_optimum`); the defaults are
    # the grid of old, the config's default is auto
    design: str = "grid"
    n_sobol: int = 2048
    seed: int = 0

    @classmethod
    def from_mapping(cls, verify: Mapping[str, Any]) -> VerifySettings:
        """The settings among the keys of a ``program.verify`` mapping."""
        return cls(**{k: verify[k] for k in cls.__dataclass_fields__ if k in verify})

    def search(self) -> dict[str, Any]:
        """The keyword arguments of `ssprog.verification.true_optimum` that shape its search."""
        return {
            "n_grid": self.true_grid,
            "n_refine": self.n_refine,
            "tol": self.tol,
            "max_time": self.max_time,
            "design": self.design,
            "n_sobol": self.n_sobol,
            "seed": self.seed,
        }

    def describe_search(self, m: int) -> str:
        """The true optimum's search in words, for the log."""
        if resolve_design(self.design, m) == "sobol":
            return (
                f"{self.n_sobol} scrambled Sobol points (seed {self.seed}), SLSQP with "
                f"implicit-function gradients from its {self.n_refine} best"
            )
        grid = " x ".join([str(self.true_grid)] * m)
        return (
            f"a {grid} grid ({self.true_grid**m} true steady states), refined from its "
            f"{self.n_refine} best points"
        )


@dataclass
class Verified:
    """The true steady state at u*, the true optimum, the regret and the random-input check."""

    x_true: np.ndarray
    j_star: float
    optimum: TrueOptimum
    optimum_cached: bool
    regret: float
    ss_rel_err: float
    u_random: np.ndarray
    pred_random: np.ndarray
    true_random: SteadyStateResult
    random_ok: np.ndarray
    random_rel_err: np.ndarray
    status: str = OK
    max_real_eig: float = float("nan")  # at x_true, on the conservation class if any
    probe: Multistability | None = None
    steady_states: list[dict[str, Any]] | None = None  # every stable one found at u*
    spec: dict[str, Any] | None = None  # constraints / input cost at u* on the true system

    def random_inputs(self) -> list[dict[str, Any]]:
        """Predicted against true steady state at each random input (``programming.json``)."""
        rows = zip(
            self.u_random,
            self.pred_random,
            self.true_random.x,
            self.random_ok,
            self.random_rel_err,
            strict=True,
        )
        return [
            {
                "u": u.tolist(),
                "predicted": p.tolist(),
                "true": t.tolist(),
                "reached": bool(r),
                "rel_err": float(e),
            }
            for u, p, t, r, e in rows
        ]

    def stability_report(self) -> dict[str, Any]:
        """The stability of the state reached at u* and the probe's steady states
        (``programming.json``)."""
        out: dict[str, Any] = {
            "stable_at_u_star": self.status != UNSTABLE,
            "max_real_eig_at_u_star": self.max_real_eig,
        }
        if self.optimum.grid_unstable is not None:
            out["true_optimum_grid_unstable"] = int(np.sum(self.optimum.grid_unstable))
        if self.probe is not None:
            out["multistability"] = {
                "multistable": self.probe.multistable,
                "initial_states": self.probe.starts.tolist(),
                "unsettled": self.probe.unsettled,
                "steady_states": self.steady_states,
            }
        return out

    def random_mean_error(self) -> float:
        """Mean relative steady-state error over the random inputs that settled."""
        ok = self.random_ok
        return float(self.random_rel_err[ok].mean()) if ok.any() else float("nan")


def check_premise(system: System, settings: VerifySettings) -> None:
    """The paper's premise, before any training: the true system settles from x0 at the middle
    of the input box (raises `NoSteadyState` otherwise)."""
    u_mid = (system.input_low + system.input_high) / 2
    steady_state_or_raise(system, u_mid, system.x0, tol=settings.tol, max_time=settings.max_time)


def verify_u_star(
    system: System,
    objective: Objective,
    programmed: Programmed,
    optimum: OptimumSource,
    settings: VerifySettings,
    seed: int,
    spec: ProgramSpec | None = None,
) -> Verified:
    """Simulate the true system at u* from ``system.x0`` (raises `NoSteadyState` when it does
    not settle; status ``unstable``, no regret, where it stops at an equilibrium that does not
    attract), compare with the true optimum, check the model at ``settings.n_random`` random
    inputs (drawn with ``seed + 1``) and probe u* from ``settings.n_initial_states`` initial
    states (drawn with ``seed + 2``; status ``multistable`` where they settle apart). With a
    ``spec`` the regret is of the net objective (J less the input cost) and each state
    bound's slack on the true steady state at u* is reported (`spec_report`)."""
    s, x0, u_star = settings, system.x0, programmed.u_star
    u_text = np.round(u_star, 4).tolist()
    log.info("verify: true system at u* = %s (up to %g time units)", u_text, s.max_time)
    status = OK
    try:
        x_true = steady_state_or_raise(system, u_star, x0, tol=s.tol, max_time=s.max_time)
        eig = float(max_real_eigenvalues(system, x_true[None], u_star[None])[0])
    except UnstableSteadyState as err:
        x_true, eig, status = err.x, err.max_real_eig, UNSTABLE
        log.warning("verify: %s; no regret is reported", err)
    log.info(
        "verify: true optimum over %s (unless this process has it already)",
        s.describe_search(system.n_inputs),
    )
    t0 = time.perf_counter()
    opt, cached = optimum()
    log.info(
        "verify: true optimum %.5g at u = %s (%s)",
        opt.value,
        np.round(opt.u, 4).tolist(),
        "reused from this process" if cached else f"{time.perf_counter() - t0:.0f} s",
    )
    log.info("verify: model against the true system at %d random inputs", s.n_random)
    j_star = float(objective.value(x_true))
    rng = np.random.default_rng(seed + 1)
    u_rand = rng.uniform(system.input_low, system.input_high, size=(s.n_random, system.n_inputs))
    rand = true_steady_state(system, u_rand, x0, tol=s.tol, max_time=s.max_time)
    pred_rand = programmed.ss_map.numpy(u_rand)
    ok = rand.stable
    rand_err = np.linalg.norm(pred_rand - rand.x, axis=1) / np.maximum(
        np.linalg.norm(rand.x, axis=1), 1e-12
    )
    x_pred = programmed.result.x_pred
    ss_err = float(np.linalg.norm(x_pred - x_true) / max(np.linalg.norm(x_true), 1e-12))
    regret = objective.regret(opt.value, j_star) if status == OK else float("nan")
    report = None
    if spec is not None:
        report = spec_report(spec, objective, programmed, x_true, opt, system.input_names)
        regret = report["net_regret"] if status == OK else float("nan")
    probe, states = None, None
    if s.n_initial_states > 0:
        probe = _probe(system, u_star, x_true, status == OK, opt, rand.x[ok], s, seed + 2)
        states = [
            {
                "x": x.tolist(),
                "objective": float(objective.value(x)),
                "regret": objective.regret(opt.value, float(objective.value(x))),
                "initial_states_reaching_it": int(c),
            }
            for x, c in zip(probe.states, probe.counts, strict=True)
        ]
        if status == OK and probe.multistable:
            status = MULTISTABLE
            log.warning(
                "verify: u* is multistable: %d stable steady states from %d initial states "
                "(%s); the regret is the one from system.x0",
                len(probe.states),
                len(probe.starts),
                "; ".join(str(np.round(x, 4).tolist()) for x in probe.states),
            )
    return Verified(
        x_true,
        j_star,
        opt,
        cached,
        regret,
        ss_err,
        u_rand,
        pred_rand,
        rand,
        ok,
        rand_err,
        status,
        eig,
        probe,
        states,
        report,
    )


def output_report(system: System, programmed: Programmed, verified: Verified) -> dict | None:
    """The system's reported outputs (``system.outputs``, e.g. an SBML model's assignment-rule
    ids) at u*: from the model's predicted and from the true steady state; None without any."""
    names = tuple(getattr(system, "output_names", ()))
    if not names:
        return None
    u = programmed.u_star
    pred = system.output_values(programmed.result.x_pred, u)
    true = system.output_values(verified.x_true, u)
    return {
        "names": list(names),
        "predicted_at_u_star": dict(zip(names, map(float, pred), strict=True)),
        "true_at_u_star": dict(zip(names, map(float, true), strict=True)),
    }


def spec_report(
    spec: ProgramSpec,
    objective: Objective,
    programmed: Programmed,
    x_true: np.ndarray,
    opt: TrueOptimum,
    input_names: Sequence[str],
) -> dict[str, Any]:
    """The spec on the true system: each state bound at u* (predicted and true value, true
    slack, satisfied), the input cost, and the net objective at u* and at the true optimum
    with its regret (the job's regret when a spec is set). Satisfied means a slack >= 0 on the
    true steady state: no tolerance."""
    u_star, x_pred = programmed.u_star, np.asarray(programmed.result.x_pred, float)
    slack_true, slack_opt = spec.slacks(x_true), spec.slacks(opt.x)
    rows = [
        {
            "constraint": b.describe(),
            "true": float(x_true[b.index]),
            "slack_predicted": float(np.min(b.slack(x_pred))),  # ensembles: tightest member
            "slack_true": float(slack_true[k]),
            "satisfied": bool(slack_true[k] >= 0),
            "slack_at_true_optimum": float(slack_opt[k]),
        }
        for k, b in enumerate(spec.bounds)
    ]
    net_star = float(spec.net_value(objective, x_true, u_star))
    net_opt = float(spec.net_value(objective, opt.x, opt.u))
    return {
        **spec.describe(input_names),
        "constraints_at_u_star": rows,
        "constraints_satisfied": all(r["satisfied"] for r in rows),
        "input_cost_at_u_star": float(spec.cost(u_star)),
        "net_objective_at_u_star": net_star,
        "net_true_optimum": net_opt,
        "net_regret": objective.regret(net_opt, net_star),
    }


def _probe(
    system: System,
    u_star: np.ndarray,
    x_true: np.ndarray,
    stable: bool,
    opt: TrueOptimum,
    x_random: np.ndarray,
    settings: VerifySettings,
    seed: int,
) -> Multistability:
    """The multistability probe at u*: initial states drawn in the box around x0 and every
    stable true steady state of the verification (grid, random inputs, u*), widened by half
    its span on each side (not below 0 for concentrations, within ``system.state_bounds``)."""
    x0 = system.x0
    seen = np.vstack([x0, x_true, opt.grid_x[opt.grid_ok], x_random])
    seen = seen[np.all(np.isfinite(seen), axis=1)]
    lo, hi = seen.min(axis=0), seen.max(axis=0)
    low, high = lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo)
    if system.nonnegative:
        low = np.maximum(low, 0.0)
    if system.state_bounds is not None:
        b_lo, b_hi = system.state_bounds.T
        low, high = np.clip(low, b_lo, b_hi), np.clip(high, b_lo, b_hi)
    grid = opt.grid_x[opt.grid_ok]
    center = grid.mean(axis=0) if len(grid) else x0  # on the class of x0 (simulated from it)
    starts = probe_starts(system, x0, low, high, settings.n_initial_states, seed, center)
    log.info("verify: u* probed from %d initial states for other steady states", len(starts))
    return multistability(
        system,
        u_star,
        x0,
        starts,
        tol=settings.tol,
        max_time=settings.max_time,
        x_first=x_true if stable else None,
    )
