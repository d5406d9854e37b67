"""One job as a sequence of stages: validate -> data -> fit -> evaluate -> program u* ->
verify on the true ODE -> figures, every result handed to the run's `RunRecorder`.
Orchestration only: the numerics live in `ssprog.stages` and below, MLflow in the recorder."""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning as L
import numpy as np
from omegaconf import DictConfig, OmegaConf

from ssprog import figures, resume
from ssprog.config.validate import Validated, validate
from ssprog.models.contract import TrainingSetup
from ssprog.optimum_cache import verify_job
from ssprog.recorder import RunRecorder, programming_report
from ssprog.stages.data import PreparedData, prepare_data
from ssprog.stages.evaluate import evaluate_model
from ssprog.stages.fit import Fitted, fit_model
from ssprog.stages.program import Programmed, ProgramSettings, program_model
from ssprog.stages.verify import Verified, VerifySettings, check_premise
from ssprog.tracking import (
    ensure_experiment,
    job_params,
    lightning_logger,
    reset_global_state,
    resolve_tracking_uri,
)
from ssprog.verification import NoSteadyState

log = logging.getLogger("ssprog")
NO_STEADY_STATE = "no steady state reached"


def run_job(
    cfg: DictConfig, tags: Mapping[str, str] | None = None, callbacks: Sequence[L.Callback] = ()
) -> float:
    """Run one configured job; returns the test multi-step error (for sweeps).

    ``tags`` go on the run (sweeps: the job's overrides); ``callbacks`` join the Lightning
    Trainer's (search: pruning)."""
    reset_global_state(cfg.seed, cfg.torch_threads)  # before the estimator's weights are drawn
    v = validate(cfg)
    uri = resolve_tracking_uri(cfg.tracking.tracking_uri)
    exp_id = ensure_experiment(uri, cfg.tracking.experiment_name, cfg.tracking.artifact_location)
    params = job_params(cfg)
    with tempfile.TemporaryDirectory(prefix="ssprog-") as tmp:
        out = Path(tmp)
        point = None
        if cfg.get("resume"):  # checked before the run is reopened
            point = resume.fetch(uri, cfg.resume, params, out / "resume")
            resume.check_matches(point, v.estimator)
        with RunRecorder.open(uri, exp_id, cfg, params, out, point, tags) as rec:
            return _run_stages(cfg, v, rec, callbacks, point.checkpoint if point else None)


def _run_stages(
    cfg: DictConfig,
    v: Validated,
    rec: RunRecorder,
    callbacks: Sequence[L.Callback],
    resume_from: Path | None,
) -> float:
    system, objective = v.system, v.objective
    vs = VerifySettings.from_mapping(cfg.program.verify)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    _premise(v, vs, rec)
    data = prepare_data(v.data_source, system, cfg.dataset.n_val, cfg.dataset.n_test, cfg.seed)
    rec.split(data)
    times["time_data_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    fitted = _fit(cfg, v, data, rec, callbacks, resume_from)
    times["time_fit_s"] = time.perf_counter() - t1
    model_kwargs = {
        k: x for k, x in OmegaConf.to_container(cfg.model).items() if not k.startswith("_")
    }
    rec.model(fitted, data, model_kwargs, system, cfg.tracking.log_model)
    ev = evaluate_model(fitted.model, data)
    rec.metrics(ev.metrics)
    rec.metrics(ev.coverage)
    rec.figures(figures.evaluation_figures(system, data, ev, fitted.model))
    t2 = time.perf_counter()
    programmed = _program(cfg, v, fitted, data, rec)
    times["time_program_s"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    verified = _verify(cfg, v, programmed, vs, rec)
    times["time_verify_s"] = time.perf_counter() - t3
    rec.programming(programming_report(objective, system.x0, programmed, verified))
    rec.verified(verified, programmed, {**times, "time_total_s": time.perf_counter() - t0})
    rec.figures(
        figures.program_figures(system, objective, programmed, verified, vs, data.train.U.mean(1))
    )
    log.info(
        "test error %.4f | u* %s | regret %.3g",
        ev.test_error,
        np.round(programmed.u_star, 4).tolist(),
        verified.regret,
    )
    return ev.test_error


def _premise(v: Validated, settings: VerifySettings, rec: RunRecorder) -> None:
    """The paper's premise, checked before any training: the true system settles from x0."""
    try:
        check_premise(v.system, settings)
    except NoSteadyState as err:
        report = programming_report(
            v.objective, v.system.x0, status=NO_STEADY_STATE, reason=str(err), premise=True
        )
        rec.programming(report, NO_STEADY_STATE)
        raise


def _program(
    cfg: DictConfig, v: Validated, fitted: Fitted, data: PreparedData, rec: RunRecorder
) -> Programmed:
    """The program stage; a refused model is recorded as such."""
    try:
        programmed = program_model(
            fitted.model,
            v.system,
            v.objective,
            ProgramSettings.from_mapping(cfg.program),
            data.train.U,
            on_metrics=rec.metrics,
        )
    except Exception as err:
        rec.programming(
            programming_report(v.objective, v.system.x0, status="refused", reason=str(err)),
            "refused",
        )
        raise
    rec.programming(programming_report(v.objective, v.system.x0, programmed))
    rec.programmed(programmed)
    return programmed


def _verify(
    cfg: DictConfig,
    v: Validated,
    programmed: Programmed,
    settings: VerifySettings,
    rec: RunRecorder,
) -> Verified:
    """The verification stage (the true optimum once per process); a true system that does not
    settle at u* is recorded as such, never as a regret."""
    system, objective = v.system, v.objective
    try:
        return verify_job(cfg, system, objective, programmed, settings)
    except NoSteadyState as err:
        report = programming_report(
            objective, system.x0, programmed, status=NO_STEADY_STATE, reason=str(err)
        )
        rec.programming(report, NO_STEADY_STATE)
        raise


def _fit(
    cfg: DictConfig,
    v: Validated,
    data: PreparedData,
    rec: RunRecorder,
    callbacks: Sequence[L.Callback],
    resume_from: Path | None,
) -> Fitted:
    """The fit stage with the run's hooks: metrics, Lightning logger, checkpoint uploads."""
    every = cfg.tracking.checkpoint_every_n_epochs  # 0: only in the finally below
    setup = TrainingSetup(
        optimizer=v.optimizer,
        scheduler=v.scheduler,
        trainer=cfg.trainer,
        batch_size=cfg.dataset.batch_size,
        seed=cfg.seed,
        ckpt_dir=rec.checkpoint_dir,
        logger=lightning_logger(cfg.tracking.experiment_name, rec.uri, rec.run_id)
        if v.estimator.iterative
        else None,
        resume_from=resume_from,
        callbacks=callbacks,
        upload_checkpoint=rec.upload_checkpoint if every else None,
        upload_every=every,
    )
    try:
        fitted = fit_model(v.estimator, data, v.system, setup, on_metrics=rec.metrics)
    finally:  # also when interrupted or diverged: the last checkpoint is kept
        if v.estimator.iterative:
            rec.checkpoints()
    if v.estimator.iterative:
        rec.training_curves()
    return fitted
