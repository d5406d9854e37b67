"""One trained model per training config in a sweep: the jobs of a sweep that differ only in
what does not change training (``program.*``: the objective and its verification;
``tracking.*``; ``report.*``) share one fit. The first such job trains and stores its fitted
models, with the metrics its fit logged, in the sweep's cache folder; the others wait on the
entry's file lock (parallel joblib or submitit jobs never train twice), then load the models,
log the same fit metrics and tag the run that trained them (tag ``model_reused_from``).

The sweep callback sets the cache folder per job (``SSPROG_MODEL_CACHE``), one per parent run,
so a later sweep into the same folder never loads a model of an older code or config."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
from filelock import FileLock
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from ssprog.models.serialize import load_estimator, save_model
from ssprog.stages.fit import Fitted
from ssprog.sweeps import tags as T
from ssprog.systems.base import System

KEY_TAG = "model_cache_key"  # on every job that used the cache: its training key
#: top-level config keys that do not change what a job trains
NOT_TRAINING = ("program", "tracking", "report", "resume", "search", "loop", "hydra")
ENTRY = "entry.json"


def training_key(cfg: DictConfig) -> str:
    """A hash of every config key that affects training (all but `NOT_TRAINING`), resolved."""
    c = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(c, dict)
    kept = {k: v for k, v in c.items() if k not in NOT_TRAINING}
    text = json.dumps(kept, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def training_keys_vary(swept: Sequence[str]) -> bool:
    """Whether a sweep over ``swept`` (override keys or groups) has jobs that can share a
    fit: some swept key does not change training."""
    return any(k.lstrip("+~").split(".")[0].split("/")[0] in NOT_TRAINING for k in swept)


def cache_from_env() -> ModelCache | None:
    """The cache the sweep callback set for this job; none outside sweeps over objectives."""
    folder = os.environ.get(T.MODEL_CACHE_ENV, "")
    return ModelCache(Path(folder)) if folder else None


@dataclass
class Entry:
    """One training key's slot in the cache, held under its file lock."""

    folder: Path
    key: str

    @property
    def found(self) -> bool:
        """Whether a job has stored its fitted models here."""
        return (self.folder / ENTRY).is_file()

    def store(
        self,
        members: Sequence[Fitted],
        kwargs: Mapping[str, Any],
        system: System,
        uri: str,
        run_id: str,
    ) -> None:
        """Save the fitted models and the metrics the run logged so far (its fit's: this is
        called right after the fit stage) for the jobs that reuse them."""
        self.folder.mkdir(parents=True, exist_ok=True)
        for k, f in enumerate(members):
            save_model(
                f.estimator,
                f.model.x_scaler,
                f.model.u_scaler,
                self.folder / f"member{k}.pt",
                dict(kwargs),
                system.state_names,
                system.input_names,
            )
        mlflow.flush_async_logging()  # where MLflow's async logging is on
        client = MlflowClient(uri)
        history = [
            [m.key, m.value, m.timestamp, m.step]
            for name in sorted(client.get_run(run_id).data.metrics)
            if not name.startswith("system/")  # MLflow's system metrics are the run's own
            for m in client.get_metric_history(run_id, name)
        ]
        blob = {
            "run_id": run_id,
            "key": self.key,
            "members": [f.metrics() for f in members],
            "history": history,
        }
        tmp = self.folder / f"{ENTRY}.tmp"
        tmp.write_text(json.dumps(blob))
        tmp.replace(self.folder / ENTRY)  # whole or absent, never half written

    def load(self, uri: str, run_id: str) -> tuple[list[Fitted], str]:
        """The stored fitted models, their fit's metrics logged into ``run_id`` (same keys,
        steps and values as the run that trained them) and that run's id."""
        blob = json.loads((self.folder / ENTRY).read_text())
        members = []
        for k, info in enumerate(blob["members"]):
            est, xs, us = load_estimator(self.folder / f"member{k}.pt")
            members.append(Fitted(est, est.to_koopman(xs, us), dict(info)))
        metrics = [Metric(key, float(v), int(t), int(s)) for key, v, t, s in blob["history"]]
        client = MlflowClient(uri)
        for i in range(0, len(metrics), 1000):
            client.log_batch(run_id, metrics=metrics[i : i + 1000])
        return members, str(blob["run_id"])


@dataclass
class ModelCache:
    """A sweep's folder of fitted models, one entry per training key."""

    folder: Path

    @contextlib.contextmanager
    def entry(self, cfg: DictConfig) -> Iterator[Entry]:
        """The entry of the job ``cfg``, held under its file lock: jobs with the same training
        key wait here while one of them trains."""
        key = training_key(cfg)
        self.folder.mkdir(parents=True, exist_ok=True)
        with FileLock(str(self.folder / f"{key}.lock")):
            yield Entry(self.folder / key, key)
