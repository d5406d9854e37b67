"""LightningModule wrapping a `DeepKoopman` network: loss, multi-step validation, optimiser."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch

from ssprog.data.trajectories import Standardizer
from ssprog.models.deepdmd import DeepKoopman
from ssprog.training.outcome import TrainingDiverged


class KoopmanLitModule(L.LightningModule):
    """Trains ``net`` on scaled windows; validates by 99-step relative error in physical units."""

    def __init__(
        self,
        net: DeepKoopman,
        optimizer: Callable,
        x_scaler: Standardizer,
        scheduler: Callable | None = None,
        monitor: str = "val_multistep_rel_err",
        diverge_patience: int = 1,
        reuse_lifts: bool = False,
    ):
        super().__init__()
        self.net, self.optimizer_factory, self.scheduler_factory = net, optimizer, scheduler
        self.x_scaler, self.monitor = x_scaler, monitor
        self.diverge_patience = diverge_patience
        self.reuse_lifts = reuse_lifts  # `DeepKoopman.loss`: lift each window once
        self._exploded: list[int] = []  # consecutive epochs whose validation rollouts overflowed
        self._val_finite = True
        self._reset_sums()

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        z, v = batch
        terms = self.net.loss(z, v, reuse_lifts=True) if self.reuse_lifts else self.net.loss(z, v)
        if not torch.isfinite(terms["loss"]):
            raise TrainingDiverged(
                f"non-finite training loss at epoch {self.current_epoch} (step {self.global_step})"
            )
        n = z.shape[0]  # epoch means summed here: per-step log calls took ~45% of an epoch
        for k, t in terms.items():
            self._sums[k] = self._sums.get(k, 0.0) + float(t.detach()) * n
        self._count += n
        return terms["loss"]

    def _reset_sums(self) -> None:
        self._sums: dict[str, float] = {}
        self._count = 0

    def on_train_epoch_end(self) -> None:
        if self._count:
            self.log_dict({f"train_{k}": v / self._count for k, v in self._sums.items()})
        self._reset_sums()

    def multistep_error(self, z: torch.Tensor, v: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Mean over trajectories of ||X_pred - X||_F / ||X||_F, physical units, all steps."""
        pred = self.x_scaler.inverse(self.net.rollout(z[:, 0], v))
        pred = torch.cat([x[:, :1], pred], dim=1)
        norm = torch.linalg.vector_norm
        return (norm(pred - x, dim=(1, 2)) / norm(x, dim=(1, 2))).mean()

    def on_validation_epoch_start(self) -> None:
        self._val_finite = True

    def validation_step(self, batch, batch_idx: int) -> None:
        err = self.multistep_error(*batch)
        if not torch.isfinite(err):  # exploding long rollouts: logged as inf, counted per epoch
            self._val_finite = False
            err = torch.full_like(err, float("inf"))
        self.log("val_multistep_rel_err", err, prog_bar=True, batch_size=batch[0].shape[0])

    def on_validation_epoch_end(self) -> None:
        """Fail after ``diverge_patience`` epochs in a row whose validation rollouts overflow
        (an early model's long rollouts can, while its training loss is fine; 1: at once)."""
        self._exploded = [] if self._val_finite else [*self._exploded, self.current_epoch]
        if len(self._exploded) >= self.diverge_patience:
            first, last = self._exploded[0], self._exploded[-1]
            when = f"at epoch {last}" if first == last else f"in epochs {first}-{last}"
            raise TrainingDiverged(
                f"non-finite validation multi-step error {when} "
                "(predictions exploded; trainer.diverge_patience="
                f"{self.diverge_patience})"
            )

    def test_step(self, batch, batch_idx: int) -> None:
        self.log(
            "test_multistep_rel_err_f32", self.multistep_error(*batch), batch_size=batch[0].shape[0]
        )

    def configure_optimizers(self):
        opt = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return opt
        sched = self.scheduler_factory(optimizer=opt)
        return {
            "optimizer": opt,
            "lr_scheduler": {"scheduler": sched, "monitor": self.monitor, "interval": "epoch"},
        }
