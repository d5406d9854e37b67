"""Ensembles: members fitted from different seeds (optionally on bootstrap resamples of the
training trajectories), their mean prediction, the robust program over them, the calibration of
their predicted interval on the true system, and how far u* can be trusted."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from ssprog.evaluation import outside_input_hull
from ssprog.models.koopman import KoopmanModel
from ssprog.programming.objectives import Objective
from ssprog.programming.robust import EnsembleSteadyStateMap, RobustResult, solve_robust_program
from ssprog.programming.solve import ProgramResult
from ssprog.stages.data import PreparedData
from ssprog.stages.evaluate import Evaluation, evaluate_model
from ssprog.stages.program import MetricsHook, Programmed, ProgramSettings, steady_state_map
from ssprog.stages.verify import Verified, VerifySettings
from ssprog.systems.base import System
from ssprog.verification import NoSteadyState, TrueOptimum, steady_state_or_raise

#: a member's own u* counts as agreeing within this fraction of the input box's diagonal
AGREE_FRACTION = 0.05


def bootstrap(data: PreparedData, seed: int) -> PreparedData:
    """The training trajectories resampled with replacement (same count, ``seed``); the
    validation and test trajectories and the scalers stay those of ``data``."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, data.train.n_trajectories, data.train.n_trajectories)
    return replace(data, train=data.train.subset(idx))


@dataclass
class MeanPredictor:
    """The members' mean multi-step prediction (what the ensemble predicts)."""

    models: Sequence[KoopmanModel]

    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Mean over the members of `KoopmanModel.predict`."""
        return np.mean([m.predict(x0, U) for m in self.models], axis=0)


def evaluate_ensemble(
    models: Sequence[KoopmanModel], data: PreparedData
) -> tuple[Evaluation, list[float]]:
    """The evaluation of the ensemble-mean prediction and every member's test error."""
    mean = evaluate_model(MeanPredictor(models), data)  # duck-typed: only .predict is used
    return mean, [evaluate_model(m, data).test_error for m in models]


@dataclass
class MeanMap:
    """u -> the members' mean predicted steady state (for the random-input check)."""

    ensemble: EnsembleSteadyStateMap

    def numpy(self, u: np.ndarray) -> np.ndarray:
        """Mean over the members of their steady states at inputs u (N, m)."""
        return self.ensemble.numpy(u).mean(0)


def program_ensemble(
    models: Sequence[KoopmanModel],
    system: System,
    objective: Objective,
    settings: ProgramSettings,
    rule: str,
    kappa: float,
    train_U: np.ndarray | None = None,
    on_metrics: MetricsHook | None = None,
) -> Programmed:
    """The robust u* over the members (``rule``: mean | lcb | worst; every member's
    Assumption 2 and stability constraints) and every member's own u*."""
    ens = EnsembleSteadyStateMap([steady_state_map(m, system, settings) for m in models])
    robust = solve_robust_program(
        ens,
        objective,
        system.input_bounds,
        rule,
        kappa,
        settings.stability_margin,
        settings.n_grid,
        settings.n_best,
        settings.max_spectral_radius,
    )
    facts = robust.assumption_facts[0]
    if on_metrics is not None:
        on_metrics({f"Kx_{k}": v for k, v in facts.items()})
    p = robust.program
    result = ProgramResult(
        p.u_star, robust.member_x.mean(0), robust.j_mean, p.active_bounds, p.starts
    )
    solution = {
        "relift_gap": max(mm.relift_gap(torch.as_tensor(p.u_star)) for mm in ens.members),
        **ensemble_facts(robust, system, objective),
    }
    if train_U is not None:
        solution["u_star_outside_training_hull"] = float(
            outside_input_hull(train_U, p.u_star[None, None])[0]
        )
    return Programmed(MeanMap(ens), facts, result, solution, robust=robust)


def ensemble_facts(robust: RobustResult, system: System, objective: Objective) -> dict[str, float]:
    """The predicted interval of the objective at u* (its width relative to the objective's
    `~Objective.scale`: |J|, or the target norm of a distance) and how many members agree
    on u*."""
    lo, hi = robust.interval
    diag = float(np.linalg.norm(system.input_high - system.input_low))
    dist = np.linalg.norm(robust.member_u_star - robust.u_star, axis=1)
    return {
        "ensemble_size": float(len(robust.member_j)),
        "predicted_objective_std": robust.j_std,
        "predicted_objective_min": lo,
        "predicted_objective_max": hi,
        "u_star_interval_rel_width": (hi - lo) / objective.scale(robust.j_mean),
        "u_star_members_agree": float(np.mean(dist <= AGREE_FRACTION * diag)),
    }


def calibration(programmed: Programmed, verified: Verified, objective: Objective) -> float:
    """How often the true objective falls inside the members' [min, max] interval, over the
    random verification inputs that settled and u*."""
    ens = programmed.ss_map.ensemble
    J = np.asarray(objective.value(ens.numpy(verified.u_random)), float)  # (K, N)
    truth = np.asarray(objective.value(verified.true_random.x), float)
    inside = (J.min(0) <= truth) & (truth <= J.max(0))
    lo, hi = programmed.robust.interval
    hits = [*inside[verified.random_ok], lo <= verified.j_star <= hi]
    return float(np.mean(hits))


@dataclass
class Trust:
    """Whether u* can be trusted: ``ok``, ``doubtful`` or ``unknown`` (one model), with the
    reasons and the numbers behind them."""

    verdict: str
    reasons: list[str]
    metrics: dict[str, float]

    def tag(self) -> str:
        """One line for the run's ``u_star_trust`` tag and the console."""
        return self.verdict + (f": {'; '.join(self.reasons)}" if self.reasons else "")


def u_star_trust(programmed: Programmed, max_rel_width: float, min_agree: float) -> Trust:
    """Doubtful where the members' interval at u* is wider than ``max_rel_width`` of its mean
    or fewer than ``min_agree`` of the members find (about) the same u*; one model cannot
    tell (``unknown``). u* outside the training inputs' hull is named either way."""
    s = programmed.solution
    reasons, metrics = [], {}
    outside = bool(s.get("u_star_outside_training_hull", 0.0))
    if programmed.robust is None:
        verdict = "unknown (one model; model.ensemble > 1 measures it)"
    else:
        width, agree = s["u_star_interval_rel_width"], s["u_star_members_agree"]
        metrics = {"u_star_trust_ok": float(width <= max_rel_width and agree >= min_agree)}
        if width > max_rel_width:
            reasons.append(f"members' interval at u* is {width:.1%} of its mean")
        if agree < min_agree:
            reasons.append(f"{agree:.0%} of the members find this u*")
        verdict = "ok" if metrics["u_star_trust_ok"] else "doubtful"
    if outside:
        reasons.append("u* lies outside the training inputs' hull")
    return Trust(verdict, reasons, metrics)


def member_regrets(
    system: System,
    objective: Objective,
    robust: RobustResult,
    optimum: TrueOptimum,
    settings: VerifySettings,
) -> list[float]:
    """Each member's own u* applied to the true system: its regret (NaN where the true system
    does not settle there)."""
    out = []
    for u in robust.member_u_star:
        try:
            x = steady_state_or_raise(
                system, u, system.x0, tol=settings.tol, max_time=settings.max_time
            )
        except NoSteadyState:
            out.append(float("nan"))
            continue
        out.append(objective.regret(optimum.value, float(objective.value(x))))
    return out
