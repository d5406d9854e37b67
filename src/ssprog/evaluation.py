"""Multi-step prediction error of a model on held-out trajectories."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from ssprog.data.trajectories import TrajectoryData
from ssprog.models.koopman import KoopmanModel


def relative_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """||X_pred - X_true||_F / ||X_true||_F per trajectory (arrays (N, T + 1, n))."""
    return np.linalg.norm(pred - true, axis=(1, 2)) / np.linalg.norm(true, axis=(1, 2))


def multistep_report(
    model: KoopmanModel, data: TrajectoryData, train_std: np.ndarray, prefix: str = "test"
) -> tuple[dict[str, float], np.ndarray]:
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
            np.linalg.norm(data.X[..., i], axis=1), 1e-12
        )
        metrics[f"{prefix}_multistep_rel_err_{name}"] = float(per.mean())
        metrics[f"{prefix}_multistep_nrmse_{name}"] = float(
            np.sqrt(np.mean(diff[..., i] ** 2)) / train_std[i]
        )
    return metrics, pred


def outside_input_hull(train_U: np.ndarray, U: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Per trajectory of ``U`` (N, T, m): does any of its inputs lie outside the convex hull of
    all training inputs ``train_U`` (N', T', m)? (An interval for one input; an input held at
    one value in training is checked on its own; too few or flat training inputs for a hull
    fall back to their bounding box.)"""
    pts = np.unique(train_U.reshape(-1, train_U.shape[-1]), axis=0)
    q = U.reshape(-1, U.shape[-1])
    varied = np.ptp(pts, axis=0) > 0
    out = np.any((q[:, ~varied] != pts[0, ~varied]), axis=1)  # a fixed input moved
    pts, q = pts[:, varied], q[:, varied]
    if pts.shape[1] == 1:
        out |= (q[:, 0] < pts[:, 0].min() - tol) | (q[:, 0] > pts[:, 0].max() + tol)
    elif pts.shape[1] > 1:
        slack = tol * max(np.abs(pts).max(), 1.0)
        try:
            eq = ConvexHull(pts).equations  # inside: normal @ q + offset <= 0 for every facet
            out |= np.any(q @ eq[:, :-1].T + eq[:, -1] > slack, axis=1)
        except QhullError:  # too few or flat training inputs: their bounding box instead
            out |= np.any((q < pts.min(0) - slack) | (q > pts.max(0) + slack), axis=1)
    return out.reshape(U.shape[:-1]).any(axis=1)


def coverage_report(
    train_U: np.ndarray, U: np.ndarray, errors: np.ndarray, prefix: str = "test"
) -> tuple[dict[str, float], np.ndarray]:
    """How much of the multi-step error comes from extrapolation in the input: the share of
    trajectories with inputs outside the training inputs' hull, and the mean error inside
    and outside it (only where there are such trajectories). Returns metrics and the flags."""
    out = outside_input_hull(train_U, U)
    metrics = {f"{prefix}_frac_outside_input_hull": float(out.mean())}
    for flag, name in ((False, "inside"), (True, "outside")):
        if np.any(out == flag):
            metrics[f"{prefix}_multistep_rel_err_{name}_hull"] = float(errors[out == flag].mean())
    return metrics, out
