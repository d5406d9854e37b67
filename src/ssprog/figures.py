"""The figures of one job, drawn from stage results (at the edge: matplotlib, no MLflow)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from ssprog import plotting
from ssprog.models.koopman import KoopmanModel
from ssprog.programming.objectives import Objective, Ratio, TargetPoint, TargetState
from ssprog.programming.sampling import grid_points
from ssprog.programming.spec import ProgramSpec
from ssprog.simulate import simulate
from ssprog.stages.data import PreparedData
from ssprog.stages.evaluate import Evaluation
from ssprog.stages.program import Programmed
from ssprog.stages.verify import Verified, VerifySettings
from ssprog.systems.base import System
from ssprog.verification import true_steady_state

FILES = {"median": "prediction_vs_truth.png", "worst": "prediction_worst.png"}


def _unit(system: System, indices: list[int]) -> str:
    """The states' common unit, or "mixed units"."""
    units = {system.state_unit(i) for i in indices}
    return units.pop() if len(units) == 1 else "mixed units"


def objective_labels(objective: Objective, system: System) -> dict[str, str]:
    """Labels of an objective in the system's state names and units: ``goal`` (what is
    sought), ``quantity`` (J's name), ``steady`` (J at the steady state, with unit) and
    ``trace`` (J along a trajectory, with unit)."""
    verb = {"max": "maximise", "min": "minimise"}.get(objective.sense, objective.sense)
    names = system.state_names
    if isinstance(objective, TargetState):
        i = objective.index
        name, unit = names[i], system.state_unit(i)
        desc = system.state_descriptions[i] if i < len(system.state_descriptions) else ""
        full = f"{name} [{desc}]" if desc else name
        return {
            "goal": f"{verb} the steady state of {full}",
            "quantity": full,
            "steady": f"steady-state {full} ({unit})",
            "trace": f"{name}(t) ({unit})",
        }
    if isinstance(objective, Ratio):
        a, b = names[objective.num], names[objective.den]
        return {
            "goal": f"{verb} the steady-state ratio {a}/{b}",
            "quantity": f"{a}/{b}",
            "steady": f"steady-state {a}/{b} (ratio)",
            "trace": f"{a}(t)/{b}(t) (ratio)",
        }
    if isinstance(objective, TargetPoint):
        idx = objective.indices
        point = ", ".join(
            f"{names[i]} = {v:g}" for i, v in zip(idx, objective.target.tolist(), strict=True)
        )
        unit = _unit(system, idx)
        sq = f"{unit}²" if unit != "mixed units" else unit
        what = "squared distance" if np.all(objective.weights == 1) else "weighted sq. distance"
        return {
            "goal": f"reach {point}",
            "quantity": f"{what} to the target",
            "steady": f"steady-state {what} to the target ({sq})",
            "trace": f"{what} to the target at time t ({sq})",
        }
    text = objective.describe()
    return {"goal": text, "quantity": text, "steady": f"steady-state {text}", "trace": text}


def evaluation_figures(
    system: System, data: PreparedData, ev: Evaluation, model: KoopmanModel
) -> dict[str, Figure]:
    """Paper Fig. 1 (median and worst test trajectory), error by input, spectrum of Kx."""
    test, errs = data.test, ev.errors
    tgrid = np.arange(test.X.shape[1]) * system.dt
    desc = system.state_descriptions
    legend = [
        f"{name} {desc[i]}" if i < len(desc) else name for i, name in enumerate(system.state_names)
    ]
    figs = {}
    for label, k in ev.median_and_worst().items():
        title = (
            f"{label}-error test trajectory {k}: relative error {errs[k]:.2%} "
            f"(mean over test: {errs.mean():.2%})"
        )
        figs[FILES[label]] = plotting.prediction_figure(
            tgrid,
            test.X[k],
            ev.pred[k],
            legend,
            title,
            time_label=f"time ({system.time_unit})",
            value_label=f"state ({_unit(system, list(range(system.n_states)))})",
        )
    figs["error_by_input.png"] = plotting.error_by_input_figure(
        test.U.mean(1),
        errs,
        ev.outside,
        data.train.U.mean(1),
        data.val.U.mean(1),
        [system.input_label(j) for j in range(system.n_inputs)],
    )
    figs["eigenvalues.png"] = plotting.eigenvalue_figure(model.eigenvalues())
    return figs


