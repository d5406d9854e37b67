"""Stage 3: multi-step prediction on held-out trajectories, and where the test inputs leave the
training inputs' hull."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssprog.evaluation import coverage_report, multistep_report, relative_errors
from ssprog.models.koopman import KoopmanModel
from ssprog.stages.data import PreparedData


@dataclass
class Evaluation:
    """Test metrics (with the final validation error and the hull coverage), the test
    predictions, their per-trajectory errors and which lie outside the training hull."""

    metrics: dict[str, float]
    coverage: dict[str, float]
    pred: np.ndarray
    errors: np.ndarray
    outside: np.ndarray

    @property
    def test_error(self) -> float:
        """Mean multi-step relative error over the test trajectories."""
        return float(self.metrics["test_multistep_rel_err"])

    def median_and_worst(self) -> dict[str, int]:
        """Indices of the median-error and the worst test trajectory."""
        e = self.errors
        return {"median": int(np.argsort(e)[len(e) // 2]), "worst": int(np.argmax(e))}


def evaluate_model(model: KoopmanModel, data: PreparedData) -> Evaluation:
    """Predict every test (and validation) trajectory from its initial state alone."""
    std = data.x_scaler.std
    metrics, pred = multistep_report(model, data.test, std, prefix="test")
    val_metrics, _ = multistep_report(model, data.val, std, prefix="val_final")
    metrics["val_final_multistep_rel_err"] = val_metrics["val_final_multistep_rel_err"]
    errors = relative_errors(pred, data.test.X)
    coverage, outside = coverage_report(data.train.U, data.test.U, errors)
    return Evaluation(metrics, coverage, pred, errors, outside)
