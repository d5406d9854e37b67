"""Stage 5: u* applied to the TRUE nonlinear system, against the true optimum and against the
model's predictions at random inputs."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ssprog.programming.objectives import Objective
from ssprog.simulate import SteadyStateResult
from ssprog.stages.program import Programmed
from ssprog.systems.base import System
from ssprog.verification import TrueOptimum, steady_state_or_raise, true_steady_state

#: the true optimum of the job and whether it came from a cache
OptimumSource = Callable[[], tuple[TrueOptimum, bool]]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VerifySettings:
    """The ``program.verify`` group (no defaults here: the config schema holds them)."""

    tol: float
    max_time: float
    true_grid: int
    n_refine: int
    n_random: int

    @classmethod
    def from_mapping(cls, verify: Mapping[str, Any]) -> VerifySettings:
        """The settings among the keys of a ``program.verify`` mapping."""
        return cls(**{k: verify[k] for k in cls.__dataclass_fields__})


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
) -> Verified:
    """Simulate the true system at u* from ``system.x0`` (raises `NoSteadyState` when it does
    not settle), compare with the true optimum and check the model at ``settings.n_random``
    random inputs (drawn with ``seed + 1``)."""
    s, x0 = settings, system.x0
    u_text = np.round(programmed.u_star, 4).tolist()
    log.info("verify: true system at u* = %s (up to %g time units)", u_text, s.max_time)
    x_true = steady_state_or_raise(system, programmed.u_star, x0, tol=s.tol, max_time=s.max_time)
    n = s.true_grid**system.n_inputs
    log.info(
        "verify: true optimum over a %s grid (%d true steady states), refined from its %d "
        "best points (unless this process has it already)",
        " x ".join([str(s.true_grid)] * system.n_inputs),
        n,
        s.n_refine,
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
    ok = rand.reached & rand.physical
    rand_err = np.linalg.norm(pred_rand - rand.x, axis=1) / np.maximum(
        np.linalg.norm(rand.x, axis=1), 1e-12
    )
    x_pred = programmed.result.x_pred
    ss_err = float(np.linalg.norm(x_pred - x_true) / max(np.linalg.norm(x_true), 1e-12))
    return Verified(
        x_true,
        j_star,
        opt,
        cached,
        objective.regret(opt.value, j_star),
        ss_err,
        u_rand,
        pred_rand,
        rand,
        ok,
        rand_err,
    )
