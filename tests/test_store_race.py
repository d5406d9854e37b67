"""Several processes opening an MLflow sqlite store that does not exist yet race in its schema
migration; `ensure_experiment` serialises that with a file lock."""

from __future__ import annotations

import multiprocessing as mp
import re

import mlflow
import pytest
from mlflow.tracking import MlflowClient

from ssprog.tracking import ensure_experiment, tracked_run

MIGRATION_RACE = re.compile(r"already exists|duplicate column|database is locked|no such table")


def _bare_job(uri: str, i: int, barrier, out) -> None:
    """What a job did before the fix: open the store and create the experiment directly."""
    barrier.wait()
    try:
        client = MlflowClient(uri)
        exp = client.get_experiment_by_name("race")
        exp_id = exp.experiment_id if exp else client.create_experiment("race")
        client.set_terminated(client.create_run(exp_id).info.run_id)
        out.put((i, "ok"))
    except Exception as err:
        out.put((i, f"{type(err).__name__}: {err}"))


def _job(uri: str, i: int, barrier, out) -> None:
    """What ssprog.pipeline.run_job does with the store: ensure_experiment, then a tracked run."""
    barrier.wait()
    try:
        exp_id = ensure_experiment(uri, "race")
        mlflow.set_tracking_uri(uri)
        with tracked_run(exp_id, run_name=f"job-{i}"):
            mlflow.log_param("job", i)
            mlflow.log_metric("value", float(i))
        out.put((i, "ok"))
    except Exception as err:
        out.put((i, f"{type(err).__name__}: {err}"))


def _in_parallel(target, uri: str, n: int) -> dict[int, str]:
    ctx = mp.get_context("fork")  # the children start at once, mlflow already imported
    barrier, out = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=target, args=(uri, i, barrier, out)) for i in range(n)]
    for p in procs:
        p.start()
    results = dict(out.get(timeout=240) for _ in procs)
    for p in procs:
        p.join(timeout=60)
    return results


@pytest.mark.slow
def test_parallel_jobs_on_a_fresh_store_race_without_the_lock(tmp_path):
    results = _in_parallel(_bare_job, f"sqlite:///{tmp_path / 'bare.db'}", 4)
    errors = [r for r in results.values() if r != "ok"]
    assert errors, "expected the unguarded schema migration to fail in some process"
    assert all(MIGRATION_RACE.search(e) for e in errors), errors


@pytest.mark.slow
def test_eight_parallel_jobs_on_a_fresh_store_log_eight_runs(tmp_path):
    uri = f"sqlite:///{tmp_path / 'new' / 'mlflow.db'}"
    (tmp_path / "new").mkdir()
    results = _in_parallel(_job, uri, 8)
    assert results == {i: "ok" for i in range(8)}
    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("race").experiment_id])
    assert sorted(int(r.data.params["job"]) for r in runs) == list(range(8))
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert sorted(r.data.metrics["value"] for r in runs) == [float(i) for i in range(8)]
