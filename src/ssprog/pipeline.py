"""One job as a sequence of stages: validate -> data -> fit -> evaluate -> program u* ->
verify on the true ODE -> figures, every result handed to the run's `RunRecorder`.
Orchestration only: the numerics live in `ssprog.stages` and below, MLflow in the recorder."""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from ssprog import figures, resume
from ssprog.config.validate import Validated, estimator_node, validate
from ssprog.config.values import check_values
from ssprog.models.contract import Estimator, TrainingSetup
from ssprog.models.koopman import KoopmanModel
from ssprog.optimum_cache import verify_job
from ssprog.programming.spec import ProgramSpec
from ssprog.recorder import RunRecorder
from ssprog.seeding import seed_everything
from ssprog.stages.data import PreparedData, prepare_data
from ssprog.stages.ensemble import (
    Trust,
    bootstrap,
    calibration,
    evaluate_ensemble,
    fit_batched,
    member_maps,
    member_regrets,
    program_ensemble,
    u_star_trust,
    why_not_batched,
)
from ssprog.stages.evaluate import Evaluation, evaluate_model
from ssprog.stages.fit import Fitted, fit_model
from ssprog.stages.program import Programmed, ProgramSettings, program_model
from ssprog.stages.sweep_input import sweep_input
from ssprog.stages.verify import Verified, VerifySettings, check_premise, output_report
from ssprog.systems.base import System
from ssprog.tracking import (
    ensure_experiment,
    job_params,
    lightning_logger,
    reset_global_state,
    resolve_tracking_uri,
    unique_run_name,
)
from ssprog.verification import NoSteadyState

if TYPE_CHECKING:
    import lightning as L

    from ssprog.sweeps.reuse import ModelCache

log = logging.getLogger("ssprog")
NO_STEADY_STATE = "no steady state reached"


def run_job(
    cfg: DictConfig,
    tags: Mapping[str, str] | None = None,
    callbacks: Sequence[L.Callback] = (),
    prepared: PreparedData | None = None,
    reuse: ModelCache | None = None,
) -> float:
    """Run one configured job; returns the test multi-step error (for sweeps).

    ``tags`` go on the run (sweeps: the job's overrides); ``callbacks`` join the Lightning
    Trainer's (search: pruning); ``prepared`` replaces the data stage (``ssprog-loop``: the
    data of a round); ``reuse`` (sweeps over objectives) shares one fit among the jobs with
    the same training config."""
    check_values(cfg)  # a bad seed or thread count is named before it is used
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
        name = (
            cfg.tracking.run_name
            or (tags or {}).get("mlflow.runName")  # sweep children
            or unique_run_name(uri, exp_id, job_name(cfg, v))
        )
        with RunRecorder.open(uri, exp_id, cfg, params, out, point, tags, name) as rec:
            resume_from = point.checkpoint if point else None
            return _run_stages(cfg, v, rec, callbacks, resume_from, prepared, reuse)


def job_name(cfg: DictConfig, v: Validated) -> str:
    """A run name a person can tell apart: ``<system>-<model>-<sense>-<target>-s<seed>``
    (e.g. ``iffl-deepkoopman-max-x3-s0``; mixed form and ensemble size where set)."""
    model = type(v.estimator).__name__.lower()
    mixed = cfg.model.get("mixed", "none")
    model += f"-{mixed}" if mixed not in (None, "none") else ""
    model += f"-x{v.members}" if v.members > 1 else ""
    p = cfg.program
    target = {"ratio": f"{p.target}over{p.denominator}", "target_point": "point"}.get(
        p.objective, str(p.target)
    )
    return f"{v.system.name}-{model}-{p.sense}-{target}-s{cfg.seed}"


