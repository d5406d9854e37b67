"""The parent run of a sweep or search, driven through `MlflowClient` only: the children run in
this process too (basic launcher, Optuna), and the fluent API may hold one active run at a time."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Mapping

from mlflow.entities import Param, Run, ViewType
from mlflow.tracking import MlflowClient

from ssprog.sweeps import tags as T


def _param_key(key: str) -> str:
    return re.sub(r"[^\w\-. /]", "_", key.lstrip("+~"))[:250]


def start_parent(
    client: MlflowClient,
    experiment_id: str,
    kind: str,
    name: str,
    overrides: Mapping[str, str],
    swept: list[str],
    config_yaml: str,
    tags: Mapping[str, str] | None = None,
) -> str:
    """Create the RUNNING parent run: overrides as params, the config as ``sweep_config.yaml``."""
    all_tags = {
        T.KIND: kind,
        T.SWEPT: json.dumps(swept),
        T.OVERRIDES: json.dumps([f"{k}={v}" for k, v in overrides.items()]),
        **(tags or {}),
    }
    run = client.create_run(experiment_id, run_name=name[:250], tags=all_tags)
    run_id = run.info.run_id
    params = [Param(_param_key(k), str(v)[:6000]) for k, v in overrides.items()]
    for i in range(0, len(params), 100):
        client.log_batch(run_id, params=params[i : i + 100])
    client.log_text(run_id, config_yaml, "sweep_config.yaml")
    return run_id


def reopen(client: MlflowClient, run_id: str) -> None:
    """Mark a parent RUNNING again (a resumed search)."""
    client.update_run(run_id, status="RUNNING")


def children(client: MlflowClient, parent: Run) -> list[Run]:
    """All runs nested under ``parent`` (any status, any lifecycle stage), oldest first."""
    return list(
        _search(client, [parent.info.experiment_id], f"tags.`{T.PARENT}` = '{parent.info.run_id}'")
    )


def _search(client: MlflowClient, experiment_ids: list[str], filter_string: str) -> Iterator[Run]:
    token = None
    while True:
        page = client.search_runs(
            experiment_ids,
            filter_string,
            run_view_type=ViewType.ALL,
            max_results=1000,
            order_by=["attributes.start_time ASC"],
            page_token=token,
        )
        yield from page
        token = page.token
        if not token:
            return


def top_level_runs(client: MlflowClient, experiment_id: str) -> list[Run]:
    """Runs of an experiment that are neither parents nor children (plain ``ssprog`` runs)."""
    return [
        r
        for r in _search(client, [experiment_id], "")
        if T.PARENT not in r.data.tags and T.KIND not in r.data.tags
    ]


def latest_parent(client: MlflowClient, experiment_id: str) -> Run | None:
    """The most recently started sweep or search parent of an experiment."""
    runs = [r for r in _search(client, [experiment_id], "") if T.KIND in r.data.tags]
    return max(runs, key=lambda r: r.info.start_time) if runs else None
