"""``ssprog-search search=NAME [job overrides]``: an Optuna study over job overrides.

The search space is declared in ``conf/search/NAME.yaml`` (`SearchConfig`). Each trial is one
``run_job`` nested as a child of the study's MLflow parent run; its objective is a metric the
job logged (default: the final validation multi-step error). The study lives in an RDB storage
(default sqlite:///<cwd>/optuna.db), so rerunning the same command resumes it: finished trials
count towards ``n_trials``, trials cut by Ctrl-C / SIGTERM are run again, stale ones (killed
without notice) are failed by the heartbeat and retried. Bad trials are pruned from the
per-epoch validation error through Optuna's Lightning callback.

Several workers (processes, machines) running the same command share the study: a new trial is
asked only while finished + running + queued trials are fewer than ``n_trials`` (`SharedStudy`),
the sampler is seeded per trial with seed + trial number (`TrialSeeded`), and the parent run is
created once; with a sqlite storage these steps hold a file lock beside the database."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import socket
import sys
import tempfile
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import hydra
import mlflow
import optuna
from filelock import FileLock
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf
from optuna.distributions import BaseDistribution
from optuna.samplers import BaseSampler
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.trial import FrozenTrial, TrialState

from ssprog.conf import CONF_PATH
from ssprog.config.validate import ConfigError, validate
from ssprog.quiet import quiet_third_party
from ssprog.sweeps import tags as T
from ssprog.sweeps.parent import reopen, start_parent
from ssprog.sweeps.report import report_parent
from ssprog.tracking import ensure_experiment, redact_credentials, resolve_tracking_uri

log = logging.getLogger("ssprog.search")
Compose = Callable[[list[str]], DictConfig]
DONE = (TrialState.COMPLETE, TrialState.PRUNED)
# what a new trial is counted against: finished, running (any worker's) and queued trials
BUDGET = (*DONE, TrialState.RUNNING, TrialState.WAITING)


class StudyFull(Exception):
    """No new trial: ``n_trials`` are finished, running or queued (over all workers)."""


class SharedStudy(optuna.Study):
    """A study shared by workers: `ask` creates a new trial only while the trials in `BUDGET`
    are fewer than ``n_trials`` (a queued trial is always run), counted and created under
    ``lock`` so that two workers cannot both take the last place."""

    def __init__(
        self,
        study_name: str,
        storage: RDBStorage,
        sampler: BaseSampler,
        pruner: optuna.pruners.BasePruner,
        n_trials: int,
        lock: contextlib.AbstractContextManager,
    ) -> None:
        super().__init__(study_name, storage, sampler=sampler, pruner=pruner)
        self.n_trials, self._lock = n_trials, lock

    def ask(self, fixed_distributions: dict[str, BaseDistribution] | None = None) -> optuna.Trial:
        with self._lock:
            counted = self.get_trials(deepcopy=False, states=BUDGET)
            queued = any(t.state == TrialState.WAITING for t in counted)
            if not queued and len(counted) >= self.n_trials:
                raise StudyFull(f"{len(counted)} of {self.n_trials} trials finished or running")
            return super().ask(fixed_distributions)


class TrialSeeded(BaseSampler):
    """The configured sampler, built afresh for each trial with ``seed + trial.number``: one
    worker draws the same sequence on every run, a resumed study does not repeat earlier draws,
    and workers sharing a study (distinct trial numbers) never draw alike."""

    def __init__(self, make: Callable[[int], BaseSampler], seed: int) -> None:
        self._make, self._seed = make, seed
        self._inner = make(seed)

    def before_trial(self, study: optuna.Study, trial: FrozenTrial) -> None:
        self._inner = self._make(self._seed + trial.number)
        self._inner.before_trial(study, trial)

    def infer_relative_search_space(
        self, study: optuna.Study, trial: FrozenTrial
    ) -> dict[str, BaseDistribution]:
        return self._inner.infer_relative_search_space(study, trial)

    def sample_relative(
        self, study: optuna.Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        return self._inner.sample_relative(study, trial, search_space)

    def sample_independent(
        self,
        study: optuna.Study,
        trial: FrozenTrial,
        param_name: str,
        param_distribution: BaseDistribution,
    ) -> Any:
        return self._inner.sample_independent(study, trial, param_name, param_distribution)

    def after_trial(
        self,
        study: optuna.Study,
        trial: FrozenTrial,
        state: TrialState,
        values: Sequence[float] | None,
    ) -> None:
        self._inner.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        self._inner.reseed_rng()


class TrialFailed(Exception):
    """A trial's job failed (e.g. no steady state); the study records it and goes on."""


