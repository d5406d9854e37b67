"""Ensembles: members fitted from different seeds (optionally on bootstrap resamples of the
training trajectories), their mean prediction, the robust program over them, the calibration of
their predicted interval on the true system, and how far u* can be trusted."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ssprog.evaluation import outside_input_hull
from ssprog.models.contract import TrainingSetup
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.ensemble import check_groupable
from ssprog.models.koopman import KoopmanModel
from ssprog.programming.objectives import Objective
from ssprog.programming.robust import EnsembleSteadyStateMap, RobustResult, solve_robust_program
from ssprog.programming.solve import ProgramResult
from ssprog.programming.spec import ProgramSpec, solve_robust_spec
from ssprog.stages.data import PreparedData
from ssprog.stages.evaluate import Evaluation, evaluate_model
from ssprog.stages.fit import Fitted
from ssprog.stages.program import (
    MetricsHook,
    Programmed,
    ProgramSettings,
    spec_facts,
    steady_state_map,
)
from ssprog.stages.verify import Verified, VerifySettings
from ssprog.systems.base import System
from ssprog.training.ensemble import EpochHook, fit_grouped
from ssprog.verification import NoSteadyState, TrueOptimum, steady_state_or_raise

#: a member's own u* counts as agreeing within this fraction of the input box's diagonal
AGREE_FRACTION = 0.05


def bootstrap(data: PreparedData, seed: int) -> PreparedData:
    """The training trajectories resampled with replacement (same count, ``seed``); the
    validation and test trajectories and the scalers stay those of ``data``."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, data.train.n_trajectories, data.train.n_trajectories)
    return replace(data, train=data.train.subset(idx))


def why_not_batched(estimator: object) -> str | None:
    """Why an ensemble of ``estimator``'s kind cannot train as one grouped model (None: it
    can): only additive or ``sep_ux`` deepDMD without fixed dictionaries, ``conserve`` and
    ``rest_weight`` with the additive form only."""
    if not isinstance(estimator, DeepKoopman):
        return f"{type(estimator).__name__} is not deepDMD"
    try:
        check_groupable([estimator])
    except ValueError as err:
        return str(err).split(": ", 1)[-1]
    return None


def fit_batched(
    estimators: Sequence[DeepKoopman],
    datas: Sequence[PreparedData],
    system: System,
    setup: TrainingSetup,
    seeds: Sequence[int],
    ckpt_dirs: Sequence[Path] | None = None,
    on_metrics: Sequence[Callable[[dict[str, float]], None] | None] = (),
    on_epoch: EpochHook | None = None,
    stop_when: Callable[[int], bool] | None = None,
) -> list[Fitted]:
    """The fit stage of K deepDMD members at once: each ``prepare``d on its own data (facts to
    ``on_metrics[k]``), trained as one grouped model (`ssprog.training.ensemble.fit_grouped`,
    member k on ``datas[k].train`` with batches from ``seeds[k]``), each its own
    `KoopmanModel` (``stop_when``: as in `fit_grouped`). The members share the validation
    data and scalers (``datas[0]``'s)."""
    d0 = datas[0]
    for k, (est, data) in enumerate(zip(estimators, datas, strict=True)):
        facts = est.prepare(data.train, data.x_scaler, data.u_scaler, system)
        hook = on_metrics[k] if k < len(on_metrics) else None
        if facts and hook is not None:
            hook(facts)
    infos = fit_grouped(
        estimators,
        [d.train for d in datas],
        d0.val,
        d0.x_scaler,
        d0.u_scaler,
        setup.optimizer,
        setup.scheduler,
        setup.trainer,
        setup.batch_size,
        seeds,
        ckpt_dirs,
        on_epoch,
        stop_when,
    )
    return [
        Fitted(est, est.to_koopman(d0.x_scaler, d0.u_scaler), info)
        for est, info in zip(estimators, infos, strict=True)
    ]


@dataclass
class MeanPredictor:
    """The members' mean multi-step prediction (what the ensemble predicts)."""

    models: Sequence[KoopmanModel]

    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Mean over the members of `KoopmanModel.predict`."""
        return np.mean([m.predict(x0, U) for m in self.models], axis=0)


def evaluate_ensemble(
    models: Sequence[KoopmanModel], data: PreparedData, kept: Sequence[int] | None = None
) -> tuple[Evaluation, list[float]]:
    """The evaluation of the ensemble-mean prediction (of the members ``kept``, by default all:
    those the program uses, `member_maps`) and every member's test error."""
    used = models if kept is None else [models[k] for k in kept]
    mean = evaluate_model(MeanPredictor(used), data)  # duck-typed: only .predict is used
    return mean, [evaluate_model(m, data).test_error for m in models]


