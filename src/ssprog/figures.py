"""The figures of one job, drawn from stage results (at the edge: matplotlib, no MLflow)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ssprog import plotting
from ssprog.models.koopman import KoopmanModel
from ssprog.programming.objectives import Objective
from ssprog.simulate import rk4
from ssprog.stages.data import PreparedData
from ssprog.stages.evaluate import Evaluation
from ssprog.stages.program import Programmed
from ssprog.stages.verify import Verified, VerifySettings
from ssprog.systems.base import System

FILES = {"median": "prediction_vs_truth.png", "worst": "prediction_worst.png"}


def evaluation_figures(
    system: System, data: PreparedData, ev: Evaluation, model: KoopmanModel
) -> dict[str, Figure]:
    """Paper Fig. 1 (median and worst test trajectory), error by input, spectrum of Kx."""
    test, errs = data.test, ev.errors
    tgrid = np.arange(test.X.shape[1]) * system.dt
    figs = {}
    for label, k in ev.median_and_worst().items():
        title = (
            f"{label}-error test trajectory {k}: relative error {errs[k]:.2%} "
            f"(mean over test: {errs.mean():.2%})"
        )
        figs[FILES[label]] = plotting.prediction_figure(
            tgrid, test.X[k], ev.pred[k], system.state_names, title
        )
    figs["error_by_input.png"] = plotting.error_by_input_figure(
        test.U.mean(1),
        errs,
        ev.outside,
        data.train.U.mean(1),
        data.val.U.mean(1),
        system.input_names,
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
    traj = rk4(
        system,
        np.broadcast_to(x0, (len(u_rand) + 1, system.n_states)),
        np.vstack([u_star, u_rand]),
        n_fig,
    )
    t = np.arange(n_fig + 1) * system.dt
    name, j_traj = objective.describe(), objective.value(traj)
    figs = {
        "target_under_u_star.png": plotting.target_response_figure(
            t, j_traj[0], j_traj[1:], name, u_star
        )
    }
    if system.n_inputs >= 2:
        opt = verified.optimum
        grid = opt.grid_u
        if system.n_inputs > 2:  # slice through u* over the first two inputs
            grid = np.column_stack([grid[:, :2], np.tile(u_star[2:], (len(grid), 1))])
        true_j = np.where(opt.grid_ok, objective.value(opt.grid_x), np.nan)
        pred_j = objective.value(programmed.ss_map.numpy(grid))
        if programmed.robust is not None:  # the members' mean and spread, with their u*
            J = np.asarray(objective.value(programmed.ss_map.ensemble.numpy(grid)), float)
            figs["ensemble_landscape.png"] = plotting.ensemble_landscape_figure(
                grid,
                J.mean(0),
                J.std(0),
                programmed.robust.member_u_star,
                u_star,
                opt.u,
                system.input_names,
                name,
            )
        figs["steady_state_landscape.png"] = plotting.landscape_figure(
            grid, true_j, pred_j, u_star, opt.u, system.input_names, name, u_train
        )
    return figs