class StopOnSignal:
    """Ctrl-C / SIGTERM raise KeyboardInterrupt at once; where Python drops it (it landed in a
    finalizer, e.g. during garbage collection), the study stops after the current trial."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        self.signum = signum
        raise KeyboardInterrupt(f"signal {signum}")

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            self._old = {
                s: signal.signal(s, self._handler) for s in (signal.SIGINT, signal.SIGTERM)
            }
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        if self.signum is not None:  # an Optuna callback, after every trial
            raise KeyboardInterrupt(f"signal {self.signum}: stopped after trial {trial.number}")


def suggest(trial: optuna.Trial, space: DictConfig) -> dict[str, Any]:
    """Sample one point of ``space`` ({override key: SearchParamConfig})."""
    values: dict[str, Any] = {}
    for key, p in space.items():
        where = f"search.space.{key}"
        if p.type == "categorical":
            if not p.choices:
                raise ConfigError(f"{where}.choices: a categorical needs a non-empty list")
            values[key] = trial.suggest_categorical(key, list(p.choices))
            continue
        if p.low is None or p.high is None or not p.low < p.high:
            raise ConfigError(f"{where}: needs low < high, got low={p.low}, high={p.high}")
        if p.type == "float":
            values[key] = trial.suggest_float(key, p.low, p.high, log=p.log, step=p.step)
        elif p.type == "int":
            values[key] = trial.suggest_int(
                key, int(p.low), int(p.high), log=p.log, step=int(p.step or 1)
            )
        else:
            raise ConfigError(f"{where}.type: unknown {p.type!r} (float, int, categorical)")
    return values


def _override(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value) if isinstance(value, str) and ' ' in value else value}"


def _storage(url: str) -> RDBStorage:
    """The study's storage, opened under the workers' lock: two workers creating a fresh
    sqlite file at once race on its schema (a worker fails in ``CREATE TABLE``)."""
    with warnings.catch_warnings(), _workers_lock(url):
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return RDBStorage(
            url,
            heartbeat_interval=30,
            grace_period=120,
            heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=1),
        )


def _storage_url(url: str | None) -> str:
    return url or f"sqlite:///{Path.cwd() / 'optuna.db'}"


def _workers_lock(url: str) -> contextlib.AbstractContextManager:
    """An inter-process lock beside a sqlite storage (``<db>.workers.lock``); other RDBs have
    none (two workers asking at the same instant may then add one trial too many)."""
    if url.startswith("sqlite:///"):
        db = Path(url[len("sqlite:///") :].split("?")[0]).resolve()
        return FileLock(f"{db}.workers.lock", thread_local=False)
    return contextlib.nullcontext()


def _sampler(config: dict[str, Any]) -> BaseSampler:
    """The configured sampler; one with a ``seed`` is seeded per trial (`TrialSeeded`)."""
    if "seed" not in config or config["seed"] is None:
        return instantiate(config)
    return TrialSeeded(lambda seed: instantiate({**config, "seed": seed}), int(config["seed"]))


def _parent(
    client: MlflowClient,
    exp_id: str,
    study: optuna.Study,
    search: DictConfig,
    job_overrides: list[str],
    base: DictConfig,
) -> str:
    """The study's parent run: the one recorded in the study (resume) or a new one."""
    known = study.user_attrs.get("mlflow_parent_run_id")
    if known:
        try:
            client.get_run(known)
            reopen(client, known)
            return known
        except MlflowException:
            log.warning(
                "parent run %s of study %s is not in this store; starting a new one",
                known,
                study.study_name,
            )
    space = {k: json.dumps(OmegaConf.to_container(v)) for k, v in search.space.items()}
    fixed = {k: redact_credentials(str(v)) for k, v in T.override_values(job_overrides).items()}
    run_id = start_parent(
        client,
        exp_id,
        "search",
        f"search {study.study_name}",
        {**fixed, **space},
        list(search.space),
        redact_credentials(  # e.g. a storage URL's password (search.storage)
            OmegaConf.to_yaml(
                OmegaConf.create(
                    {"search": OmegaConf.to_container(search), "job": OmegaConf.to_container(base)}
                )
            )
        ),
        tags={
            T.METRIC: search.metric,
            T.DIRECTION: search.direction,
            "optuna.study": study.study_name,
        },
    )
    study.set_user_attr("mlflow_parent_run_id", run_id)
    return run_id


