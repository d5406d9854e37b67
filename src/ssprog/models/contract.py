"""The estimator contract: what every model choice (`model._target_`) implements, so that the
job never probes an estimator for optional methods."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from ssprog.data.trajectories import Standardizer, TrajectoryData
    from ssprog.models.koopman import KoopmanModel
    from ssprog.systems.base import System


@dataclass
class TrainingSetup:
    """Training settings (the config schema holds their defaults); closed-form estimators
    ignore them.

    ``optimizer`` / ``scheduler`` are partial torch constructors (``_partial_`` configs);
    ``upload_checkpoint`` receives the last checkpoint every ``upload_every`` epochs."""

    optimizer: Callable
    scheduler: Callable | None
    trainer: Mapping[str, Any]
    batch_size: int
    seed: int
    ckpt_dir: Path
    logger: Any = None
    resume_from: Path | None = None
    callbacks: Sequence[Any] = ()
    upload_checkpoint: Callable[[Path], None] | None = None
    upload_every: int = 1


#: the estimator classes a model file may name (`registered`): loading never runs other code
ESTIMATORS: dict[str, type] = {}


def registered(cls: type) -> type:
    """Class decorator: ``cls`` may be named by saved model files (`ssprog.models.serialize`)."""
    ESTIMATORS[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return cls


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
