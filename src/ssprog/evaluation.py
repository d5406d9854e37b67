"""Multi-step prediction error of a model on held-out trajectories."""

from __future__ import annotations

import numpy as np

from ssprog.data.trajectories import TrajectoryData
from ssprog.models.koopman import KoopmanModel


def relative_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """||X_pred - X_true||_F / ||X_true||_F per trajectory (arrays (N, T + 1, n))."""
    return np.linalg.norm(pred - true, axis=(1, 2)) / np.linalg.norm(true, axis=(1, 2))


def multistep_report(model: KoopmanModel, data: TrajectoryData, train_std: np.ndarray,
                     prefix: str = "test") -> tuple[dict[str, float], np.ndarray]:
    """Predict every trajectory from its initial state alone and summarise the errors.

    Returns metrics (mean / median / max relative error, per-state relative error and per-state
    RMSE divided by the training std of that state) and the predictions (N, T + 1, n).
    """
    pred = model.predict(data.X[:, 0], data.U)
    if not np.isfinite(pred).all():
        return {f"{prefix}_multistep_rel_err": float("inf")}, pred
    err = relative_errors(pred, data.X)
    metrics = {
        f"{prefix}_multistep_rel_err": float(err.mean()),
        f"{prefix}_multistep_rel_err_median": float(np.median(err)),
        f"{prefix}_multistep_rel_err_max": float(err.max()),
    }
    diff = pred - data.X
    for i, name in enumerate(data.state_names):
        per = np.linalg.norm(diff[..., i], axis=1) / np.maximum(
            np.linalg.norm(data.X[..., i], axis=1), 1e-12)
        metrics[f"{prefix}_multistep_rel_err_{name}"] = float(per.mean())
        metrics[f"{prefix}_multistep_nrmse_{name}"] = float(
            np.sqrt(np.mean(diff[..., i] ** 2)) / train_std[i])
    return metrics, pred