def _requeue_interrupted(study: optuna.Study) -> None:
    """Run trials cut short by Ctrl-C / SIGTERM (failed trials whose job did not fail by itself)
    again, once each, with the same parameters."""
    done = set(study.user_attrs.get("requeued", []))
    trials = study.get_trials(deepcopy=False)
    retried = {RetryHeartbeatStaleTrialCallback.retried_trial_number(t) for t in trials}
    again = [
        t
        for t in trials
        if t.state == TrialState.FAIL
        and not t.user_attrs.get("job_failed")
        and t.number not in done | retried  # a stale trial the heartbeat already queued again
    ]
    for t in again:
        study.enqueue_trial(t.params, user_attrs={"retry_of": t.number})
    if again:
        study.set_user_attr("requeued", sorted(done | {t.number for t in again}))


def _objective(
    search: DictConfig,
    job_overrides: list[str],
    compose: Compose,
    parent: str,
    client: MlflowClient,
) -> Callable[[optuna.Trial], float]:
    from optuna_integration import PyTorchLightningPruningCallback

    from ssprog.pipeline import run_job

    def objective(trial: optuna.Trial) -> float:
        sampled = [_override(k, v) for k, v in suggest(trial, search.space).items()]
        overrides = [*job_overrides, *search.overrides, *sampled]
        cfg = compose(
            [
                *overrides,
                f"tracking.parent_run_id={parent}",
                f"tracking.run_name=trial-{trial.number}",
            ]
        )
        callbacks = (
            [PyTorchLightningPruningCallback(trial, monitor=search.prune_on)]
            if search.prune_on
            else []
        )
        tags = {
            T.OVERRIDES: json.dumps(sampled),
            T.TRIAL: str(trial.number),
            "optuna.study": trial.study.study_name,
        }
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        _run_trial(run_job, trial, cfg, tags, callbacks, client)
        return _trial_metric(trial, search)

    return objective


def _run_trial(
    run_job: Callable[..., Any],
    trial: optuna.Trial,
    cfg: DictConfig,
    tags: dict[str, str],
    callbacks: list,
    client: MlflowClient,
) -> None:
    """Run one trial's job, recording a prune, an interruption or a failure on the trial."""
    try:
        run_job(cfg, tags=tags, callbacks=callbacks)
    except optuna.TrialPruned:
        _mark_last_run(client, trial, "PRUNED")
        raise
    except KeyboardInterrupt:
        trial.set_user_attr("interrupted", True)
        raise
    except SystemExit as err:  # Lightning turns Ctrl-C during fit into exit(1)
        trial.set_user_attr("interrupted", True)
        _mark_last_run(client, trial, "INTERRUPTED")
        raise KeyboardInterrupt(f"interrupted during training (exit {err.code})") from err
    except (ConfigError, ConnectionError):
        raise
    except Exception as err:
        trial.set_user_attr("job_failed", f"{type(err).__name__}: {err}"[:500])
        raise TrialFailed(f"trial {trial.number}: {type(err).__name__}: {err}") from err


def _trial_metric(trial: optuna.Trial, search: DictConfig) -> float:
    """The searched metric of the trial's just-finished MLflow run (TrialFailed if missing)."""
    run = mlflow.last_active_run()
    assert run is not None and run.data.tags.get(T.TRIAL) == str(trial.number)
    trial.set_user_attr("mlflow_run_id", run.info.run_id)
    value = run.data.metrics.get(search.metric)
    if value is None or not math.isfinite(value):
        trial.set_user_attr("job_failed", f"metric {search.metric!r} not logged")
        raise TrialFailed(
            f"trial {trial.number}: metric {search.metric!r} not logged "
            f"(or not finite) in run {run.info.run_id}"
        )
    return float(value)


def _mark_last_run(client: MlflowClient, trial: optuna.Trial, state: str) -> None:
    """A trial's child run that was pruned or interrupted ends KILLED, not FAILED."""
    run = mlflow.last_active_run()
    if run is None or run.data.tags.get(T.TRIAL) != str(trial.number):
        return
    client.set_tag(run.info.run_id, "optuna.state", state)
    client.set_terminated(run.info.run_id, "KILLED")
    trial.set_user_attr("mlflow_run_id", run.info.run_id)


