"""Multirun -> one MLflow parent with nested children and a report (joblib, submitit), and
no state leaking between jobs that share a worker process."""

from __future__ import annotations

import os

import mlflow
import pandas as pd
import pytest
import torch
import yaml
from sweep_helpers import FAST, run_ssprog, runs_by_kind

from ssprog.sweeps.callback import finish_unended
from ssprog.sweeps.report_cli import run_report
from ssprog.tracking import reset_global_state


def _artifacts(client, run_id, path=""):
    out = []
    for f in client.list_artifacts(run_id, path):
        out += _artifacts(client, run_id, f.path) if f.is_dir else [f.path]
    return out


def test_reset_global_state_leaves_nothing_from_the_previous_job(store):
    default = torch.get_num_threads()
    reset_global_state(3, 1)  # a job with torch_threads=1 ...
    first = torch.rand(3)
    mlflow.set_tracking_uri(store)
    mlflow.start_run()  # ... that left its run open
    reset_global_state(3, None)  # the next job, torch_threads=null, same seed
    assert torch.get_num_threads() == default
    assert mlflow.active_run() is None
    assert torch.equal(torch.rand(3), first)
    (stale,) = mlflow.MlflowClient(store).search_runs(["0"])
    assert stale.info.status == "KILLED"


@pytest.mark.slow
def test_joblib_sweep_nests_children_reuses_workers_cleanly_and_reports(
    store, tmp_path, monkeypatch
):
    # job 0 fails (unstable model refused); jobs 1 and 2 are the same job, and with two
    # workers job 2 necessarily runs in a worker that already ran a job; every job trains
    # (no shared fit), so state left in a reused worker would show
    code = run_ssprog(
        [
            "-m",
            *FAST,
            f"tracking.tracking_uri={store}",
            "hydra/launcher=parallel",
            f"hydra.sweep.dir={tmp_path / 'sweep'}",
            "++hydra.callbacks.sweep_tracking.reuse_models=false",
            "program.max_spectral_radius=1e-6,1.0,1.0",
        ],
        monkeypatch,
    )
    assert code == 1  # Hydra reports the failed job
    finish_unended()  # what atexit does after a failed sweep
    (parent,), kids = runs_by_kind(store)
    assert parent.info.status == "FAILED" and "stopped" in parent.data.tags["error"]
    assert parent.data.params["program.max_spectral_radius"] == "1e-6,1.0,1.0"
    assert all(k.data.tags["mlflow.parentRunId"] == parent.info.run_id for k in kids)
    by_job = {int(k.data.tags["ssprog.job_num"]): k for k in kids}
    assert sorted(by_job) == [0, 1, 2]
    assert by_job[0].info.status == "FAILED" and "unstable" in by_job[0].data.tags["error"]
    assert by_job[1].info.status == by_job[2].info.status == "FINISHED"
    # same seed, same result in a fresh and in a reused worker; one torch thread per job
    m1, m2 = (by_job[j].data.metrics for j in (1, 2))
    assert m1["test_multistep_rel_err"] == m2["test_multistep_rel_err"]
    assert {k.data.params["torch_threads"] for k in kids} == {"1"}
    assert not any("model_reused_from" in k.data.tags for k in kids)
    assert by_job[1].info.run_name == "program.max_spectral_radius=1.0"
    # the report on the parent
    client = mlflow.MlflowClient(store)
    arts = set(_artifacts(client, parent.info.run_id))
    assert {
        "sweep_config.yaml",
        "report/children.csv",
        "report/children.md",
        "figures/sweep_program.max_spectral_radius.png",
    } <= arts
    parent = client.get_run(parent.info.run_id)
    assert parent.data.tags["best_run_id"] in {by_job[1].info.run_id, by_job[2].info.run_id}
    assert parent.data.metrics["n_failed"] == 1 and parent.data.metrics["n_finished"] == 2
    logged = pd.read_csv(
        mlflow.artifacts.download_artifacts(
            run_id=parent.info.run_id,
            artifact_path="report/children.csv",
            tracking_uri=store,
            dst_path=str(tmp_path / "dl"),
        )
    )
    assert set(logged["status"]) == {"FAILED", "FINISHED"} and len(logged) == 3
    # ssprog-report rebuilds the same table from the store alone
    rebuilt = run_report("ssprog", store, out=tmp_path / "rebuilt", log=False)
    assert rebuilt.best["run_id"] == parent.data.tags["best_run_id"]
    cols = ["run_id", "status", "test_multistep_rel_err", "program.max_spectral_radius"]
    pd.testing.assert_frame_equal(
        rebuilt.table[cols].reset_index(drop=True),
        logged[cols].reset_index(drop=True),
        check_dtype=False,
    )


@pytest.mark.slow
def test_submitit_local_launcher_runs_each_job_as_its_own_process(store, tmp_path, monkeypatch):
    sweep = tmp_path / "sweep"
    code = run_ssprog(
        [
            "-m",
            *FAST,
            f"tracking.tracking_uri={store}",
            "hydra/launcher=slurm_local",
            f"hydra.sweep.dir={sweep}",
            "seed=0",
        ],
        monkeypatch,
    )
    assert code == 0
    (parent,), (kid,) = runs_by_kind(store)
    assert parent.info.status == kid.info.status == "FINISHED"
    assert kid.data.tags["mlflow.parentRunId"] == parent.info.run_id
    # submitit's local executor: the job id is the pid of the process that ran the job
    pid = yaml.safe_load((sweep / "0" / ".hydra" / "hydra.yaml").read_text())["hydra"]["job"]["id"]
    assert str(pid).isdigit() and int(pid) != os.getpid()
    assert (sweep / ".submitit" / str(pid)).is_dir()
    assert (
        mlflow.MlflowClient(store).get_run(parent.info.run_id).data.tags["best_run_id"]
        == kid.info.run_id
    )
