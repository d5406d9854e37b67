"""Continuing an interrupted run: fetch its last checkpoint and check, before the run is
reopened, that no live job holds the run (`ssprog.lease.RunLease`), that the checkpoint is
readable and fits the configured job (errors name ``resume``, and the interrupted run is left
as it was)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
import torch
from mlflow.exceptions import MlflowException

from ssprog.config.validate import ConfigError
from ssprog.lease import RunStillRunning, live_lease
from ssprog.models.serialize import describe_load_error
from ssprog.tracking import env_defaults

CHECKPOINT = "checkpoints/last.ckpt"
# what may differ from the interrupted run's config (training length, threads, logging;
# the store is the same, or the run would not be found)
MAY_CHANGE = ("trainer.", "torch_threads", "tracking.")


@dataclass
class ResumePoint:
    """A run to continue and its downloaded last checkpoint."""

    run_id: str
    checkpoint: Path
    epoch: int
    shapes: dict[str, tuple[int, ...]]
    changed: dict[str, tuple[str, str]]  # allowed config changes: key -> (old, new)

    def describe(self) -> str:
        """One line for the run's tags."""
        changes = "; ".join(f"{k}: {a} -> {b}" for k, (a, b) in self.changed.items())
        return f"{CHECKPOINT} (epoch {self.epoch})" + (f"; changed {changes}" if changes else "")


def fetch(uri: str, run_id: str, params: Mapping[str, str], dst: Path) -> ResumePoint:
    """Check that ``run_id`` can be continued with the job whose flattened params are
    ``params`` and download its last checkpoint into ``dst``; raise `ConfigError` if not."""
    client = mlflow.MlflowClient(uri)
    try:
        run = client.get_run(run_id)
    except MlflowException as err:
        raise ConfigError(f"resume: no run {run_id!r} in the tracking store {uri}") from err
    if run.info.status == "FINISHED":
        raise ConfigError(f"resume: run {run_id} is FINISHED; nothing to resume")
    holder = live_lease(uri, run_id)  # early word; `tracked_run` takes the lease atomically
    if holder is not None:
        raise RunStillRunning(f"resume: run {run_id} is still running ({holder})")
    old = run.data.params
    diff = {k: (old[k], v) for k, v in params.items() if k in old and old[k] != v}
    refused = sorted(k for k in diff if not k.startswith(MAY_CHANGE))
    if refused:
        k = refused[0]
        raise ConfigError(
            f"resume: {k} is {diff[k][1]} but run {run_id} used {diff[k][0]} "
            f"(only trainer.*, tracking.* and torch_threads may change on resume)"
        )
    try:
        with env_defaults({"MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR": "false"}):  # one-line errors
            local = mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path=CHECKPOINT, tracking_uri=uri, dst_path=str(dst)
            )
    except Exception as err:
        raise ConfigError(
            f"resume: run {run_id} has no {CHECKPOINT} artifact (was it trained "
            "by Lightning and interrupted after its first epoch?)"
        ) from err
    blob = _load(Path(local), run_id)
    shapes = {k: tuple(t.shape) for k, t in blob["state_dict"].items()}
    return ResumePoint(
        run_id=run_id, checkpoint=Path(local), epoch=int(blob["epoch"]), shapes=shapes, changed=diff
    )


def _load(path: Path, run_id: str) -> dict[str, Any]:
    """The checkpoint, loaded without executing pickled code."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise ConfigError(
            f"resume: {CHECKPOINT} of run {run_id} is not a readable checkpoint "
            f"({describe_load_error(err)})"
        ) from err
    if not isinstance(blob, dict) or not {"state_dict", "epoch"} <= set(blob):
        raise ConfigError(
            f"resume: {CHECKPOINT} of run {run_id} is not a Lightning checkpoint "
            "(no state_dict / epoch)"
        )
    return blob


def check_matches(point: ResumePoint, estimator: torch.nn.Module, prefix: str = "net.") -> None:
    """Refuse a checkpoint whose tensors do not fit ``estimator`` (as wrapped by Lightning)."""
    want = {f"{prefix}{k}": tuple(t.shape) for k, t in estimator.state_dict().items()}
    for key in sorted(set(want) | set(point.shapes)):
        if want.get(key) != point.shapes.get(key):
            raise ConfigError(
                f"resume: {CHECKPOINT} of run {point.run_id} does not match the configured "
                f"model: {key} is {point.shapes.get(key, 'absent')} in the checkpoint, "
                f"{want.get(key, 'absent')} in the model"
            )
