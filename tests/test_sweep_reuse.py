"""Sweeps over objectives train once (one fitted model per training config, shared through the
sweep's model cache), and the sweep report ranks by regret where the jobs verified u*."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import mlflow
import pytest
from conftest import compose_config
from mlflow.entities import Metric
from omegaconf import OmegaConf
from sweep_helpers import FAST, run_ssprog, runs_by_kind

from ssprog import pipeline
from ssprog.config.validate import validate
from ssprog.sweeps import tags as T
from ssprog.sweeps.report import build_report, report_parent, resolve_metric
from ssprog.sweeps.reuse import ModelCache, training_key, training_keys_vary


def _key(overrides: list[str]) -> str:
    cfg = compose_config(["experiment=tiny", *overrides])
    validate(cfg)  # as in a job: fills the model's sizes from the system
    return training_key(cfg)


def test_training_key_ignores_objective_tracking_and_report_but_not_training_keys():
    base = _key([])
    same = [
        ["program.target=x0"],
        ["program.sense=min", "program.verify.true_grid=3"],
        ["tracking.run_name=other", "tracking.log_model=false"],
        ["report.metric=test_multistep_rel_err"],
    ]
    for extra in same:
        assert _key(extra) == base, extra
    for extra in (["seed=1"], ["model.width=8"], ["trainer.max_epochs=5"], ["model=dmdc"]):
        assert _key(extra) != base, extra
    assert training_keys_vary(["program.target"]) and training_keys_vary(["seed", "program"])
    assert not training_keys_vary(["seed", "model.width", "model"])


def test_jobs_with_one_training_key_wait_while_the_first_stores(tmp_path):
    cache, cfg = ModelCache(tmp_path / "cache"), OmegaConf.create({"seed": 0, "model": {}})
    seen: list[bool] = []

    def job(delay: float) -> None:
        time.sleep(delay)
        with cache.entry(cfg) as entry:
            seen.append(entry.found)
            if not entry.found:
                time.sleep(0.5)  # "training"; the other job must wait for it
                entry.folder.mkdir(parents=True)
                (entry.folder / "entry.json").write_text("{}")

    threads = [threading.Thread(target=job, args=(d,)) for d in (0.0, 0.1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert seen == [False, True]


def _child(client, exp_id, parent_id, name, test_err, regret):
    run = client.create_run(exp_id, run_name=name, tags={T.PARENT: parent_id})
    metrics = [Metric("test_multistep_rel_err", test_err, 0, 0)]
    if regret is not None:
        metrics.append(Metric("regret", regret, 0, 0))
    client.log_batch(run.info.run_id, metrics=metrics)
    client.set_terminated(run.info.run_id, "FINISHED")
    return client.get_run(run.info.run_id)


def test_report_names_the_lowest_regret_child_not_the_lowest_test_error(store, tmp_path):
    client = mlflow.MlflowClient(store)
    exp_id = client.create_experiment("e", artifact_location=(tmp_path / "art").as_uri())
    parent = client.create_run(exp_id, tags={T.KIND: "sweep", T.METRIC: "auto"}).info.run_id
    accurate = _child(client, exp_id, parent, "accurate", 0.01, 0.38)  # u* 38% off
    useful = _child(client, exp_id, parent, "useful", 0.05, 0.001)
    _child(client, exp_id, parent, "middle", 0.03, 0.2)
    report = report_parent(client, parent, tmp_path / "r")
    assert report.metric == "regret" and report.best["run_id"] == useful.info.run_id
    assert {"regret", "test_multistep_rel_err"} <= set(report.table.columns)
    assert "test_multistep_rel_err 0.05" in report.markdown  # both numbers of the best
    logged = client.get_run(parent).data
    assert logged.tags["best_run_id"] == useful.info.run_id
    assert logged.tags["best_ranked_by"] == "regret"
    # report.metric=<the test error> ranks by test error
    by_err = report_parent(client, parent, tmp_path / "e", metric="test_multistep_rel_err")
    assert by_err.best["run_id"] == accurate.info.run_id
    # children that did not verify u* (no regret): the test error ranks them
    unverified = [_child(client, exp_id, parent, f"u{i}", e, None) for i, e in enumerate([2, 1])]
    plain = build_report("t", unverified, [])
    assert resolve_metric(plain.table) == "test_multistep_rel_err"
    assert plain.best["run_id"] == unverified[1].info.run_id


@pytest.mark.slow
def test_seed_sweep_names_lowest_regret_child_and_report_metric_picks_test_error(
    store, tmp_path, monkeypatch
):
    common = ["-m", *FAST, "model=dmdc", f"tracking.tracking_uri={store}"]
    dirs = iter(["a", "b"])
    for extra in (["seed=0,1,2"], ["seed=0,1", "report.metric=test_multistep_rel_err"]):
        argv = [*common, *extra, f"hydra.sweep.dir={tmp_path / next(dirs)}"]
        assert run_ssprog(argv, monkeypatch) == 0
    client = mlflow.MlflowClient(store)
    parents, kids = runs_by_kind(store)
    for p in parents:
        p = client.get_run(p.info.run_id)
        mine = [k for k in kids if k.data.tags[T.PARENT] == p.info.run_id]
        metric = "regret" if p.data.tags[T.METRIC] == "auto" else "test_multistep_rel_err"
        best = min(mine, key=lambda r: r.data.metrics[metric])
        assert p.data.tags["best_run_id"] == best.info.run_id
        assert p.data.tags["best_ranked_by"] == metric
        assert not any(T.REUSED in k.data.tags for k in mine)  # seeds: every job trains


@pytest.mark.slow
def test_objective_sweep_trains_once_and_each_child_programs_its_own_target(
    store, tmp_path, monkeypatch
):
    fits: list[int] = []
    real_fit = pipeline.fit_model

    def counting_fit(*args, **kwargs):
        fits.append(1)
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(pipeline, "fit_model", counting_fit)
    uri = ["experiment=tiny", *FAST[1:], f"tracking.tracking_uri={store}"]
    argv = ["-m", *uri, f"hydra.sweep.dir={tmp_path / 'sweep'}", "program.target=x0,x3"]
    assert run_ssprog(argv, monkeypatch) == 0
    assert len(fits) == 1  # the first child trained, the second loaded its model
    (parent,), kids = runs_by_kind(store)
    by_job = {int(k.data.tags[T.JOB_NUM]): k for k in kids}
    first, second = by_job[0], by_job[1]
    assert T.REUSED not in first.data.tags
    assert second.data.tags[T.REUSED] == first.info.run_id
    assert first.data.tags["model_cache_key"] == second.data.tags["model_cache_key"]
    # each child: its own program and regret; the fit's metrics are the trained child's
    client = mlflow.MlflowClient(store)
    prog = {}
    for j, k in by_job.items():
        dst = tmp_path / f"dl{j}"
        dst.mkdir()
        path = client.download_artifacts(k.info.run_id, "programming.json", str(dst))
        prog[j] = json.loads(Path(path).read_text())
    assert prog[0]["target"] != prog[1]["target"] and prog[1]["status"] == "ok"
    assert all("regret" in k.data.metrics for k in kids)
    m0, m1 = first.data.metrics, second.data.metrics
    fit_keys = {"train_loss", "val_multistep_rel_err", "best_val_multistep_rel_err"}
    assert fit_keys <= set(m0) and all(m0[k] == m1[k] for k in fit_keys)
    assert m0["test_multistep_rel_err"] == m1["test_multistep_rel_err"]
    hist = [len(client.get_metric_history(k.info.run_id, "train_loss")) for k in (first, second)]
    assert hist[0] == hist[1] > 1
    # the reused child's numbers are those of a job that trains itself
    fits.clear()
    assert run_ssprog([*uri, "program.target=x3"], monkeypatch) == 0
    assert len(fits) == 1
    alone = mlflow.last_active_run().data.metrics
    for key in ("test_multistep_rel_err", "regret", "predicted_objective", "u_star_0"):
        assert m1[key] == alone[key], key


@pytest.mark.slow
def test_parallel_objective_sweep_trains_once_across_worker_processes(store, tmp_path, monkeypatch):
    argv = [
        "-m",
        *FAST,
        f"tracking.tracking_uri={store}",
        "hydra/launcher=parallel",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        "program.target=x0,x3,x4",
    ]
    assert run_ssprog(argv, monkeypatch) == 0
    (parent,), kids = runs_by_kind(store)
    assert {k.info.status for k in kids} == {"FINISHED"} and len(kids) == 3
    (trainer,) = [k for k in kids if T.REUSED not in k.data.tags]  # the others waited, loaded
    assert {k.data.tags.get(T.REUSED) for k in kids if k is not trainer} == {trainer.info.run_id}
    assert len({k.data.metrics["test_multistep_rel_err"] for k in kids}) == 1
    assert {k.data.params["program.target"] for k in kids} == {"x0", "x3", "x4"}
    assert all("regret" in k.data.metrics for k in kids)  # each verified its own u*
    logged = mlflow.MlflowClient(store).get_run(parent.info.run_id).data
    assert logged.tags["best_ranked_by"] == "regret"
    assert logged.metrics["best_regret"] == min(k.data.metrics["regret"] for k in kids)