def run_search(search: DictConfig, job_overrides: list[str], compose: Compose) -> optuna.Study:
    """Create or resume the study and run it until ``search.n_trials`` trials are done."""
    if search.direction not in ("minimize", "maximize"):
        raise ConfigError(
            f"search.direction: must be minimize or maximize, got {search.direction!r}"
        )
    base = compose([*job_overrides, *search.overrides])
    validate(base)
    uri = resolve_tracking_uri(base.tracking.tracking_uri)
    exp_id = ensure_experiment(uri, base.tracking.experiment_name, base.tracking.artifact_location)
    client = MlflowClient(uri)
    url = _storage_url(search.storage)
    storage, lock = _storage(url), _workers_lock(url)
    optuna.create_study(
        study_name=search.study_name,
        storage=storage,
        direction=search.direction,
        load_if_exists=True,
    )
    study = SharedStudy(
        search.study_name,
        storage,
        _sampler(OmegaConf.to_container(search.sampler)),
        instantiate(search.pruner),
        search.n_trials,
        lock,
    )
    with lock:  # one parent run and one requeue, whichever worker comes first
        parent = _parent(client, exp_id, study, search, job_overrides, base)
        _requeue_interrupted(study)
    done = len(study.get_trials(deepcopy=False, states=DONE))
    log.info(
        "study %s: %d of %d trials done; parent run %s in %s",
        study.study_name,
        done,
        search.n_trials,
        parent,
        uri,
    )
    status = "FAILED"
    try:
        with StopOnSignal() as stop, contextlib.suppress(StudyFull):
            study.optimize(  # at most this worker's share; fewer when others take trials
                _objective(search, job_overrides, compose, parent, client),
                n_trials=max(search.n_trials - done, 0),
                timeout=search.timeout_s,
                catch=(TrialFailed,),
                callbacks=[stop],
                gc_after_trial=True,
            )
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        _finish(client, parent, study, status)
    return study


def _finish(client: MlflowClient, parent: str, study: optuna.Study, status: str) -> None:
    """Report over the children so far; the study's best trial as parent tags. The parent is
    ended by the last worker: while another worker's trial runs, it stays RUNNING."""
    others = False
    try:
        with tempfile.TemporaryDirectory(prefix="ssprog-report-") as tmp:
            report_parent(client, parent, Path(tmp))
        counts = {
            s.name.lower(): len(study.get_trials(deepcopy=False, states=(s,)))
            for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
        }
        for k, v in counts.items():
            client.log_metric(parent, f"n_trials_{k}", v)
        if counts["complete"]:
            best = study.best_trial
            client.set_tag(parent, "optuna.best_trial", str(best.number))
            client.set_tag(parent, "optuna.best_run_id", best.user_attrs.get("mlflow_run_id", ""))
            client.log_metric(parent, "optuna_best_value", best.value)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)  # a dead worker's trial is not running
        others = bool(study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)))
    finally:
        if not others:
            client.set_terminated(parent, status)
        else:
            log.info("parent run %s stays RUNNING: another worker's trial runs", parent)


def _is_search_override(o: str) -> bool:
    return o.lstrip("+~").split("=")[0].split(".")[0] == "search"


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def _app(cfg: DictConfig) -> None:
    quiet_third_party()
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    if cfg.search is None:
        print(
            "ssprog-search: error: search: choose a search space, e.g. "
            "search=deepdmd_small (conf/search/*.yaml)",
            file=sys.stderr,
        )
        raise SystemExit(2)
    overrides = [o for o in HydraConfig.get().overrides.task if not _is_search_override(o)]
    try:
        study = run_search(
            cfg.search, overrides, lambda ov: hydra.compose(config_name="config", overrides=ov)
        )
    except (ConfigError, ConnectionError) as err:
        print(f"ssprog-search: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    best = study.best_trial
    print(
        f"best trial {best.number}: {cfg.search.metric} = {best.value:.6g} {best.params} "
        f"(MLflow run {best.user_attrs.get('mlflow_run_id')})"
    )


def main() -> None:
    """Console entry point."""
    _app()


if __name__ == "__main__":
    main()
