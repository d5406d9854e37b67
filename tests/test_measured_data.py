"""Measured data from CSV: a round trip through the pipeline, and every bad file refused early."""

from __future__ import annotations

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import compose_config

from ssprog.config.validate import ConfigError, validate
from ssprog.data import step_inputs
from ssprog.data.measured import DataFileError, read_trajectories_csv, write_trajectories_csv
from ssprog.pipeline import run_job
from ssprog.systems import IFFL

# experiment=tiny also sizes the step-input generator, so the measured-data jobs spell out
# the rest of it
SMALL = [
    "trainer=tiny",
    "model.n_lift_x=4",
    "model.n_lift_u=2",
    "model.width=16",
    "model.depth=1",
    "model.horizon=5",
    "optimizer.lr=3e-3",
    "program.n_grid=5",
    "program.verify.true_grid=9",
    "program.verify.n_refine=1",
    "program.verify.n_random=3",
    "torch_threads=1",
]


@pytest.fixture
def small(store):
    return [*SMALL, f"tracking.tracking_uri={store}"]


@pytest.fixture
def iffl():
    return IFFL(input_low=0, input_high=10, dt=0.2, x0=[0] * 5)


@pytest.fixture
def csv_file(tmp_path, iffl):
    data = step_inputs(iffl, n_trajectories=12, n_steps=30, seed=4)
    path = tmp_path / "measured.csv"
    write_trajectories_csv(data, path)
    return data, path


def test_round_trip_is_exact(csv_file, iffl):
    data, path = csv_file
    back = read_trajectories_csv(iffl, path)
    np.testing.assert_array_equal(back.X, data.X)
    np.testing.assert_array_equal(back.U, data.U)


def _cell(column, row, value):
    """An edit writing ``value`` (any type) into one cell."""

    def edit(df):
        df[column] = df[column].astype(object)
        df.loc[row, column] = value

    return edit


def _broken(path, tmp_path, edit):
    df = pd.read_csv(path)
    edit(df)
    out = tmp_path / "broken.csv"
    df.to_csv(out, index=False)
    return out


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda df: df.drop(columns=["x3"], inplace=True), r"missing columns \['x3'\]"),
        (lambda df: df.loc.__setitem__((5, "u1"), np.nan), "NaN or inf in column 'u1'"),
        (lambda df: df.loc.__setitem__((3, "time"), df.loc[2, "time"]), "duplicated time"),
        (lambda df: df.loc.__setitem__((3, "time"), 0.0), "not increasing"),
        (lambda df: df.__setitem__("time", df["time"] * 2), "not sampled every system.dt=0.2"),
        (lambda df: df.drop(index=[0], inplace=True), "differ in length"),
        # issue 18: every row is used or named, a bad cell is named with its row
        (
            _cell("trajectory", slice(90, 119), ""),  # trajectory 3 loses its id
            r"30 row\(s\) without a 'trajectory' id \(first: data row 92\)",
        ),
        (
            _cell("x1", 6, "1,5"),
            r"'1,5' in column 'x1' \(data row 8\) is not a number \(decimal commas are not read",
        ),
        (_cell("time", 6, "abc"), r"'abc' in column 'time' \(data row 8\) is not a number$"),
        (
            _cell("x1", 6, 1e300),
            r"value 1e\+300 in column 'x1' \(data row 8\) is too large \(\|value\| > 1e\+18",
        ),
        (
            lambda df: df.drop(index=df.index[df["time"] > 0], inplace=True),
            "trajectory 0 has 1 sample; at least 2 are needed",
        ),
        (lambda df: df.drop(index=df.index, inplace=True), r"no data rows \(only a header\)$"),
    ],
)
def test_bad_files_are_named_with_the_problem(csv_file, tmp_path, iffl, edit, message):
    _, path = csv_file
    bad = _broken(path, tmp_path, edit)
    with pytest.raises(DataFileError, match=message) as info:
        read_trajectories_csv(iffl, bad)
    assert str(bad) in str(info.value)


def test_missing_or_unreadable_file(tmp_path, iffl):
    with pytest.raises(DataFileError, match="no such data file"):
        read_trajectories_csv(iffl, tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(DataFileError, match="not a readable CSV"):
        read_trajectories_csv(iffl, tmp_path / "empty.csv")


def test_a_directory_or_semicolons_are_named(tmp_path, csv_file, iffl):
    with pytest.raises(DataFileError, match="is a directory, not a data file$"):
        read_trajectories_csv(iffl, tmp_path)
    _, path = csv_file
    semi = tmp_path / "semicolons.csv"
    pd.read_csv(path).to_csv(semi, sep=";", index=False)
    with pytest.raises(DataFileError, match=r"missing columns .* looks ';'-separated"):
        read_trajectories_csv(iffl, semi)


def test_a_text_cell_is_a_config_error_not_a_traceback(csv_file, tmp_path, small):
    """It used to escape validation as pandas' ValueError."""
    _, path = csv_file
    bad = _broken(path, tmp_path, _cell("time", 6, "abc"))
    cfg = compose_config([*small, "dataset=csv", f"dataset.generator.path={bad}"])
    with pytest.raises(ConfigError, match=r"^dataset.generator.path: .*'abc' in column 'time'"):
        validate(cfg)


def test_bad_file_fails_validation_before_any_run(csv_file, tmp_path, small):
    _, path = csv_file
    bad = _broken(path, tmp_path, lambda df: df.drop(columns=["u0"], inplace=True))
    cfg = compose_config([*small, "dataset=csv", f"dataset.generator.path={bad}"])
    with pytest.raises(ConfigError, match=r"dataset.generator.path: .*missing columns \['u0'\]"):
        validate(cfg)
    cfg = compose_config(
        [*small, "dataset=csv", f"dataset.generator.path={path}", "dataset.n_test=11"]
    )
    with pytest.raises(ConfigError, match="dataset.n_test"):
        validate(cfg)


@pytest.mark.slow
def test_pipeline_runs_on_measured_data(csv_file, small, store):
    _, path = csv_file
    cfg = compose_config(
        [
            *small,
            "dataset=csv",
            f"dataset.generator.path={path}",
            "dataset.n_val=2",
            "dataset.n_test=4",
        ]
    )
    assert np.isfinite(run_job(cfg))
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.params["dataset.generator.path"] == str(path)
    assert "regret" in run.data.metrics
