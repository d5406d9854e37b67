"""The loop's MLflow runs through `MlflowClient`: the parent (found again by its loop key, or
``loop.resume``), its round children, and what a finished round left (u*, next inputs, models)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import mlflow
from mlflow.entities import Run, ViewType
from mlflow.tracking import MlflowClient

from ssprog.config.validate import ConfigError
from ssprog.models.koopman import KoopmanModel
from ssprog.models.serialize import load_model

KEY_TAG, ROUND_TAG, STOP_TAG = "loop_key", "loop_round", "loop_stop"
NEXT = "loop/next.json"


def open_parent(
    client: MlflowClient, exp_id: str, key: str, resume: str | None, params: dict[str, str]
) -> str:
    """The loop's parent run, RUNNING: ``resume``, else the latest with tag ``loop_key=key``,
    else a new one (named ``loop <key>``, ``params`` logged)."""
    if resume:
        try:
            run = client.get_run(resume)
        except Exception as err:
            raise ConfigError(f"loop.resume: no run {resume!r} in this store") from err
        if run.data.tags.get(KEY_TAG) != key:
            raise ConfigError(
                f"loop.resume: run {resume} is not a loop of this config "
                f"(its loop_key {run.data.tags.get(KEY_TAG)!r}, this config's {key!r})"
            )
        client.update_run(resume, status="RUNNING")
        return resume
    found = client.search_runs(
        [exp_id],
        f"tags.{KEY_TAG} = '{key}'",
        run_view_type=ViewType.ACTIVE_ONLY,
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    if found:
        client.update_run(found[0].info.run_id, status="RUNNING")
        return found[0].info.run_id
    run = client.create_run(exp_id, run_name=f"loop {key}", tags={KEY_TAG: key})
    for k, v in params.items():
        client.log_param(run.info.run_id, k, v[:6000])
    return run.info.run_id


def finished_rounds(client: MlflowClient, exp_id: str, parent: str) -> dict[int, Run]:
    """The FINISHED child of every round (the latest, should a round have finished twice)."""
    runs = client.search_runs(
        [exp_id],
        f"tags.`mlflow.parentRunId` = '{parent}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time ASC"],
        max_results=10000,
    )
    return {int(r.data.tags[ROUND_TAG]): r for r in runs if ROUND_TAG in r.data.tags}


def child_of_round(client: MlflowClient, exp_id: str, parent: str, round_: int) -> Run:
    """The latest child run of ``round_`` (any status)."""
    (run,) = client.search_runs(
        [exp_id],
        f"tags.`mlflow.parentRunId` = '{parent}' and tags.{ROUND_TAG} = '{round_}'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return run


def load_json(client: MlflowClient, run_id: str, path: str) -> dict[str, Any] | None:
    """An artifact JSON of a run, or None when it has none."""
    with tempfile.TemporaryDirectory() as tmp:
        try:
            local = client.download_artifacts(run_id, path, tmp)
        except Exception:
            return None
        return json.loads(Path(local).read_text())


def members(uri: str, run_id: str, k: int) -> list[KoopmanModel]:
    """The ``k`` ensemble members a job logged (``model/koopman.pt``, ``model/member<j>/``)."""
    paths = ["model/koopman.pt", *(f"model/member{j}/koopman.pt" for j in range(1, k))]
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for j, p in enumerate(paths):
            local = mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path=p, tracking_uri=uri, dst_path=f"{tmp}/{j}"
            )
            out.append(load_model(local))
    return out
