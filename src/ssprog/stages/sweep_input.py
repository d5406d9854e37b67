"""The programmed steady-state input-output function (``program.sweep_input``): one input held
at each of a grid of values, the other inputs programmed on the model at each, the true steady
state there, and the true best at that value (the constrained true optimum over the others)."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from ssprog.programming.objectives import Objective
from ssprog.programming.spec import ProgramSpec
from ssprog.stages.program import Programmed
from ssprog.stages.verify import VerifySettings
from ssprog.systems.base import System
from ssprog.verification import NoSteadyState, steady_state_or_raise, true_optimum

log = logging.getLogger(__name__)

#: what ``program_at`` is: the job's program (one model or the robust one) under a spec
ProgramAt = Callable[[ProgramSpec], Programmed]


def sweep_columns(system: System, index: int, spec: ProgramSpec | None) -> list[str]:
    """The columns of the sweep table, in order (see `sweep_input`)."""
    names = system.input_names
    cols = [names[index], *(f"u_star_{n}" for n in names)]
    cols += ["predicted_objective", "true_objective", "true_best"]
    cols += [f"true_best_u_{n}" for n in names]
    cols += ["regret"]
    if spec is not None:
        cols += [f"constraint{k}_slack_true" for k in range(len(spec.bounds))]
        cols += ["input_cost"] if spec.input_cost is not None else []
    return [*cols, "status"]


def sweep_input(
    system: System,
    objective: Objective,
    spec: ProgramSpec | None,
    index: int,
    values: Sequence[float],
    program_at: ProgramAt,
    settings: VerifySettings,
) -> pd.DataFrame:
    """One row per value of input ``index``: that input held there (on top of ``spec``), u*
    from ``program_at``, the model's predicted J at u*, the true J at u* (from ``system.x0``),
    the true best J at that value and its input (`true_optimum` under the same spec), the
    regret of the net objective (J less any input cost), each state bound's true slack at u*,
    and ``status`` (``ok``, ``refused: ...`` where the program refused, ``no steady state:
    ...`` where the true system does not settle at u*; NaN in the numbers it lacks)."""
    base = spec if spec is not None else ProgramSpec(system.n_inputs)
    names, cols = system.input_names, sweep_columns(system, index, spec)
    rows = []
    for value in values:
        s = base.with_fixed(index, float(value))
        row: dict = {c: np.nan for c in cols} | {names[index]: float(value), "status": "ok"}
        rows.append(row)
        try:
            programmed = program_at(s)
        except (RuntimeError, ValueError) as err:  # AssumptionViolation, NotConverged, ...
            row["status"] = f"refused: {err}"
            continue
        u = programmed.u_star
        row.update({f"u_star_{n}": float(x) for n, x in zip(names, u, strict=True)})
        row["predicted_objective"] = programmed.result.j_pred
        opt = true_optimum(system, objective, system.x0, spec=s, **settings.search())
        row["true_best"] = opt.value
        row.update({f"true_best_u_{n}": float(x) for n, x in zip(names, opt.u, strict=True)})
        try:
            x = steady_state_or_raise(system, u, system.x0, settings.tol, settings.max_time)
        except NoSteadyState as err:
            row["status"] = f"no steady state: {err}"
            continue
        row["true_objective"] = float(objective.value(x))
        net_star = float(s.net_value(objective, x, u))
        row["regret"] = objective.regret(float(s.net_value(objective, opt.x, opt.u)), net_star)
        row.update({f"constraint{k}_slack_true": float(g) for k, g in enumerate(s.slacks(x))})
        if s.input_cost is not None:
            row["input_cost"] = float(s.cost(u))
        log.info(
            "sweep %s = %.4g: u* = %s, true %.5g, true best %.5g (regret %.3f%%)",
            names[index],
            value,
            np.round(u, 4).tolist(),
            row["true_objective"],
            opt.value,
            100 * row["regret"],
        )
    return pd.DataFrame(rows, columns=cols)
