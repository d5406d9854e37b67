"""The estimator contract: what every model choice (`model._target_`) implements, so that the
job never probes an estimator for optional methods."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from ssprog.data.trajectories import Standardizer, TrajectoryData
    from ssprog.models.koopman import KoopmanModel
    from ssprog.systems.base import System
    from ssprog.training.setup import TrainingSetup


@runtime_checkable
class Estimator(Protocol):
    """A Koopman estimator with control.

    ``iterative`` estimators train by epochs (they log training curves and checkpoints);
    the others are fitted in closed form."""

    iterative: bool

    def prepare(
        self, train: TrajectoryData, x_scaler: Standardizer, u_scaler: Standardizer, system: System
    ) -> dict[str, float]:
        """Everything the estimator takes from the training data and the system before its fit
        (fixed dictionaries, conserved totals, rest states); returns facts to log."""
        ...

    def fit(
        self,
        train: TrajectoryData,
        x_scaler: Standardizer,
        u_scaler: Standardizer,
        *,
        val: TrajectoryData | None = None,
        test: TrajectoryData | None = None,
        setup: TrainingSetup | None = None,
    ) -> dict[str, Any]:
        """Fit on the training trajectories; returns facts about the fit."""
        ...

    def to_koopman(self, x_scaler: Standardizer, u_scaler: Standardizer) -> KoopmanModel:
        """The fitted model as a float64 `KoopmanModel` in physical units."""
        ...


class ClosedForm:
    """Mixin for estimators fitted in closed form: nothing to prepare, no epochs."""

    iterative = False

    def prepare(
        self, train: TrajectoryData, x_scaler: Standardizer, u_scaler: Standardizer, system: System
    ) -> dict[str, float]:
        """Nothing to take from the data before the fit (dictionaries are fitted in `fit`)."""
        return {}
