"""Ensembles in a job: members from seeds seed + k (member 0 is the job's own model), the
robust u* over them, every member's u* and regret, the calibration of their interval, and a
``u_star_trust`` verdict; bad ensemble settings are refused naming the key."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import mlflow
import numpy as np
import pytest
from conftest import compose_config

from ssprog.comparison import job_config, job_members
from ssprog.config.validate import ConfigError, validate
from ssprog.data import step_inputs
from ssprog.pipeline import run_job
from ssprog.programming.objectives import TargetPoint, TargetState
from ssprog.programming.solve import ProgramResult
from ssprog.stages.data import prepare_data
from ssprog.stages.ensemble import (
    bootstrap,
    ensemble_facts,
    evaluate_ensemble,
    program_ensemble,
    u_star_trust,
)
from ssprog.stages.program import Programmed, ProgramSettings
from ssprog.systems import IFFL

TINY = ["experiment=tiny", "program.robust=lcb"]


def _runs(store):
    client = mlflow.MlflowClient(store)
    exp = client.get_experiment_by_name("ssprog").experiment_id
    return client, {r.info.run_name: r for r in client.search_runs([exp])}


@pytest.mark.slow
def test_an_ensemble_job_programs_over_its_members(store, tmp_path):
    run_job(  # sequential: member 0 is then the single run's fit, bit for bit
        compose_config(
            [
                *TINY,
                "model.ensemble=3",
                "model.ensemble_training=sequential",
                "tracking.run_name=ens",
                f"tracking.tracking_uri={store}",
            ]
        )
    )
    run_job(compose_config([*TINY, "tracking.run_name=one", f"tracking.tracking_uri={store}"]))
    client, runs = _runs(store)
    ens, one = runs["ens"], runs["one"]
    assert ens.info.status == one.info.status == "FINISHED"
    assert ens.data.tags["ensemble_training"] == "sequential (model.ensemble_training=sequential)"
    m = ens.data.metrics
    # member 0 is the job's own model: the same as the single-model run of the same seed
    assert m["member0_test_multistep_rel_err"] == one.data.metrics["test_multistep_rel_err"]
    assert m["member0_regret"] == pytest.approx(one.data.metrics["regret"], rel=1e-9, abs=1e-12)
    assert "member2_regret" in m and m["median_member_regret"] >= 0
    assert len({m[f"member{k}_test_multistep_rel_err"] for k in range(3)}) == 3
    regrets = [m[f"member{k}_regret"] for k in range(3)]
    assert m["median_member_regret"] == pytest.approx(float(np.median(regrets)))
    assert m["ensemble_size"] == 3
    prog = json.loads(
        Path(
            client.download_artifacts(ens.info.run_id, "programming.json", str(tmp_path))
        ).read_text()
    )
    e = prog["ensemble"]
    assert e["rule"] == "lcb" and len(e["member_u_star"]) == 3
    assert e["robust_value"] == pytest.approx(e["j_mean"] - e["kappa"] * e["j_std"])
    one_prog = json.loads(
        Path(
            client.download_artifacts(one.info.run_id, "programming.json", str(tmp_path / "one"))
        ).read_text()
    )
    assert e["member_u_star"][0] == pytest.approx(one_prog["u_star"])  # member 0 = one model
    assert ens.data.tags["u_star_trust"].split(":")[0] in ("ok", "doubtful")
    assert one.data.tags["u_star_trust"].startswith("unknown")
    assert "regret" in ens.data.tags["mlflow.note.content"]
    files = {a.path for a in client.list_artifacts(ens.info.run_id, "model/member2")}
    assert "model/member2/koopman.pt" in files
    # the logged members, programmed again with the config the run logged: the same u*
    cfg = job_config(store, ens.info.run_id)
    assert cfg.model.ensemble == 3 and cfg.program.robust == "lcb"
    v = validate(cfg)
    settings = ProgramSettings.from_mapping(cfg.program, cfg.seed)
    again = program_ensemble(
        job_members(store, ens), v.system, v.objective, settings, "lcb", cfg.program.kappa
    )
    assert again.u_star == pytest.approx(prog["u_star"], abs=1e-9)
    figs = {a.path for a in client.list_artifacts(ens.info.run_id, "figures")}
    assert "figures/ensemble_landscape.png" in figs


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["model.ensemble=0"], "model.ensemble"),
        (["model.ensemble=2", "program.robust=median"], "program.robust"),
        (["program.kappa=-1"], "program.kappa"),
        (["program.trust_agree=2"], "program.trust_agree"),
        (["program.refused_members=skip"], "program.refused_members"),
        (["model.ensemble=2", "+resume=abc"], "resume"),
        (["model.bootstrap=true"], "model.bootstrap"),
        (["model=dmdc", "model.ensemble=3"], "model.bootstrap"),
    ],
)
def test_bad_ensemble_settings_are_refused_naming_the_key(store, overrides, key):
    with pytest.raises(ConfigError, match=rf"^{key}: "):
        validate(compose_config([*TINY, *overrides, f"tracking.tracking_uri={store}"]))


def _small_data():
    """20 five-step IFFL trajectories: 13 train, 3 val, 4 test."""
    system = IFFL(input_low=0, input_high=10, dt=0.2, x0=[0] * 5)
    return prepare_data(
        lambda system, seed: step_inputs(system, n_trajectories=20, n_steps=5, seed=seed),
        system,
        3,
        4,
        seed=0,
    )


def test_bootstrap_resamples_the_training_trajectories_only():
    data = _small_data()
    boot = bootstrap(data, seed=1)
    assert boot.train.n_trajectories == data.train.n_trajectories
    rows = {tuple(x.ravel()) for x in data.train.X}
    assert all(tuple(x.ravel()) in rows for x in boot.train.X)  # drawn from the training set
    assert len({tuple(x.ravel()) for x in boot.train.X}) < len(rows)  # with replacement
    assert boot.val is data.val and boot.test is data.test and boot.x_scaler is data.x_scaler
    assert not np.array_equal(bootstrap(data, seed=2).train.X, boot.train.X)


def test_the_ensemble_mean_prediction_is_that_of_the_kept_members():
    data = _small_data()
    truth = {split.X[:, 0].tobytes(): split.X for split in (data.val, data.test)}
    exact = SimpleNamespace(predict=lambda x0, U: truth[np.asarray(x0).tobytes()])
    off = SimpleNamespace(predict=lambda x0, U: 3 * truth[np.asarray(x0).tobytes()])
    every, errors = evaluate_ensemble([exact, off, exact], data)
    kept, same = evaluate_ensemble([exact, off, exact], data, kept=[0, 2])
    assert kept.test_error == 0.0 < every.test_error
    assert errors == same and errors[0] == errors[2] == 0.0 < errors[1]


def _programmed(robust=None, **solution) -> Programmed:
    result = ProgramResult(np.zeros(2), np.zeros(5), 0.0, [])
    return Programmed(ss_map=None, facts={}, result=result, solution=solution, robust=robust)


def test_interval_width_of_a_distance_objective_is_relative_to_the_target():
    robust = SimpleNamespace(
        interval=(0.0, 0.5),
        j_mean=1e-9,  # the members reach the target almost exactly: J near 0
        j_std=0.2,
        member_j=np.zeros(3),
        member_u_star=np.zeros((3, 2)),
        u_star=np.zeros(2),
    )
    system = IFFL()
    point = ensemble_facts(robust, system, TargetPoint([0, 1], [3.0, 4.0]))
    assert point["u_star_interval_rel_width"] == pytest.approx(0.5 / 25)
    state = ensemble_facts(robust, system, TargetState(3))
    assert state["u_star_interval_rel_width"] == pytest.approx(0.5 / 1e-9)


def test_trust_names_its_reasons():
    single = u_star_trust(_programmed(u_star_outside_training_hull=1.0), 0.05, 0.6)
    assert single.verdict.startswith("unknown") and "outside the training" in single.tag()
    members = SimpleNamespace(refused={}, member_j=np.zeros(3))  # every member programmed
    wide = _programmed(robust=members, u_star_interval_rel_width=0.3, u_star_members_agree=0.4)
    t = u_star_trust(wide, 0.05, 0.6)
    assert t.verdict == "doubtful" and t.metrics["u_star_trust_ok"] == 0
    assert "30.0% of its mean" in t.tag() and "40% of the members" in t.tag()
    fine = _programmed(robust=members, u_star_interval_rel_width=0.01, u_star_members_agree=1)
    tag = u_star_trust(fine, 0.05, 0.6).tag()
    assert tag.startswith("ok: the members agree (interval 1.0% of its mean, 100% find this u*)")
    assert "bias they all share" in tag  # ok is agreement, not a check against the truth
