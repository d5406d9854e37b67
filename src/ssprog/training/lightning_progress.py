"""Lightning's side of training progress (`ssprog.training.progress`): the plain line every
few epochs that replaces the bar where it would flood a log."""

from __future__ import annotations

import logging
from typing import Any

import lightning as L

from ssprog.training.progress import every_n_epochs, log, quiet_lightning, use_progress_bar


class EpochLines(L.Callback):
    """One log line every ``every`` epochs (and after the first and the last): the epoch, the
    mean training loss and the validation metric ``monitor``."""

    def __init__(self, every: int, monitor: str, logger: logging.Logger = log) -> None:
        self.every, self.monitor, self.logger = max(int(every), 1), monitor, logger
        self._shown = -1

    def line(self, epoch: int, max_epochs: int | None, metrics: dict[str, Any]) -> str:
        """The text for ``epoch`` epochs done (``metrics``: Lightning's callback metrics)."""
        of = f"/{max_epochs}" if max_epochs and max_epochs > 0 else ""
        parts = [f"epoch {epoch}{of}"]
        for name in ("train_loss", self.monitor):
            if name in metrics:
                parts.append(f"{name} {float(metrics[name]):.4g}")
        return "  ".join(parts)

    def _show(self, trainer: L.Trainer) -> None:
        done, metrics = trainer.current_epoch, dict(trainer.callback_metrics)
        if done == self._shown or not metrics:
            return
        self._shown = done
        self.logger.info("%s", self.line(done, trainer.max_epochs, metrics))

    # the module logs train_loss in its own on_train_epoch_end, after the callbacks' hook: the
    # line for epoch k is written when epoch k + 1 starts (and when training ends)
    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        done = trainer.current_epoch
        if done > 0 and (done == 1 or done % self.every == 0):
            self._show(trainer)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._show(trainer)


def progress_callbacks(
    setting: bool | None, max_epochs: int | None, monitor: str
) -> tuple[bool, list[L.Callback]]:
    """Whether the Trainer draws its bar, and the callbacks that replace it when it does not
    (`EpochLines`); quiets Lightning's info lines either way."""
    quiet_lightning()
    bar = use_progress_bar(setting)
    return bar, ([] if bar else [EpochLines(every_n_epochs(max_epochs), monitor)])