def program_figures(
    system: System,
    objective: Objective,
    programmed: Programmed,
    verified: Verified,
    settings: VerifySettings,
    u_train: np.ndarray,
) -> dict[str, Figure]:
    """Paper Fig. 2 (the target under u* and the random inputs) and the steady-state
    landscapes, true and predicted, with the training inputs ``u_train`` (one per trajectory)."""
    u_star, u_rand, x0 = programmed.u_star, verified.u_random, system.x0
    n_fig = max(int(np.ceil(min(settings.max_time, 60.0) / system.dt)), 10)
    traj = simulate(  # with the system's integrator, as its data
        system,
        np.broadcast_to(x0, (len(u_rand) + 1, system.n_states)),
        np.vstack([u_star, u_rand]),
        n_fig,
    )
    t = np.arange(n_fig + 1) * system.dt
    lab, j_traj = objective_labels(objective, system), objective.value(traj)
    inputs = [system.input_label(j) for j in range(system.n_inputs)]
    figs = {
        "target_under_u_star.png": plotting.target_response_figure(
            t,
            j_traj[0],
            j_traj[1:],
            lab["quantity"],
            u_star,
            time_label=f"time ({system.time_unit})",
            value_label=lab["trace"],
            title=f"true {lab['quantity']} under u* and under {len(u_rand)} random inputs "
            f"(goal: {lab['goal']})",
        )
    }
    if system.n_inputs >= 2:
        opt = verified.optimum
        grid, grid_x, grid_ok = opt.grid_u, opt.grid_x, opt.grid_ok
        where = f"over ({system.input_names[0]}, {system.input_names[1]})"
        if system.n_inputs > 2 or opt.design == "sobol":
            # a true_grid^2 slice through u* over the first two inputs, simulated here (the
            # true optimum's points are no 2-D grid)
            if system.n_inputs > 2:
                where += ", the other inputs at u*"
            plane = grid_points(system.input_bounds[:2], settings.true_grid)
            grid = np.column_stack([plane, np.tile(u_star[2:], (len(plane), 1))])
            res = true_steady_state(system, grid, x0, settings.tol, settings.max_time)
            grid_x, grid_ok = res.x, res.stable
        true_j = np.where(grid_ok, objective.value(grid_x), np.nan)
        pred_j = objective.value(programmed.ss_map.numpy(grid))
        if programmed.robust is not None:  # the members' mean and spread, with their u*
            J = np.asarray(objective.value(programmed.ss_map.ensemble.numpy(grid)), float)
            n_out = len(programmed.robust.refused)
            left_out = f" ({n_out} refused, left out)" if n_out else ""
            figs["ensemble_landscape.png"] = plotting.ensemble_landscape_figure(
                grid,
                J.mean(0),
                J.std(0),
                programmed.robust.member_u_star,
                u_star,
                opt.u,
                inputs,
                lab["steady"],
                title=f"{len(J)}-member ensemble{left_out}: predicted {lab['quantity']} {where} "
                f"(goal: {lab['goal']})",
            )
        figs["steady_state_landscape.png"] = plotting.landscape_figure(
            grid,
            true_j,
            pred_j,
            u_star,
            opt.u,
            inputs,
            lab["steady"],
            u_train,
            title=f"steady-state {lab['quantity']} {where}, true and predicted "
            f"(goal: {lab['goal']})",
            sqrt_scale=isinstance(objective, TargetPoint),
        )
    return figs


def sweep_input_figures(
    system: System,
    objective: Objective,
    table: pd.DataFrame,
    index: int,
    spec: ProgramSpec | None = None,
) -> dict[str, Figure]:
    """``sweep_input.png`` from the sweep table (`ssprog.stages.sweep_input`): the programmed
    steady-state input-output function, the model's against the true best."""
    names, lab = system.input_names, objective_labels(objective, system)
    free = [
        j for j in range(system.n_inputs) if j != index and (spec is None or j not in spec.fixed)
    ]
    cost = (
        ""
        if spec is None or spec.input_cost is None
        else " (u* and the best net of the input cost)"
    )
    held = (
        "" if spec is None or not spec.fixed else f", held: {spec.describe(names)['fixed_inputs']}"
    )
    true_j, best = table["true_objective"].to_numpy(float), table["true_best"].to_numpy(float)
    u_star = table[[f"u_star_{names[j]}" for j in free]].to_numpy(float)
    u_best = table[[f"true_best_u_{names[j]}" for j in free]].to_numpy(float, copy=True)
    # where u* reaches the true best at another input, the best input is not unique (a flat
    # objective, e.g. x3 = 0 at u1 = 0): the search's pick is not drawn
    scale = 1e-12 * max(float(np.nanmax(np.abs(best), initial=0.0)), 1e-300)
    tied = np.isclose(true_j, best, rtol=1e-9, atol=scale)
    u_best[tied & ~np.isclose(u_star, u_best).all(1)] = np.nan
    fig = plotting.sweep_input_figure(
        table[names[index]].to_numpy(float),
        true_j,
        table["predicted_objective"].to_numpy(float),
        best,
        u_star,
        u_best,
        swept_label=system.input_label(index),
        value_label=lab["steady"],
        input_labels=[system.input_label(j) for j in free],
        title=f"programmed steady-state input-output function: {lab['goal']} over the other "
        f"inputs at each {names[index]}{held}{cost}",
    )
    return {"sweep_input.png": fig}
