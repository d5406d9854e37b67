"""MLflow pyfunc for a saved Koopman model, logged as *models from code* (no pickled objects):
MLflow executes this file at load time and reads the weights with torch ``weights_only``."""

from __future__ import annotations

import mlflow.pyfunc
import numpy as np
import pandas as pd
import torch
from mlflow.models import set_model


class KoopmanPyfunc(mlflow.pyfunc.PythonModel):
    """Input: one row per case with the initial state (state columns) and a constant input
    (input columns). Params: ``n_steps`` (default 99). Output: predicted trajectories in long
    form (case, step, states...)."""

    def load_context(self, context) -> None:
        from ssprog.models.serialize import load_model

        path = context.artifacts["model"]
        blob = torch.load(path, weights_only=True, map_location="cpu")
        self.state_names, self.input_names = blob["state_names"], blob["input_names"]
        self.model = load_model(path)

    def predict(self, context, model_input: pd.DataFrame, params: dict | None = None):
        n_steps = int((params or {}).get("n_steps", 99))
        missing = [c for c in self.state_names + self.input_names if c not in model_input]
        if missing:
            raise ValueError(f"model input lacks columns {missing}")
        x0 = model_input[self.state_names].to_numpy(float)
        u = model_input[self.input_names].to_numpy(float)
        pred = self.model.predict(x0, np.repeat(u[:, None], n_steps, axis=1))
        n, t, _ = pred.shape
        out = pd.DataFrame(pred.reshape(n * t, -1), columns=self.state_names)
        out.insert(0, "step", np.tile(np.arange(t), n))
        out.insert(0, "case", np.repeat(np.arange(n), t))
        return out


set_model(KoopmanPyfunc())