def _run_stages(
    cfg: DictConfig,
    v: Validated,
    rec: RunRecorder,
    callbacks: Sequence[L.Callback],
    resume_from: Path | None,
    prepared: PreparedData | None = None,
    reuse: ModelCache | None = None,
) -> float:
    system, objective = v.system, v.objective
    vs = VerifySettings.from_mapping(cfg.program.verify)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    _premise(v, vs, rec)
    rec.programming(objective, system.x0)  # "started", until it ends
    data = prepared
    if data is None:
        d = cfg.dataset
        noise = (d.get("noise", 0.0), d.get("noise_kind", "relative"))
        data = prepare_data(v.data_source, system, d.n_val, d.n_test, cfg.seed, *noise)
    rec.split(data)
    times["time_data_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    kwargs = {
        k: x
        for k, x in OmegaConf.to_container(estimator_node(cfg.model)).items()
        if not k.startswith("_")
    }
    if reuse is None or resume_from is not None:
        members = _fit_members(cfg, v, data, rec, callbacks, resume_from)
    else:
        members = _fit_or_reuse(cfg, v, data, rec, callbacks, reuse, kwargs)
    times["time_fit_s"] = time.perf_counter() - t1
    for k, fitted in enumerate(members):
        rec.model(fitted, data, kwargs, system, cfg.tracking.log_model and k == 0, member=k)
    models = [f.model for f in members]
    kept = None  # the members the program will use: all but with program.refused_members=drop
    if len(models) > 1 and cfg.program.get("refused_members", "fail") == "drop":
        kept = member_maps(models, system, ProgramSettings.from_mapping(cfg.program, cfg.seed))[1]
    ev = _evaluate(system, models, data, rec, kept)
    t2 = time.perf_counter()
    programmed = _program(cfg, v, [f.model for f in members], data, rec)
    times["time_program_s"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    verified = _verify(cfg, v, programmed, vs, rec)
    times["time_verify_s"] = time.perf_counter() - t3
    outputs = output_report(system, programmed, verified)
    rec.programming(objective, system.x0, programmed, verified, outputs=outputs)
    if outputs:  # the reported outputs on the true system at u*, as metrics too
        rec.metrics({f"true_{k}_at_u_star": v for k, v in outputs["true_at_u_star"].items()})
    rec.verified(verified, programmed, {**times, "time_total_s": time.perf_counter() - t0})
    trust = _trust(cfg, v, programmed, verified, vs, rec)
    if rec.draw:
        rec.figures(
            figures.program_figures(
                system, objective, programmed, verified, vs, data.train.U.mean(1)
            )
        )
    sweep = None
    if v.sweep is not None:
        t4 = time.perf_counter()
        sweep = _sweep(cfg, v, [f.model for f in members], data, vs)
        fig = {}
        if rec.draw:
            fig = figures.sweep_input_figures(system, objective, sweep, v.sweep[0], v.spec)
        rec.sweep_input(sweep, fig, time.perf_counter() - t4)
    rec.summary(ev.test_error, programmed, verified, trust, sweep)
    return ev.test_error


def _sweep(
    cfg: DictConfig,
    v: Validated,
    models: list[KoopmanModel],
    data: PreparedData,
    settings: VerifySettings,
) -> pd.DataFrame:
    """``program.sweep_input``: the job's program (the robust one for an ensemble) at each
    value of the swept input, against the true best there (`ssprog.stages.sweep_input`)."""
    ps, p = ProgramSettings.from_mapping(cfg.program, cfg.seed), cfg.program
    index, values = v.sweep
    log.info(
        "sweep: %s over %d values, the other inputs programmed at each",
        v.system.input_names[index],
        len(values),
    )

    def program_at(spec: ProgramSpec) -> Programmed:
        if len(models) == 1:
            return program_model(models[0], v.system, v.objective, ps, spec=spec)
        return program_ensemble(
            models, v.system, v.objective, ps, p.robust, p.kappa, data.train.U, spec=spec
        )

    return sweep_input(v.system, v.objective, v.spec, index, values, program_at, settings)


def _premise(v: Validated, settings: VerifySettings, rec: RunRecorder) -> None:
    """The paper's premise, checked before any training: the true system settles from x0."""
    try:
        check_premise(v.system, settings)
    except NoSteadyState as err:
        rec.programming(
            v.objective,
            v.system.x0,
            status=NO_STEADY_STATE,
            reason=str(err),
            premise=True,
            status_tag=NO_STEADY_STATE,
        )
        raise


def _evaluate(
    system: System,
    models: list[KoopmanModel],
    data: PreparedData,
    rec: RunRecorder,
    kept: list[int] | None = None,
) -> Evaluation:
    """The evaluation stage: one model, or the mean prediction of the ensemble's members
    ``kept`` (all by default) and every member's test error."""
    if len(models) == 1:
        ev = evaluate_model(models[0], data)
    else:
        ev, errors = evaluate_ensemble(models, data, kept)
        rec.metrics({f"member{k}_test_multistep_rel_err": e for k, e in enumerate(errors)})
    rec.metrics(ev.metrics)
    rec.metrics(ev.coverage)
    if rec.draw:
        rec.figures(figures.evaluation_figures(system, data, ev, models[0]))
    return ev


def _program(
    cfg: DictConfig,
    v: Validated,
    models: list[KoopmanModel],
    data: PreparedData,
    rec: RunRecorder,
) -> Programmed:
    """The program stage (robust over the members of an ensemble); a refused model is
    recorded as such."""
    settings, p = ProgramSettings.from_mapping(cfg.program, cfg.seed), cfg.program
    try:
        if len(models) == 1:
            programmed = program_model(
                models[0],
                v.system,
                v.objective,
                settings,
                data.train.U,
                on_metrics=rec.metrics,
                spec=v.spec,
            )
        else:
            programmed = program_ensemble(
                models,
                v.system,
                v.objective,
                settings,
                p.robust,
                p.kappa,
                data.train.U,
                on_metrics=rec.metrics,
                spec=v.spec,
            )
    except Exception as err:
        rec.programming(
            v.objective, v.system.x0, status="refused", reason=str(err), status_tag="refused"
        )
        raise
    programmed.plausibility = v.system.plausibility(programmed.result.x_pred)
    rec.programming(v.objective, v.system.x0, programmed)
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
        return verify_job(cfg, system, objective, programmed, settings, v.spec)
    except NoSteadyState as err:
        rec.programming(
            objective,
            system.x0,
            programmed,
            status=NO_STEADY_STATE,
            reason=str(err),
            status_tag=NO_STEADY_STATE,
        )
        raise


def _trust(
    cfg: DictConfig,
    v: Validated,
    programmed: Programmed,
    verified: Verified,
    settings: VerifySettings,
    rec: RunRecorder,
) -> Trust:
    """How far u* can be trusted; for ensembles also the calibration of the members' interval
    and every member's own u* on the true system."""
    trust = u_star_trust(programmed, cfg.program.trust_width, cfg.program.trust_agree)
    extra: dict[str, float] = {}
    if programmed.robust is not None:
        extra["calibration_interval_coverage"] = calibration(programmed, verified, v.objective)
        regrets = member_regrets(
            v.system, v.objective, programmed.robust, verified.optimum, settings
        )
        kept = programmed.robust.members or range(len(regrets))  # indices among the trained
        extra.update({f"member{k}_regret": r for k, r in zip(kept, regrets, strict=True)})
        extra["median_member_regret"] = float(np.nanmedian(regrets))
    rec.trust(trust, extra)
    return trust


def _fit_members(
    cfg: DictConfig,
    v: Validated,
    data: PreparedData,
    rec: RunRecorder,
    callbacks: Sequence[L.Callback],
    resume_from: Path | None,
) -> list[Fitted]:
    """The job's own model, and for an ensemble the other members (seeds seed + k; with
    ``model.bootstrap`` every member on its own resample of the training trajectories):
    trained as one grouped model where `why_not_batched` finds no reason against it and
    ``model.ensemble_training=batched``, else one after another (tag ``ensemble_training``).
    One deepDMD model with ``trainer.loop=plain`` trains in that grouped loop (K = 1)."""
    part = (lambda k: bootstrap(data, cfg.seed + k)) if v.bootstrap else (lambda k: data)
    if v.members == 1 and cfg.trainer.get("loop", "lightning") == "plain":
        why = why_not_batched(v.estimator)
        if callbacks and why is None:
            why = "Lightning callbacks (a search's pruning) need a Trainer"
        if why is None:
            return _fit_batched(cfg, v, [part(0)], rec)
        log.info("trainer.loop=plain: trained by Lightning (%s)", why)
    if v.members > 1:
        why = why_not_batched(v.estimator)
        if cfg.model.get("ensemble_training", "batched") != "batched":
            why = "model.ensemble_training=sequential"
        elif callbacks and why is None:
            why = "Lightning callbacks (a search's pruning) need one Trainer per member"
        rec.tags({"ensemble_training": "batched" if why is None else f"sequential ({why})"})
        if why is None:
            return _fit_batched(cfg, v, [part(k) for k in range(v.members)], rec)
    members = [_fit(cfg, v, v.estimator, part(0), rec, callbacks, resume_from, 0)]
    for k in range(1, v.members):
        seed_everything(cfg.seed + k)  # its initial weights
        members.append(_fit(cfg, v, v.new_estimator(), part(k), rec, (), None, k))
    return members


def _fit_batched(
    cfg: DictConfig, v: Validated, datas: list[PreparedData], rec: RunRecorder
) -> list[Fitted]:
    """An ensemble's members trained as one grouped model (`ssprog.stages.ensemble.fit_batched`):
    member k built after seeding with seed + k and drawing its batches from seed + k, as in the
    sequential fits; member 0's curves go to the run as the single fit's do, the others' as
    ``member<k>_*``; every member's checkpoints are logged."""
    estimators = [v.estimator]
    for k in range(1, v.members):
        seed_everything(cfg.seed + k)  # its initial weights
        estimators.append(v.new_estimator())
    setup = TrainingSetup(
        optimizer=v.optimizer,
        scheduler=v.scheduler,
        trainer=cfg.trainer,
        batch_size=cfg.dataset.batch_size,
        seed=cfg.seed,
        ckpt_dir=rec.checkpoint_dir,
    )
    dirs = [rec.checkpoint_dir] + [rec.checkpoint_dir / f"member{k}" for k in range(1, v.members)]
    hooks = [rec.metrics] + [rec.member_metrics(k) for k in range(1, v.members)]
    try:
        members = fit_batched(
            estimators,
            datas,
            v.system,
            setup,
            [cfg.seed + k for k in range(v.members)],
            dirs,
            hooks,
            on_epoch=rec.epoch_metrics,
        )
    finally:  # also when interrupted or diverged: the members' last checkpoints are kept
        for k in range(v.members):
            rec.checkpoints(k)
    rec.training_curves()
    return members


def _fit_or_reuse(
    cfg: DictConfig,
    v: Validated,
    data: PreparedData,
    rec: RunRecorder,
    callbacks: Sequence[L.Callback],
    reuse: ModelCache,
    kwargs: Mapping[str, Any],
) -> list[Fitted]:
    """The fit stage of a sweep job: the models of an earlier job with the same training
    config (its fit's metrics logged here too, tag ``model_reused_from``), else trained here
    and stored for the later ones; jobs with the same key wait while one trains."""
    from ssprog.sweeps import tags as T
    from ssprog.sweeps.reuse import KEY_TAG

    with reuse.entry(cfg) as entry:
        rec.tags({KEY_TAG: entry.key})
        if not entry.found:
            members = _fit_members(cfg, v, data, rec, callbacks, None)
            entry.store(members, kwargs, v.system, rec.uri, rec.run_id)
            return members
        members, trained_by = entry.load(rec.uri, rec.run_id)
    rec.tags({T.REUSED: trained_by})
    log.info("model reused from run %s (same training config)", trained_by)
    if v.estimator.iterative:
        rec.training_curves()
    return members


def _fit(
    cfg: DictConfig,
    v: Validated,
    estimator: Estimator,
    data: PreparedData,
    rec: RunRecorder,
    callbacks: Sequence[L.Callback],
    resume_from: Path | None,
    member: int = 0,
) -> Fitted:
    """The fit stage with the run's hooks: metrics, Lightning logger, checkpoint uploads (the
    job's own model, member 0; other members train without a logger, into their own folder)."""
    every = cfg.tracking.checkpoint_every_n_epochs if member == 0 else 0
    ckpt = rec.checkpoint_dir if member == 0 else rec.checkpoint_dir / f"member{member}"
    setup = TrainingSetup(
        optimizer=v.optimizer,
        scheduler=v.scheduler,
        trainer=cfg.trainer,
        batch_size=cfg.dataset.batch_size,
        seed=cfg.seed + member,
        ckpt_dir=ckpt,
        logger=lightning_logger(cfg.tracking.experiment_name, rec.uri, rec.run_id)
        if estimator.iterative and member == 0
        else None,
        resume_from=resume_from,
        callbacks=callbacks,
        upload_checkpoint=rec.upload_checkpoint if every else None,
        upload_every=every,
    )
    hook = rec.metrics if member == 0 else rec.member_metrics(member)
    try:
        fitted = fit_model(estimator, data, v.system, setup, on_metrics=hook)
    finally:  # also when interrupted or diverged: the last checkpoint is kept
        if estimator.iterative:
            rec.checkpoints(member)
    if estimator.iterative and member == 0:
        rec.training_curves()
    return fitted
