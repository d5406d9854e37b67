"""Reading back what a job left in an MLflow store, for the reliability tests."""

from __future__ import annotations

import json
import tempfile

import mlflow
from mlflow.entities import Run

# the tiny job, cheaper still: no pyfunc model, a 3x3 true grid, no local refinement
FAST = [
    "tracking.log_model=false",
    "program.verify.true_grid=3",
    "program.verify.n_refine=0",
    "program.verify.n_random=1",
    "tracking.figures=false",  # drawing is ~1 s a job; test_figures draws them
]
# a closed-form model on the tiny data (no training), for faults after the fit
DMDC = [
    "model=dmdc",
    "torch_threads=1",
    "dataset.generator.n_trajectories=12",
    "dataset.generator.n_steps=30",
    "dataset.n_val=2",
    "dataset.n_test=4",
    "program.n_grid=5",
    *FAST,
]


def runs(store: str, experiment: str = "ssprog") -> list[Run]:
    """All runs of ``experiment`` (none if the experiment does not exist)."""
    client = mlflow.MlflowClient(store)
    exp = client.get_experiment_by_name(experiment)
    return [] if exp is None else client.search_runs([exp.experiment_id])


def only_run(store: str) -> Run:
    """The single run in the store (fails when there are more or fewer)."""
    found = runs(store)
    assert len(found) == 1, [r.info.run_id for r in found]
    return found[0]


def artifacts(store: str, run_id: str, path: str = "") -> set[str]:
    """Every artifact path of a run, recursively."""
    client = mlflow.MlflowClient(store)
    out: set[str] = set()
    for f in client.list_artifacts(run_id, path):
        out |= artifacts(store, run_id, f.path) if f.is_dir else {f.path}
    return out


def load_json(store: str, run_id: str, path: str) -> dict:
    """A JSON artifact of a run."""
    with tempfile.TemporaryDirectory() as tmp:
        local = mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path=path, tracking_uri=store, dst_path=tmp
        )
        with open(local) as fh:
            return json.load(fh)


def history(store: str, run_id: str, key: str) -> list[tuple[int, float]]:
    """(step, value) of every logged value of a metric."""
    return [(m.step, m.value) for m in mlflow.MlflowClient(store).get_metric_history(run_id, key)]
