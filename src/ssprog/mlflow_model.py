"""MLflow pyfunc for a saved Koopman model, logged as *models from code* (no pickled objects):
MLflow executes this file at load time and reads the weights with torch ``weights_only``. The
ssprog package is vendored into the model (``code/ssprog``), never installed by name."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import mlflow.pyfunc
import numpy as np
import pandas as pd
import torch
from mlflow.models import set_model

DEFAULT_STEPS = 99
MAX_STEPS = 100_000  # a bound on one request's work and memory


def n_steps_param(params: Mapping[str, Any] | None) -> int:
    """``params["n_steps"]`` (default `DEFAULT_STEPS`) as a whole number in [1, `MAX_STEPS`];
    ValueError naming ``n_steps`` otherwise."""
    raw = (params or {}).get("n_steps", DEFAULT_STEPS)
    value: Any = raw
    if isinstance(raw, str) and raw.strip().lstrip("+-").isdigit():
        value = int(raw)
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not np.isfinite(value)
        or value != int(value)
    ):
        raise ValueError(f"n_steps: must be a whole number of steps, got {raw!r}")
    if not 1 <= int(value) <= MAX_STEPS:
        raise ValueError(f"n_steps: must be between 1 and {MAX_STEPS}, got {int(value)}")
    return int(value)


def checked_columns(model_input: Any, columns: Sequence[str]) -> np.ndarray:
    """``columns`` of the input frame as a float array (rows, columns); ValueError naming what
    is wrong: not a frame, no rows, a missing, non-numeric or non-finite column."""
    if not isinstance(model_input, pd.DataFrame):
        raise ValueError(
            f"model input: expected a pandas DataFrame with columns {list(columns)}, "
            f"got {type(model_input).__name__}"
        )
    missing = [c for c in columns if c not in model_input.columns]
    if missing:
        raise ValueError(f"model input lacks columns {missing} (needs {list(columns)})")
    if len(model_input) == 0:
        raise ValueError(f"model input: no rows (one row per case, columns {list(columns)})")
    out = np.empty((len(model_input), len(columns)))
    for j, c in enumerate(columns):
        col = model_input[c]
        if isinstance(col, pd.DataFrame):
            raise ValueError(f"model input column {c!r}: appears more than once")
        if pd.api.types.is_bool_dtype(col):
            raise ValueError(f"model input column {c!r}: not numeric (bool)")
        try:
            out[:, j] = col.to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"model input column {c!r}: not numeric ({col.dtype})") from None
        bad = ~np.isfinite(out[:, j])
        if bad.any():
            first = model_input.index[int(np.argmax(bad))]
            raise ValueError(
                f"model input column {c!r}: {int(bad.sum())} value(s) not finite "
                f"(NaN or inf), first in row {first!r}"
            )
    return out


class KoopmanPyfunc(mlflow.pyfunc.PythonModel):
    """Input: one row per case with the initial state (state columns) and a constant input
    (input columns), all finite. Params: ``n_steps`` (default 99, 1 to `MAX_STEPS`). Output:
    predicted trajectories in long form (case, step, states...). Bad input: ValueError naming
    the column or param."""

    def load_context(self, context) -> None:
        from ssprog.models.serialize import load_model

        path = context.artifacts["model"]
        blob = torch.load(path, weights_only=True, map_location="cpu")
        self.state_names, self.input_names = blob["state_names"], blob["input_names"]
        self.model = load_model(path)

    def predict(self, context, model_input: pd.DataFrame, params: dict | None = None):
        n_steps = n_steps_param(params)
        values = checked_columns(model_input, [*self.state_names, *self.input_names])
        x0, u = values[:, : len(self.state_names)], values[:, len(self.state_names) :]
        pred = self.model.predict(x0, np.repeat(u[:, None], n_steps, axis=1))
        n, t, _ = pred.shape
        out = pd.DataFrame(pred.reshape(n * t, -1), columns=self.state_names)
        out.insert(0, "step", np.tile(np.arange(t), n))
        out.insert(0, "case", np.repeat(np.arange(n), t))
        return out


set_model(KoopmanPyfunc())
