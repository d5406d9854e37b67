"""Stage 2: prepare and fit an estimator (`ssprog.models.contract.Estimator`) on the training
trajectories; the result is a float64 `KoopmanModel`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ssprog.models.contract import Estimator, TrainingSetup
from ssprog.models.koopman import KoopmanModel
from ssprog.stages.data import PreparedData
from ssprog.systems.base import System

MetricsHook = Callable[[dict[str, float]], None]


@dataclass
class Fitted:
    """The fitted estimator, its `KoopmanModel` and the facts of the fit (numbers only)."""

    estimator: Estimator
    model: KoopmanModel
    info: dict[str, Any]

    def metrics(self) -> dict[str, float]:
        """The numeric facts of the fit (best score, epochs, residuals, ...)."""
        return {
            k: float(v)
            for k, v in self.info.items()
            if isinstance(v, (int, float, bool)) and not isinstance(v, str)
        }


def fit_model(
    estimator: Estimator,
    data: PreparedData,
    system: System,
    setup: TrainingSetup | None = None,
    on_metrics: MetricsHook | None = None,
) -> Fitted:
    """``estimator.prepare`` (its facts go to ``on_metrics`` at once), ``fit`` and
    ``to_koopman``."""
    facts = estimator.prepare(data.train, data.x_scaler, data.u_scaler, system)
    if facts and on_metrics is not None:
        on_metrics(facts)
    info = estimator.fit(
        data.train, data.x_scaler, data.u_scaler, val=data.val, test=data.test, setup=setup
    )
    return Fitted(estimator, estimator.to_koopman(data.x_scaler, data.u_scaler), info)
