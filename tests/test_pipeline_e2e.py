"""A short end-to-end run holds every item the pipeline promises in MLflow."""

from __future__ import annotations

import json

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import compose_config

from ssprog.pipeline import run_job

pytestmark = pytest.mark.slow  # whole jobs

FIGURES = {
    "prediction_vs_truth.png",
    "target_under_u_star.png",
    "steady_state_landscape.png",
    "eigenvalues.png",
    "training_curves.png",
    "error_by_input.png",
}
PROGRAMMING_KEYS = {
    "target",
    "u_star",
    "predicted_steady_state",
    "true_steady_state_at_u_star",
    "true_optimum_u",
    "true_optimum_value",
    "regret",
}


def _artifacts(client, run_id, path=""):
    out = []
    for f in client.list_artifacts(run_id, path):
        out += _artifacts(client, run_id, f.path) if f.is_dir else [f.path]
    return out


def test_tiny_run_logs_everything(tiny, store, tmp_path):
    cfg = compose_config(tiny)
    err = run_job(cfg)
    assert np.isfinite(err)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED"
    m, p = run.data.metrics, run.data.params
    for key in (
        "test_multistep_rel_err",
        "regret",
        "Kx_spectral_radius",
        "train_loss",
        "val_multistep_rel_err",
        "test_frac_outside_input_hull",
        "u_star_outside_training_hull",
    ):
        assert key in m, key
    assert p["model.width"] == "16" and p["system.params.Kd4"] == "5.0"
    assert abs(m["test_multistep_rel_err"] - err) < 1e-12
    arts = set(_artifacts(client, run.info.run_id))
    assert {"config.yaml", "programming.json", "model/koopman.pt", "checkpoints/best.ckpt"} <= arts
    assert {f"figures/{f}" for f in FIGURES} <= arts
    local = mlflow.artifacts.download_artifacts(
        run_id=run.info.run_id,
        artifact_path="programming.json",
        tracking_uri=store,
        dst_path=str(tmp_path),
    )
    with open(local) as fh:
        prog = json.load(fh)
    assert set(prog) >= PROGRAMMING_KEYS
    assert prog["status"] == "ok" and len(prog["u_star"]) == 2
    assert prog["u_star_outside_training_hull"] in (0.0, 1.0)
    assert prog["u_star_outside_training_hull"] == m["u_star_outside_training_hull"]
    assert prog["regret"] >= -1e-6 and abs(prog["regret"] - m["regret"]) < 1e-12
    # the logged MLflow model loads back and predicts 99 steps from an initial state
    mlflow.set_tracking_uri(store)
    pyfunc = mlflow.pyfunc.load_model(f"runs:/{run.info.run_id}/koopman_model")
    df = pd.DataFrame([[1.0] * 5 + [2.0, 3.0]], columns=[f"x{i}" for i in range(5)] + ["u0", "u1"])
    pred = pyfunc.predict(df, params={"n_steps": 99})
    assert pred.shape == (100, 7) and np.isfinite(pred.to_numpy()).all()
    assert np.allclose(pred.iloc[0, 2:].to_numpy(), 1.0)
