"""Hydra callback: a multirun becomes one MLflow parent run with every job a nested child.

Runs in the launcher process. Before any job starts it creates the store and experiment once
and the parent run, then hands the parent id (and the resolved store URI) to the jobs through
``hydra.job.env_set``; Hydra applies that per job in whatever process runs it (basic launcher,
joblib workers, submitit processes), where ``tracking.parent_run_id`` reads it. When the sweep
ends the report is built from the store and logged to the parent. A sweep that varies keys
which do not change training (``program.*``...) also gets a model cache in its sweep folder
(`ssprog.sweeps.reuse`): jobs with the same training config share one fit."""

from __future__ import annotations

import atexit
import logging
import tempfile
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from ssprog.sweeps import tags as T
from ssprog.sweeps.parent import children, start_parent
from ssprog.sweeps.report import DEFAULT_METRIC, report_parent
from ssprog.sweeps.reuse import training_keys_vary
from ssprog.tracking import ensure_experiment, resolve_tracking_uri

PARENT_ENV = "SSPROG_PARENT_RUN_ID"  # read by conf/tracking/*.yaml: tracking.parent_run_id
log = logging.getLogger("ssprog.sweeps")
_open: list[SweepTracking] = []  # sweeps whose parent run has not been ended yet


@atexit.register
def finish_unended() -> None:
    """End the parents of sweeps that stopped before ``on_multirun_end`` (a job raised, Ctrl-C):
    their report covers the children so far. Runs at exit; call it after an in-process sweep."""
    while _open:
        _open.pop()._finish_unended()


class SweepTracking(Callback):
    """Parent run + report for ``ssprog -m ...``; does nothing for single runs. The report
    ranks by the jobs' ``report.metric`` / ``report.direction`` where set, else by ``metric`` /
    ``direction`` here; ``reuse_models=False`` trains every job of a sweep over objectives."""

    def __init__(
        self,
        metric: str | None = None,
        direction: str | None = None,
        reuse_models: bool = True,
    ) -> None:
        self.metric, self.direction, self.reuse_models = metric, direction, reuse_models
        self._client: MlflowClient | None = None
        self._parent: str | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        t = config.tracking
        uri = resolve_tracking_uri(t.tracking_uri)
        exp_id = ensure_experiment(uri, t.experiment_name, t.artifact_location)
        overrides = list(config.hydra.overrides.task)
        swept = T.swept_keys(overrides)
        job_cfg = OmegaConf.masked_copy(config, [k for k in config if k != "hydra"])
        report = config.get("report") or {}
        metric = report.get("metric") or self.metric or DEFAULT_METRIC
        direction = str(report.get("direction") or self.direction or "minimize")
        if direction not in ("minimize", "maximize"):
            raise ValueError(f"report.direction: minimize or maximize, got {direction!r}")
        self._client = MlflowClient(uri)
        name = t.run_name or " ".join(
            ["sweep", *(o for o in overrides if o.split("=")[0] in swept)]
        )
        self._parent = start_parent(
            self._client,
            exp_id,
            "sweep",
            name,
            T.override_values(overrides),
            swept,
            OmegaConf.to_yaml(job_cfg),
            tags={
                T.METRIC: str(metric),
                T.DIRECTION: direction,
                "hydra.launcher": str(config.hydra.launcher._target_).rsplit(".", 1)[-1],
                "hydra.sweep_dir": str(Path(config.hydra.sweep.dir).resolve()),
            },
        )
        cache = ""  # always set: an earlier sweep of this process may have set one
        if self.reuse_models and training_keys_vary(swept):
            cache = str(Path(config.hydra.sweep.dir).resolve() / ".model_cache" / self._parent)
        env = {
            PARENT_ENV: self._parent,
            T.SWEPT_ENV: ",".join(swept),
            T.MODEL_CACHE_ENV: cache,
        }
        if t.tracking_uri is None:  # jobs must find this store even from another cwd
            env["MLFLOW_TRACKING_URI"] = uri
        with read_write(config.hydra), open_dict(config.hydra):
            config.hydra.overrides.hydra.extend(
                [f"++hydra.job.env_set.{k}='{v}'" for k, v in env.items()]
            )
        _open.append(self)
        log.info("sweep parent run %s in %s", self._parent, uri)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        self._finish("FINISHED")

    def _finish_unended(self) -> None:
        """At exit when the sweep stopped early (a job raised, Ctrl-C): report what is there."""
        if self._parent is None or self._client is None:
            return
        statuses = {
            r.info.status for r in children(self._client, self._client.get_run(self._parent))
        }
        self._client.set_tag(self._parent, "error", "the sweep stopped before all jobs ended")
        self._finish("KILLED" if "KILLED" in statuses else "FAILED")

    def _finish(self, status: str) -> None:
        if self._parent is None or self._client is None:
            return
        parent, self._parent = self._parent, None
        if self in _open:
            _open.remove(self)
        try:
            with tempfile.TemporaryDirectory(prefix="ssprog-report-") as tmp:
                report = report_parent(self._client, parent, Path(tmp))
            if report.best is not None:
                log.info(
                    "sweep best child %s: %s = %.6g",
                    report.best["run_name"],
                    report.metric,
                    report.best[report.metric],
                )
        finally:
            self._client.set_terminated(parent, status)
