"""The MLflow pyfunc model: bad input frames and params are refused naming the column or param;
the logged model carries the ssprog source and a declared signature (no int-schema warning)."""

from __future__ import annotations

import warnings

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import compose_config
from runstate import DMDC, only_run

from ssprog.mlflow_model import MAX_STEPS, KoopmanPyfunc
from ssprog.pipeline import run_job

STATES, INPUTS = ["x0", "x1"], ["u0"]
COLS = [*STATES, *INPUTS]


class _Hold:
    """A stand-in model: every state stays where it starts."""

    def predict(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.repeat(x0[:, None], u.shape[1] + 1, axis=1)


@pytest.fixture
def pyfunc() -> KoopmanPyfunc:
    m = KoopmanPyfunc()
    m.state_names, m.input_names, m.model = STATES, INPUTS, _Hold()
    return m


def _frame(*rows) -> pd.DataFrame:
    return pd.DataFrame(list(rows), columns=COLS)


def test_a_good_frame_gives_trajectories(pyfunc):
    out = pyfunc.predict(None, _frame([1, 2, 0.5], [3.0, 4.0, 1.0]), params={"n_steps": 4})
    assert list(out.columns) == ["case", "step", *STATES] and len(out) == 10
    assert out["case"].tolist() == [0] * 5 + [1] * 5 and out["step"].tolist()[:5] == [0, 1, 2, 3, 4]
    assert len(pyfunc.predict(None, _frame([1, 2, 0.5]))) == 100  # default 99 steps


@pytest.mark.parametrize(
    ("frame", "message"),
    [
        (_frame([1, np.nan, 0.5]), "model input column 'x1': 1 value(s) not finite (NaN or inf), "),
        (_frame([1, 2, 0.5], [1, 2, np.inf]), "model input column 'u0': 1 value(s) not finite"),
        (_frame([1, 2, -np.inf]), "model input column 'u0': 1 value(s) not finite"),
        (_frame(), "model input: no rows"),
        (_frame([1, 2, "fast"]), "model input column 'u0': not numeric ("),
        (_frame([1, 2, True]), "model input column 'u0': not numeric"),
        (pd.DataFrame([[1.0, 2.0]], columns=["x0", "x1"]), "model input lacks columns ['u0']"),
        ([[1.0, 2.0, 0.5]], "model input: expected a pandas DataFrame"),
    ],
    ids=["nan", "inf", "-inf", "empty", "text", "bool", "missing", "list"],
)
def test_a_bad_frame_is_refused_naming_the_column(pyfunc, frame, message):
    with pytest.raises(ValueError) as err:
        pyfunc.predict(None, frame)
    assert str(err.value).startswith(message), str(err.value)


def test_a_nan_names_its_row(pyfunc):
    frame = _frame([1, 2, 0.5], [1, 2, 0.5], [np.nan, 2, 0.5])
    with pytest.raises(ValueError, match=r"'x0': 1 value\(s\) not finite .*first in row 2$"):
        pyfunc.predict(None, frame)


@pytest.mark.parametrize(
    ("n_steps", "message"),
    [
        (-5, "n_steps: must be between 1 and 100000, got -5"),
        (0, "n_steps: must be between 1 and 100000, got 0"),
        (MAX_STEPS + 1, f"n_steps: must be between 1 and {MAX_STEPS}, got {MAX_STEPS + 1}"),
        (2.5, "n_steps: must be a whole number of steps, got 2.5"),
        (float("nan"), "n_steps: must be a whole number of steps, got nan"),
        ("ten", "n_steps: must be a whole number of steps, got 'ten'"),
        (True, "n_steps: must be a whole number of steps, got True"),
        (None, "n_steps: must be a whole number of steps, got None"),
    ],
)
def test_a_bad_n_steps_is_refused_naming_it(pyfunc, n_steps, message):
    with pytest.raises(ValueError) as err:
        pyfunc.predict(None, _frame([1, 2, 0.5]), params={"n_steps": n_steps})
    assert str(err.value) == message


def test_n_steps_as_a_whole_number_in_any_form(pyfunc):
    for n in (3, np.int64(3), 3.0, "3"):
        assert len(pyfunc.predict(None, _frame([1, 2, 0.5]), params={"n_steps": n})) == 4


@pytest.mark.slow
def test_the_logged_model_vendors_ssprog_declares_its_schema_and_checks_input(store, tmp_path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_job(compose_config(["experiment=tiny", *DMDC, f"tracking.tracking_uri={store}",
                                "tracking.log_model=true"]))  # fmt: skip
    assert not [w for w in caught if "integer column" in str(w.message)]
    rid = only_run(store).info.run_id
    mlflow.set_tracking_uri(store)
    local = mlflow.artifacts.download_artifacts(f"runs:/{rid}/koopman_model", dst_path=tmp_path)
    requirements = (tmp_path / "koopman_model" / "requirements.txt").read_text().split()
    assert not [r for r in requirements if r.split("=")[0].strip().lower() == "ssprog"]
    assert {r.split("==")[0] for r in requirements} >= {"torch", "numpy", "scipy", "pandas"}
    code = tmp_path / "koopman_model" / "code" / "ssprog"
    assert (code / "models" / "serialize.py").is_file() and not list(code.rglob("*.pyc"))

    model = mlflow.pyfunc.load_model(local)
    sig = model.metadata.signature.to_dict()
    assert '"type": "long", "name": "case"' in sig["outputs"]
    cols = ["x0", "x1", "x2", "x3", "x4", "u0", "u1"]
    readme = pd.DataFrame([[0, 0, 0, 0, 0, 2.0, 8.0]], columns=cols)  # the README's example
    pred = model.predict(readme, params={"n_steps": 99})
    assert pred.shape == (100, 7) and np.isfinite(pred.to_numpy()).all()
    bad = readme.assign(x3=np.nan)
    with pytest.raises(ValueError, match="^model input column 'x3': 1 value"):
        model.predict(bad)
    with pytest.raises(ValueError, match="^model input: no rows"):
        model.predict(readme.iloc[:0])
    with pytest.raises(ValueError, match="^n_steps: must be between 1 and"):
        model.predict(readme, params={"n_steps": -1})
