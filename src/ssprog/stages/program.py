"""Stage 4: the steady-state program for u* on the learned model (Assumption 2 checked first;
on the conservation class of x0 when the system has conserved totals)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ssprog.evaluation import outside_input_hull
from ssprog.models.koopman import KoopmanModel
from ssprog.programming.conservation import ClassSteadyStateMap
from ssprog.programming.objectives import Objective
from ssprog.programming.robust import RobustResult
from ssprog.programming.sampling import Sampling
from ssprog.programming.solve import ProgramResult, solve_program
from ssprog.programming.spec import ProgramSpec, solve_spec
from ssprog.programming.steady_state import SteadyStateMap
from ssprog.systems.base import System

MetricsHook = Callable[[dict[str, float]], None]


@dataclass(frozen=True)
class ProgramSettings:
    """The ``program`` group's solver settings (multistart SLSQP, Assumption-2 threshold);
    no defaults here: the config schema holds them."""

    max_spectral_radius: float
    stability_margin: float | None
    n_grid: int
    n_best: int
    newton_tol: float
    newton_maxiter: int
    # the multistart's candidates (`ssprog.programming.sampling`); the defaults are the grid
    # of old (the config's default is auto); seed: the job's, for the Sobol scrambling
    starts: str = "grid"
    n_sobol: int = 1024
    refused_members: str = "fail"  # ensembles: fail | drop (`stages.ensemble.program_ensemble`)
    seed: int = 0

    @classmethod
    def from_mapping(cls, program: Mapping[str, Any], seed: int = 0) -> ProgramSettings:
        """The settings among the keys of a ``program`` mapping (other keys are ignored) and
        the job's ``seed``."""
        names = cls.__dataclass_fields__
        return cls(**{k: program[k] for k in names if k in program and k != "seed"}, seed=seed)

    @property
    def sampling(self) -> Sampling:
        """The multistart's candidate design."""
        return Sampling(self.starts, self.n_sobol, self.seed)


@dataclass
class Programmed:
    """u* and what the model says about it."""

    ss_map: SteadyStateMap | ClassSteadyStateMap
    facts: dict[str, float]
    result: ProgramResult
    solution: dict[str, float]
    note: str | None = None
    robust: RobustResult | None = None  # ensembles: the robust program over the members
    # states of the predicted steady state that cannot be (System.plausibility); set by the job
    plausibility: dict[str, list[str]] | None = None

    @property
    def u_star(self) -> np.ndarray:
        """The chosen constant input (physical units)."""
        return self.result.u_star


def spec_facts(
    spec: ProgramSpec, objective: Objective, x_pred: np.ndarray, u_star: np.ndarray
) -> dict[str, float]:
    """The program's spec at u*, as the model predicts it: each state bound's slack
    (``constraint<k>_slack_predicted``), the input cost and the net objective."""
    x = np.asarray(x_pred, float)
    slacks = spec.slacks(x)  # an ensemble's members: (K, number of bounds)
    slack = slacks if slacks.ndim == 1 else slacks.min(0)  # an ensemble: its tightest member
    out = {f"constraint{k}_slack_predicted": float(s) for k, s in enumerate(slack)}
    if spec.input_cost is not None:
        out["input_cost_at_u_star"] = float(spec.cost(u_star))
        out["predicted_net_objective"] = float(np.mean(spec.net_value(objective, x, u_star)))
    return out


def steady_state_map(
    model: KoopmanModel, system: System, settings: ProgramSettings
) -> SteadyStateMap | ClassSteadyStateMap:
    """u -> the model's steady state: on the class of ``system.x0`` when the system has
    conserved totals, else from the whole lifted state."""
    C = system.conservation_laws()
    if C is not None:
        return ClassSteadyStateMap(model, C, system.x0)
    return SteadyStateMap(
        model, newton_tol=settings.newton_tol, newton_maxiter=settings.newton_maxiter
    )


def program_model(
    model: KoopmanModel,
    system: System,
    objective: Objective,
    settings: ProgramSettings,
    train_U: np.ndarray | None = None,
    on_metrics: MetricsHook | None = None,
    spec: ProgramSpec | None = None,
) -> Programmed:
    """Check Assumption 2 (the spectral facts go to ``on_metrics`` at once), solve for u* over
    the input box and report on the solution (re-lift gap of every start; whether u* lies
    outside the hull of the training inputs ``train_U`` (N, T, m), when given). ``spec``:
    state bounds, input cost and fixed inputs (`ssprog.programming.spec.solve_spec`)."""
    ss_map = steady_state_map(model, system, settings)
    facts = ss_map.check_assumptions(settings.max_spectral_radius)
    if on_metrics is not None:
        on_metrics({f"Kx_{k}": v for k, v in facts.items()})
    cons = ss_map.constraints(settings.stability_margin)
    if spec is None:
        prog = solve_program(
            ss_map,
            objective,
            system.input_bounds,
            constraints=cons,
            n_grid=settings.n_grid,
            n_best=settings.n_best,
            sampling=settings.sampling,
        )
    else:
        prog = solve_spec(
            ss_map,
            objective,
            system.input_bounds,
            spec,
            cons,
            settings.n_grid,
            settings.n_best,
            settings.sampling,
        )
    solution = ss_map.solution_report(prog.u_star, settings.stability_margin)
    if spec is not None:
        solution.update(spec_facts(spec, objective, prog.x_pred, prog.u_star))
    for start in prog.starts:  # consistency check of every solution
        ok = start["u"] is not None and start["feasible"]
        start["relift_gap"] = ss_map.relift_gap(torch.as_tensor(start["u"])) if ok else None
    if train_U is not None:  # the program extrapolated in u
        solution["u_star_outside_training_hull"] = float(
            outside_input_hull(train_U, prog.u_star[None, None])[0]
        )
    note = None
    if model.info.get("note"):  # e.g. DMDc: steady state affine in u, u* expected at a vertex
        note = (
            f"{model.info['note']}; here u* = {prog.u_star.tolist()} is "
            f"{'a' if prog.at_vertex else 'NOT a'} vertex"
        )
    return Programmed(ss_map, facts, prog, solution, note)
