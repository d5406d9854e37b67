"""One job end to end: simulate -> fit -> evaluate -> program u* -> verify on the true ODE,
with everything logged to MLflow. Orchestration only; the numerics live in their modules."""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import matplotlib.pyplot as plt
import mlflow
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from ssprog import plotting, resume
from ssprog.config.validate import Validated, validate
from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.data.trajectories import Standardizer, split_trajectories
from ssprog.evaluation import (
    coverage_report,
    multistep_report,
    outside_input_hull,
    relative_errors,
)
from ssprog.models.serialize import save_model
from ssprog.optimum_cache import shared_true_optimum
from ssprog.programming.conservation import ClassSteadyStateMap
from ssprog.programming.solve import solve_program
from ssprog.programming.steady_state import SteadyStateMap
from ssprog.simulate import rk4
from ssprog.tracking import (
    ensure_experiment,
    job_params,
    resolve_tracking_uri,
    tracked_run,
)
from ssprog.verification import (
    NoSteadyState,
    steady_state_or_raise,
    true_steady_state,
)

log = logging.getLogger("ssprog")
_DEFAULT_THREADS = torch.get_num_threads()  # restored for jobs with torch_threads=null


def reset_global_state(seed: int, threads: int | None) -> None:
    """Per-job reset, needed when a launcher reuses worker processes."""
    L.seed_everything(seed, workers=True, verbose=False)
    torch.set_num_threads(threads or _DEFAULT_THREADS)  # no leak from the previous job
    while mlflow.active_run() is not None:
        mlflow.end_run("KILLED")


def _log_fig(fig, name: str, outdir: Path) -> None:
    path = outdir / "figures" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    mlflow.log_artifact(str(path), artifact_path="figures")


def _metric_history(uri: str, run_id: str, names: list[str]) -> dict[str, list[tuple[int, float]]]:
    client = mlflow.MlflowClient(uri)
    return {n: [(m.step, m.value) for m in client.get_metric_history(run_id, n)] for n in names}


def run_job(
    cfg: DictConfig, tags: Mapping[str, str] | None = None, callbacks: Sequence[L.Callback] = ()
) -> float:
    """Run one configured job; returns the test multi-step error (for sweeps).

    ``tags`` go on the run (sweeps: the job's overrides); ``callbacks`` join the Lightning
    Trainer's (search: pruning)."""
    v = validate(cfg)
    reset_global_state(cfg.seed, cfg.torch_threads)
    uri = resolve_tracking_uri(cfg.tracking.tracking_uri)
    exp_id = ensure_experiment(uri, cfg.tracking.experiment_name, cfg.tracking.artifact_location)
    mlflow.set_tracking_uri(uri)
    params = job_params(cfg)
    with tempfile.TemporaryDirectory(prefix="ssprog-") as tmp:
        out = Path(tmp)
        point = _resume_point(cfg, uri, params, out) if cfg.get("resume") else None
        with tracked_run(
            exp_id,
            run_name=cfg.tracking.run_name,
            run_id=point.run_id if point else None,
            parent_run_id=cfg.tracking.get("parent_run_id"),
            tags=tags,
        ) as run:
            if point is None:
                mlflow.log_params(params)
                mlflow.log_text(OmegaConf.to_yaml(cfg, resolve=True), "config.yaml")
            else:  # same run: params stay, allowed changes are named in the tag
                mlflow.set_tag("resumed_from", point.describe())
                mlflow.log_text(OmegaConf.to_yaml(cfg, resolve=True), "config_resume.yaml")
            return _run_stages(
                cfg,
                v,
                uri,
                run.info.run_id,
                out,
                callbacks,
                resume_from=point.checkpoint if point else None,
            )


def _resume_point(
    cfg: DictConfig, uri: str, params: Mapping[str, str], out: Path
) -> resume.ResumePoint:
    """The checked checkpoint to continue from; errors come before the run is reopened."""
    point = resume.fetch(uri, cfg.resume, params, out / "resume")
    resume.check_matches(point, instantiate(cfg.model, _convert_="all"))
    return point