@dataclass
class MeanMap:
    """u -> the members' mean predicted steady state (for the random-input check)."""

    ensemble: EnsembleSteadyStateMap

    def numpy(self, u: np.ndarray) -> np.ndarray:
        """Mean over the members of their steady states at inputs u (N, m)."""
        return self.ensemble.numpy(u).mean(0)


def member_maps(
    models: Sequence[KoopmanModel], system: System, settings: ProgramSettings
) -> tuple[EnsembleSteadyStateMap, list[int], dict[int, str]]:
    """The members' steady-state maps to program over, their indices among ``models`` and the
    members left out with the reason: with ``settings.refused_members == "drop"`` those that
    fail Assumption 2, unless none would be left (then all stay, and the program refuses
    naming every member); with ``fail`` all stay."""
    ens = EnsembleSteadyStateMap([steady_state_map(m, system, settings) for m in models])
    drop = settings.refused_members == "drop"
    refused = ens.refusals(settings.max_spectral_radius) if drop else {}
    if len(refused) == len(ens):
        refused = {}
    kept = [k for k in range(len(ens)) if k not in refused]
    return EnsembleSteadyStateMap([ens.members[k] for k in kept]), kept, refused


def program_ensemble(
    models: Sequence[KoopmanModel],
    system: System,
    objective: Objective,
    settings: ProgramSettings,
    rule: str,
    kappa: float,
    train_U: np.ndarray | None = None,
    on_metrics: MetricsHook | None = None,
    spec: ProgramSpec | None = None,
) -> Programmed:
    """The robust u* over the members (``rule``: mean | lcb | worst; every member's
    Assumption 2 and stability constraints) and every member's own u*. ``spec``: state
    bounds that every member's predicted steady state must satisfy, the input cost, fixed
    inputs (`ssprog.programming.spec.solve_robust_spec`). With
    ``settings.refused_members == "drop"`` the members that fail Assumption 2 are left out
    (``robust.members`` / ``robust.refused``; the solution counts them) unless none is left."""
    ens, kept, refused = member_maps(models, system, settings)
    args = (
        objective,
        system.input_bounds,
        rule,
        kappa,
        settings.stability_margin,
        settings.n_grid,
        settings.n_best,
        settings.max_spectral_radius,
    )
    if spec is None:
        robust = solve_robust_program(ens, *args, sampling=settings.sampling)
    else:
        robust = solve_robust_spec(ens.members, *args, sampling=settings.sampling, spec=spec)
    robust = replace(robust, members=kept, refused=refused)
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
        **({"ensemble_members_refused": float(len(refused))} if refused else {}),
    }
    if spec is not None:
        solution.update(spec_facts(spec, objective, robust.member_x, p.u_star))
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
    tell (``unknown``). ``ok`` says that the members agree, in those words: it cannot see a
    bias they share. u* outside the training inputs' hull is named either way."""
    s = programmed.solution
    reasons, metrics = [], {}
    outside = bool(s.get("u_star_outside_training_hull", 0.0))
    if programmed.robust is None:
        verdict = "unknown (one model; model.ensemble > 1 measures it)"
    else:
        width, agree = s["u_star_interval_rel_width"], s["u_star_members_agree"]
        refused = programmed.robust.refused
        ok = width <= max_rel_width and agree >= min_agree and not refused
        metrics = {"u_star_trust_ok": float(ok)}
        if refused:
            names = ", ".join(f"member {k}" for k in refused)
            total = len(refused) + len(programmed.robust.member_j)
            reasons.append(f"{len(refused)} of {total} members refused ({names}), u* from the rest")
        if width > max_rel_width:
            reasons.append(f"members' interval at u* is {width:.1%} of its mean")
        if agree < min_agree:
            reasons.append(f"{agree:.0%} of the members find this u*")
        verdict = "ok" if ok else "doubtful"
        if ok:  # what ok measures, and what it cannot (held-out seed 8: 4.9% regret, ok)
            reasons.append(
                f"the members agree (interval {width:.1%} of its mean, {agree:.0%} find this "
                "u*), which a bias they all share would not change"
            )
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
