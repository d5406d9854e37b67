"""Measurement noise (``dataset.noise``): seeded, of the requested scale, on the training and
validation states only (the test trajectories stay noise-free), nothing changed at zero noise,
and its config errors."""

from __future__ import annotations

import functools
import logging

import mlflow
import numpy as np
import pytest
from conftest import compose_config

from ssprog.config.validate import ConfigError, validate
from ssprog.data import step_inputs
from ssprog.data.noise import noise_std, with_noise
from ssprog.loop.settings import loop_settings
from ssprog.pipeline import run_job
from ssprog.stages.data import prepare_data
from ssprog.systems import IFFL

SYSTEM = IFFL(input_low=0, input_high=10, dt=0.2)
SOURCE = functools.partial(step_inputs, n_trajectories=20, n_steps=100)


@pytest.fixture(scope="module")
def clean():
    return SOURCE(system=SYSTEM, seed=1)


def test_noise_is_seeded_and_has_the_requested_scale(clean):
    noisy = with_noise(clean, 0.05, "relative", seed=3)
    np.testing.assert_array_equal(with_noise(clean, 0.05, "relative", seed=3).X, noisy.X)
    assert not np.allclose(with_noise(clean, 0.05, "relative", seed=4).X, noisy.X)
    np.testing.assert_array_equal(noisy.U, clean.U)  # inputs are set, not measured
    state_std = clean.X.reshape(-1, 5).std(0)
    eps = (noisy.X - clean.X).reshape(-1, 5)  # 2000 draws per state: std within ~2%
    np.testing.assert_allclose(eps.std(0), 0.05 * state_std, rtol=0.06)
    assert (np.abs(eps.mean(0)) < 4 * 0.05 * state_std / np.sqrt(len(eps))).all()
    eps = (with_noise(clean, 0.2, "absolute", seed=3).X - clean.X).reshape(-1, 5)
    np.testing.assert_allclose(eps.std(0), 0.2, rtol=0.06)
    with pytest.raises(ValueError, match="dataset.noise_kind"):
        noise_std(clean.X, 0.1, "multiplicative")


def test_test_trajectories_stay_noise_free_and_zero_noise_changes_nothing(clean):
    plain = prepare_data(SOURCE, SYSTEM, 4, 6, seed=1)
    for part in ("train", "val", "test"):  # bit-identical to the noise-free stage
        np.testing.assert_array_equal(
            getattr(plain, part).X, clean.subset(getattr(plain.split, part)).X
        )
    zero = prepare_data(SOURCE, SYSTEM, 4, 6, seed=1, noise=0.0)
    np.testing.assert_array_equal(zero.train.X, plain.train.X)
    assert zero.noise_std is None and zero.noise_note() is None
    np.testing.assert_array_equal(zero.x_scaler.std, plain.x_scaler.std)
    noisy = prepare_data(SOURCE, SYSTEM, 4, 6, seed=1, noise=0.1)
    np.testing.assert_array_equal(noisy.split.test, plain.split.test)
    np.testing.assert_array_equal(noisy.test.X, plain.test.X)
    assert (noisy.train.X != plain.train.X).all() and (noisy.val.X != plain.val.X).all()
    np.testing.assert_array_equal(noisy.train.U, plain.train.U)
    np.testing.assert_allclose(noisy.noise_std, 0.1 * clean.X.reshape(-1, 5).std(0))
    assert not np.allclose(noisy.x_scaler.std, plain.x_scaler.std)  # fitted on what is measured
    assert "noise of 0.1 x each state's std" in noisy.noise_note()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["dataset.noise=-0.01"], "dataset.noise: must be >= 0, got -0.01"),
        (["dataset.noise=nan"], "dataset.noise: must be a finite number, got nan"),
        (["dataset.noise=inf"], "dataset.noise: must be a finite number, got inf"),
        (
            ["dataset.noise_kind=multiplicative"],
            "dataset.noise_kind: must be one of relative, absolute, got 'multiplicative'",
        ),
        (  # refused before the file is read: it does not exist
            ["dataset=csv", "dataset.generator.path=/no/such.csv", "dataset.noise=0.05"],
            "dataset.noise: 0.05 adds simulated noise, but dataset=csv data are measured",
        ),
        (
            ["dataset.noise=0.05", "model.rest_weight=1"],
            "dataset.noise: 0.05: noisy trajectories never end at rest",
        ),
    ],
)
def test_bad_noise_settings_name_the_key(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate(compose_config(["experiment=tiny", *overrides]))
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


def test_the_loop_refuses_noise_it_would_not_add():
    cfg = compose_config(["loop=default", "experiment=tiny", "model.ensemble=2"])
    loop_settings(cfg)
    cfg.dataset.noise = 0.05
    with pytest.raises(ConfigError, match="^dataset.noise: 0.05: ssprog-loop does not add"):
        loop_settings(cfg)


@pytest.mark.slow
def test_noisy_tiny_job_logs_the_noise_and_says_the_test_is_noise_free(tiny, caplog):
    with caplog.at_level(logging.INFO):
        run_job(compose_config([*tiny, "model=dmdc", "dataset.noise=0.05"]))
    client = mlflow.MlflowClient(tiny[1].split("=", 1)[1])
    run = client.get_run(mlflow.last_active_run().info.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["dataset.noise"] == "0.05"
    assert run.data.params["dataset.noise_kind"] == "relative"
    assert {f"dataset_noise_std_x{i}" for i in range(5)} <= set(run.data.metrics)
    note = run.data.tags["mlflow.note.content"]
    assert "noise-free test trajectories; training / validation states with Gaussian" in note
    assert any("the test trajectories are noise-free" in r.getMessage() for r in caplog.records)