def _run_stages(
    cfg: DictConfig,
    v: Validated,
    uri: str,
    run_id: str,
    out: Path,
    callbacks: Sequence[L.Callback] = (),
    resume_from: Path | None = None,
) -> float:
    system, objective = v.system, v.objective
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    # 0. the paper's premise, checked before any training: the true system settles from x0
    vc = cfg.program.verify
    try:
        steady_state_or_raise(
            system,
            (system.input_low + system.input_high) / 2,
            system.x0,
            tol=vc.tol,
            max_time=vc.max_time,
        )
    except NoSteadyState as err:
        mlflow.log_dict(
            {
                "target": objective.describe(),
                "status": "no steady state reached",
                "reason": str(err),
            },
            "programming.json",
        )
        mlflow.set_tag("program_status", "no steady state reached")
        raise

    # 1. data
    data = instantiate(cfg.dataset.generator, system=system, seed=cfg.seed, _convert_="all")
    split = split_trajectories(
        data.n_trajectories, cfg.dataset.n_val, cfg.dataset.n_test, seed=cfg.seed
    )
    train, val, test = (data.subset(i) for i in (split.train, split.val, split.test))
    x_scaler, u_scaler = Standardizer.fit(train.X), Standardizer.fit(train.U)
    mlflow.log_dict(
        {"train": split.train.tolist(), "val": split.val.tolist(), "test": split.test.tolist()},
        "split.json",
    )
    timings["time_data_s"] = time.perf_counter() - t0

    # 2. fit
    t1 = time.perf_counter()
    model_kwargs = {
        k: val for k, val in OmegaConf.to_container(cfg.model).items() if not k.startswith("_")
    }
    estimator = instantiate(cfg.model, _convert_="all")
    if hasattr(estimator, "fit_observables"):  # deepDMD's fixed dictionaries, if any
        estimator.fit_observables(
            x_scaler.transform(train.X), u_scaler.transform(train.U), x_scaler, u_scaler
        )
    if getattr(estimator, "conserve", False):  # the totals, on the scaled state
        estimator.set_conserved(system.conservation_laws() * x_scaler.std)
    if getattr(estimator, "rest_weight", 0) > 0:  # steady states seen in the training data
        x_rest, u_rest = train.rest_states(estimator.rest_tol)
        estimator.set_rest_states(x_scaler.transform(x_rest), u_scaler.transform(u_rest))
        mlflow.log_metric("n_rest_trajectories", len(x_rest))
    if isinstance(estimator, torch.nn.Module) and hasattr(estimator, "loss"):
        from lightning.pytorch.loggers import MLFlowLogger

        from ssprog.training.fit import fit_deepdmd

        dm = TrajectoryDataModule(
            train,
            val,
            test,
            x_scaler,
            u_scaler,
            window=getattr(estimator, "horizon", 1),
            batch_size=cfg.dataset.batch_size,
            seed=cfg.seed,
        )
        logger = MLFlowLogger(
            experiment_name=cfg.tracking.experiment_name, tracking_uri=uri, run_id=run_id
        )
        optimizer = instantiate(cfg.optimizer)
        scheduler = instantiate(cfg.scheduler) if cfg.scheduler is not None else None
        every = cfg.tracking.checkpoint_every_n_epochs  # 0: only in the finally below
        upload = (lambda p: mlflow.log_artifact(str(p), "checkpoints")) if every else None
        try:
            fit_info = fit_deepdmd(
                estimator,
                dm,
                optimizer,
                scheduler,
                cfg.trainer,
                ckpt_dir=out / "checkpoints",
                logger=logger,
                resume_from=resume_from,
                extra_callbacks=callbacks,
                upload_checkpoint=upload,
                upload_every=every,
            )
        finally:  # also when interrupted or diverged: the last checkpoint is kept
            if (out / "checkpoints").is_dir():
                mlflow.log_artifacts(str(out / "checkpoints"), artifact_path="checkpoints")
        hist = _metric_history(uri, run_id, ["train_loss", "val_multistep_rel_err"])
        _log_fig(plotting.training_curves_figure(hist), "training_curves.png", out)
    else:
        fit_info = estimator.fit(train, x_scaler, u_scaler)
    model = estimator.to_koopman(x_scaler, u_scaler)
    timings["time_fit_s"] = time.perf_counter() - t1
    mlflow.log_metrics(
        {
            k: float(val)
            for k, val in fit_info.items()
            if isinstance(val, (int, float, bool)) and not isinstance(val, str)
        }
    )
    model_path = out / "model" / "koopman.pt"
    model_path.parent.mkdir(parents=True, exist_ok=True)
    save_model(
        estimator,
        x_scaler,
        u_scaler,
        model_path,
        model_kwargs,
        system.state_names,
        system.input_names,
    )
    mlflow.log_artifact(str(model_path), artifact_path="model")
    if cfg.tracking.log_model:
        _log_pyfunc(model_path, model, system)

    # 3. multi-step evaluation
    metrics, pred = multistep_report(model, test, x_scaler.std, prefix="test")
    val_metrics, _ = multistep_report(model, val, x_scaler.std, prefix="val_final")
    metrics.update({k: val for k, val in val_metrics.items() if k == "val_final_multistep_rel_err"})
    mlflow.log_metrics(metrics)
    tgrid = np.arange(test.X.shape[1]) * system.dt
    errs = relative_errors(pred, test.X)
    for label, k in (
        ("median", int(np.argsort(errs)[len(errs) // 2])),
        ("worst", int(np.argmax(errs))),
    ):
        _log_fig(
            plotting.prediction_figure(
                tgrid,
                test.X[k],
                pred[k],
                system.state_names,
                f"{label}-error test trajectory {k}: relative error {errs[k]:.2%} "
                f"(mean over test: {errs.mean():.2%})",
            ),
            "prediction_vs_truth.png" if label == "median" else "prediction_worst.png",
            out,
        )
    coverage, outside = coverage_report(train.U, test.U, errs)
    mlflow.log_metrics(coverage)
    u_train = train.U.mean(1)  # one (mean) input per trajectory, for the figures
    _log_fig(
        plotting.error_by_input_figure(
            test.U.mean(1), errs, outside, u_train, val.U.mean(1), system.input_names
        ),
        "error_by_input.png",
        out,
    )
    _log_fig(plotting.eigenvalue_figure(model.eigenvalues()), "eigenvalues.png", out)

    # 4. steady-state program
    t2 = time.perf_counter()
    result: dict[str, Any] = {
        "target": objective.describe(),
        "sense": objective.sense,
        "status": "started",
    }
    try:
        C = system.conservation_laws()  # conserved totals: solve on the class of x0
        ss_map = (
            ClassSteadyStateMap(model, C, system.x0)
            if C is not None
            else SteadyStateMap(
                model, newton_tol=cfg.program.newton_tol, newton_maxiter=cfg.program.newton_maxiter
            )
        )
        facts = ss_map.check_assumptions(cfg.program.max_spectral_radius)
        mlflow.log_metrics({f"Kx_{k}": val for k, val in facts.items()})
        prog = solve_program(
            ss_map,
            objective,
            system.input_bounds,
            constraints=ss_map.constraints(cfg.program.stability_margin),
            n_grid=cfg.program.n_grid,
            n_best=cfg.program.n_best,
        )
    except Exception as err:
        result.update(status="refused", reason=str(err))
        mlflow.log_dict(result, "programming.json")
        mlflow.set_tag("program_status", "refused")
        raise
    timings["time_program_s"] = time.perf_counter() - t2
    u_star = prog.u_star
    solution = ss_map.solution_report(u_star, cfg.program.stability_margin)
    for start in prog.starts:  # consistency check of every solution
        start["relift_gap"] = (
            ss_map.relift_gap(torch.as_tensor(start["u"]))
            if start["u"] is not None and start["feasible"]
            else None
        )
    solution["u_star_outside_training_hull"] = float(  # the program extrapolated in u
        outside_input_hull(train.U, u_star[None, None])[0]
    )
    mlflow.log_metrics(solution)
    result.update(
        u_star=u_star.tolist(),
        predicted_steady_state=prog.x_pred.tolist(),
        predicted_objective=prog.j_pred,
        active_bounds=prog.active_bounds,
        at_vertex=prog.at_vertex,
        **solution,
        starts=prog.starts,
    )
    if model.info.get("note"):  # e.g. DMDc: steady state affine in u, u* expected at a vertex
        result["model_note"] = (
            f"{model.info['note']}; here u* = {u_star.tolist()} is "
            f"{'a' if prog.at_vertex else 'NOT a'} vertex"
        )
        mlflow.set_tag("model_note", result["model_note"])

    # 5. verification on the true ODE
    t3 = time.perf_counter()
    vc = cfg.program.verify
    x0 = system.x0
    try:
        x_true_star = steady_state_or_raise(system, u_star, x0, tol=vc.tol, max_time=vc.max_time)
        opt, cached = shared_true_optimum(cfg, system, objective)  # once per process
    except NoSteadyState as err:
        result.update(status="no steady state reached", reason=str(err))
        mlflow.log_dict(result, "programming.json")
        mlflow.set_tag("program_status", "no steady state reached")
        raise
    j_star = float(objective.value(x_true_star))
    regret = objective.regret(opt.value, j_star)
    rng = np.random.default_rng(cfg.seed + 1)
    u_rand = rng.uniform(system.input_low, system.input_high, size=(vc.n_random, system.n_inputs))
    rand = true_steady_state(system, u_rand, x0, tol=vc.tol, max_time=vc.max_time)
    pred_rand = ss_map.numpy(u_rand)
    ok = rand.reached & rand.physical
    rand_err = np.linalg.norm(pred_rand - rand.x, axis=1) / np.maximum(
        np.linalg.norm(rand.x, axis=1), 1e-12
    )
    timings["time_verify_s"] = time.perf_counter() - t3
    ss_err = float(
        np.linalg.norm(prog.x_pred - x_true_star) / max(np.linalg.norm(x_true_star), 1e-12)
    )
    result.update(
        status="ok",
        true_steady_state_at_u_star=x_true_star.tolist(),
        true_objective_at_u_star=j_star,
        true_optimum_u=opt.u.tolist(),
        true_optimum_steady_state=opt.x.tolist(),
        true_optimum_value=opt.value,
        regret=regret,
        steady_state_rel_err_at_u_star=ss_err,
        random_inputs=[
            {
                "u": u.tolist(),
                "predicted": p.tolist(),
                "true": t.tolist(),
                "reached": bool(r),
                "rel_err": float(e),
            }
            for u, p, t, r, e in zip(u_rand, pred_rand, rand.x, ok, rand_err, strict=True)
        ],
        x0=x0.tolist(),
    )
    mlflow.log_dict(result, "programming.json")
    final = {
        "regret": regret,
        "true_objective_at_u_star": j_star,
        "true_optimum_value": opt.value,
        "predicted_objective": prog.j_pred,
        "steady_state_rel_err_at_u_star": ss_err,
        "random_inputs_ss_rel_err": float(rand_err[ok].mean()) if ok.any() else float("nan"),
        **{f"u_star_{j}": float(u) for j, u in enumerate(u_star)},
        **timings,
        "time_total_s": time.perf_counter() - t0,
    }
    mlflow.log_metrics(final)
    mlflow.set_tags(
        {
            "program_status": "ok",
            "u_star_at_vertex": str(prog.at_vertex),
            "true_optimum": "from this process's cache" if cached else "computed",
        }
    )
    _figures_after_program(
        system, objective, model, ss_map, opt, u_star, u_rand, x0, vc, out, u_train
    )
    log.info(
        "test error %.4f | u* %s | regret %.3g",
        metrics["test_multistep_rel_err"],
        np.round(u_star, 4).tolist(),
        regret,
    )
    return float(metrics["test_multistep_rel_err"])


def _figures_after_program(
    system, objective, model, ss_map, opt, u_star, u_rand, x0, vc, out: Path, u_train: np.ndarray
) -> None:
    """Paper Fig. 2 and the steady-state landscapes (with the training inputs)."""
    n_fig = max(int(np.ceil(min(vc.max_time, 60.0) / system.dt)), 10)
    traj = rk4(
        system,
        np.broadcast_to(x0, (len(u_rand) + 1, system.n_states)),
        np.vstack([u_star, u_rand]),
        n_fig,
    )
    t = np.arange(n_fig + 1) * system.dt
    name = objective.describe()
    j_traj = objective.value(traj)
    _log_fig(
        plotting.target_response_figure(t, j_traj[0], j_traj[1:], name, u_star),
        "target_under_u_star.png",
        out,
    )
    if system.n_inputs >= 2:
        grid = opt.grid_u
        if system.n_inputs > 2:  # slice through u* over the first two inputs
            grid = np.column_stack([grid[:, :2], np.tile(u_star[2:], (len(grid), 1))])
        true_j = np.where(opt.grid_ok, objective.value(opt.grid_x), np.nan)
        pred_j = objective.value(ss_map.numpy(grid))
        _log_fig(
            plotting.landscape_figure(
                grid, true_j, pred_j, u_star, opt.u, system.input_names, name, u_train
            ),
            "steady_state_landscape.png",
            out,
        )


def _log_pyfunc(model_path: Path, model, system) -> None:
    """Log the model as an MLflow pyfunc (models from code) with an input/params signature."""
    import pandas as pd
    from mlflow.models import infer_signature

    from ssprog import mlflow_model

    u_mid = (system.input_low + system.input_high) / 2
    example = pd.DataFrame(
        [[*system.x0, *u_mid]], columns=[*system.state_names, *system.input_names]
    )
    pred = model.predict(system.x0[None], np.repeat(u_mid[None, None], 3, axis=1))[0]
    out = pd.DataFrame(pred, columns=list(system.state_names))
    out.insert(0, "step", np.arange(len(out)))
    out.insert(0, "case", 0)
    signature = infer_signature(example, out, params={"n_steps": 99})
    mlflow.pyfunc.log_model(
        name="koopman_model",
        python_model=mlflow_model.__file__,
        signature=signature,
        input_example=example,
        artifacts={"model": str(model_path)},
        pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", "ssprog"],
    )
