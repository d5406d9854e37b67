"""A job as stages: any estimator that implements the contract runs through the pipeline,
one that does not is refused naming the key, and the command line's precheck hands its work
on to the job (a measured file is read once)."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
import pytest
from conftest import compose_config
from omegaconf import OmegaConf
from test_measured_data import SMALL

from ssprog.conf import CONF_DIR
from ssprog.config.precheck import first_error
from ssprog.config.validate import ConfigError, validate
from ssprog.data import measured, step_inputs
from ssprog.data.measured import write_trajectories_csv
from ssprog.models.dmdc import DMDc
from ssprog.pipeline import run_job
from ssprog.systems import IFFL
from ssprog.tracking import job_params, redact_credentials

CALLS: list[str] = []


class RecordingDMDc(DMDc):
    """DMDc that records which contract methods the job called, in order."""

    def prepare(self, train, x_scaler, u_scaler, system):
        CALLS.append("prepare")
        return {"n_prepared_trajectories": train.n_trajectories}

    def fit(self, train, x_scaler=None, u_scaler=None, **kw):
        CALLS.append(f"fit(val={kw['val'] is not None})")
        return super().fit(train, x_scaler, u_scaler)

    def to_koopman(self, x_scaler, u_scaler):
        CALLS.append("to_koopman")
        return super().to_koopman(x_scaler, u_scaler)


def _with_model(store, target: str, **kwargs):
    cfg = compose_config(["experiment=tiny", "model=dmdc", f"tracking.tracking_uri={store}"])
    OmegaConf.set_struct(cfg, False)
    cfg.model = OmegaConf.create(
        {"_target_": target, "n_states": "???", "n_inputs": "???", **kwargs}
    )
    return cfg


@pytest.mark.slow
def test_an_estimator_that_implements_the_contract_runs_as_a_job(store, tmp_path):
    CALLS.clear()
    run_job(_with_model(store, f"{__name__}.RecordingDMDc"))
    assert CALLS == ["prepare", "fit(val=True)", "to_koopman"]
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.metrics["n_prepared_trajectories"] > 0  # prepare's facts are logged
    path = client.download_artifacts(run.info.run_id, "programming.json", str(tmp_path))
    prog = json.loads(Path(path).read_text())
    assert prog["status"] == "ok" and prog["regret"] == run.data.metrics["regret"]


def test_an_estimator_outside_the_contract_is_refused_naming_the_key(store):
    cfg = _with_model(store, "torch.nn.Identity")
    cfg.model = OmegaConf.create({"_target_": "torch.nn.Identity"})
    with pytest.raises(ConfigError, match=r"model._target_: Identity does not implement"):
        validate(cfg)


def test_the_precheck_hands_its_work_to_the_job_and_a_file_is_read_once(
    store, tmp_path, monkeypatch
):
    system = IFFL(input_low=0, input_high=10, dt=0.2, x0=[0] * 5)
    path = tmp_path / "measured.csv"
    write_trajectories_csv(step_inputs(system, n_trajectories=12, n_steps=30, seed=4), path)
    reads = []
    real = measured.read_trajectories_csv
    monkeypatch.setattr(
        measured, "read_trajectories_csv", lambda *a, **k: reads.append(1) or real(*a, **k)
    )
    overrides = [
        *SMALL,
        "dataset=csv",
        f"dataset.generator.path={path}",
        "dataset.n_val=2",
        "dataset.n_test=2",
        f"tracking.tracking_uri={store}",
    ]
    assert first_error(overrides, CONF_DIR) is None  # the command line's first pass
    assert len(reads) == 1
    v = validate(compose_config(overrides))  # the job's validation: handed on, not read again
    assert len(reads) == 1
    assert v.data_source(system=v.system, seed=0).n_trajectories == 12
    validate(compose_config(overrides))  # a job nobody prechecked validates (and reads) itself
    assert len(reads) == 2


def test_tracking_credentials_are_never_logged():
    cfg = compose_config(["experiment=tiny", "tracking.tracking_uri=http://ann:s3cret@host:5000"])
    validate(cfg)  # fills the model sizes from the system
    params = job_params(cfg)
    assert params["tracking.tracking_uri"] == "http://***@host:5000"
    assert not any("s3cret" in v for v in params.values())
    assert redact_credentials("see https://u:p@h/x and sqlite:////a/b.db") == (
        "see https://***@h/x and sqlite:////a/b.db"
    )


@pytest.mark.slow
def test_the_run_stays_running_until_the_job_ends(store, monkeypatch):
    """Lightning's MLflow logger would mark the run FINISHED when training ends; the job's run
    must read RUNNING while it still programs and verifies."""
    import ssprog.pipeline as pipeline

    seen = []
    real = pipeline.program_model

    def program_and_look(*args, **kwargs):
        run = mlflow.active_run()
        seen.append(mlflow.MlflowClient(store).get_run(run.info.run_id).info.status)
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "program_model", program_and_look)
    run_job(compose_config(["experiment=tiny", f"tracking.tracking_uri={store}"]))
    assert seen == ["RUNNING"]
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED"


def test_runs_get_readable_names_that_differ(store):
    """Without tracking.run_name a run is named by its job, and again-run jobs are numbered."""
    job = ["experiment=tiny", "model=dmdc", f"tracking.tracking_uri={store}"]
    for extra in ([], [], ["seed=3"], ["tracking.run_name=mine"]):
        run_job(compose_config([*job, *extra]))
    client = mlflow.MlflowClient(store)
    exp = client.get_experiment_by_name("ssprog").experiment_id
    names = sorted(r.info.run_name for r in client.search_runs([exp]))
    assert names == ["iffl-dmdc-max-x3-s0", "iffl-dmdc-max-x3-s0-2", "iffl-dmdc-max-x3-s3", "mine"]
