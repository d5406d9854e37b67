"""Helpers for the sweep/search tests: a seconds-long job and an in-process ``ssprog`` call."""

from __future__ import annotations

import sys

import mlflow
from hydra.core.global_hydra import GlobalHydra

# experiment=tiny with the cheapest verification; no pyfunc model
FAST = [
    "experiment=tiny",
    "tracking.log_model=false",
    "trainer.max_epochs=2",
    "program.verify.true_grid=3",
    "program.verify.n_refine=0",
    "program.verify.n_random=1",
    "tracking.figures=false",  # drawing is ~1 s a job; test_figures draws them
]


def run_ssprog(argv: list[str], monkeypatch) -> int:
    """Run the ``ssprog`` console script in this process; its exit code."""
    from ssprog import cli

    monkeypatch.setattr(sys, "argv", ["ssprog", *argv])
    GlobalHydra.instance().clear()
    try:
        cli.main()
    except SystemExit as err:
        return int(err.code or 0)
    finally:
        GlobalHydra.instance().clear()
    return 0


def runs_by_kind(uri: str, experiment: str = "ssprog"):
    """(parents, children) of an experiment."""
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], run_view_type=3)
    parents = [r for r in runs if "ssprog.kind" in r.data.tags]
    kids = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    return parents, kids
