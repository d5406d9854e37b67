"""MLflow tag names shared by sweeps, searches and their reports; a job's Hydra overrides."""

from __future__ import annotations

import json
import os

from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.types import RunMode
from omegaconf import DictConfig

KIND = "ssprog.kind"  # on parent runs: "sweep" | "search"
SWEPT = "ssprog.swept"  # on parent runs: JSON list of the swept override keys
OVERRIDES = "ssprog.overrides"  # on every child: JSON list of the job's overrides
JOB_NUM = "ssprog.job_num"  # on sweep children: Hydra's job number
TRIAL = "optuna.trial"  # on search children: the Optuna trial number
METRIC = "ssprog.metric"  # on parent runs: the metric that ranks the children
DIRECTION = "ssprog.direction"  # on parent runs: "minimize" | "maximize"
PARENT = "mlflow.parentRunId"
REUSED = "model_reused_from"  # on sweep children that loaded a model another child trained
MODEL_CACHE_ENV = "SSPROG_MODEL_CACHE"  # set per sweep job by the callback: its cache, or ""


SWEPT_ENV = "SSPROG_SWEPT"  # set per job by the sweep callback: comma-separated swept keys


def hydra_job_tags(cfg: DictConfig) -> dict[str, str]:
    """Tags for the job Hydra is running now (none outside a Hydra app): its overrides and, in
    a sweep, its job number and a run name made of its swept values (``model.width=32 seed=1``)."""
    if not HydraConfig.initialized():
        return {}
    hc = HydraConfig.get()
    overrides = list(hc.overrides.task)
    tags = {OVERRIDES: json.dumps(overrides)}
    if hc.mode == RunMode.MULTIRUN:
        tags[JOB_NUM] = str(hc.job.num)
        swept = set(filter(None, os.environ.get(SWEPT_ENV, "").split(",")))
        values = override_values(overrides)
        if not cfg.tracking.get("run_name"):
            tags["mlflow.runName"] = (
                " ".join(f"{k}={v}" for k, v in values.items() if k in swept) or f"job {hc.job.num}"
            )[:250]
    return tags


def override_values(overrides: list[str]) -> dict[str, str]:
    """``["model.width=32,64", "+x=1"]`` -> ``{"model.width": "32,64", "x": "1"}`` (as typed)."""
    parsed = OverridesParser.create().parse_overrides(list(overrides))
    return {
        o.key_or_group: o.input_line.split("=", 1)[1]
        for o in parsed
        if not o.is_delete() and "=" in o.input_line
    }


def swept_keys(overrides: list[str]) -> list[str]:
    """The keys a sweep varies (``a=1,2``, ``b=range(3)``, ``glob(*)``...), in order."""
    parsed = OverridesParser.create().parse_overrides(list(overrides))
    return [o.key_or_group for o in parsed if o.is_sweep_override()]
