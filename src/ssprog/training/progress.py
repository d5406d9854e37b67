"""How training shows its progress: Lightning's bar on a terminal, a plain line every few
epochs elsewhere (a log file, SLURM, a joblib worker), where a bar's redraws flood the log."""

from __future__ import annotations

import logging
import math
import multiprocessing
import sys
from typing import Any, TextIO

import lightning as L

log = logging.getLogger("ssprog")

#: Lightning's info lines dropped from the console: advertising and hardware that was not asked
#: about (a GPU that is available but unused still comes out, as Lightning's warning)
QUIET_PREFIXES = ("💡 Tip:", "GPU available:", "TPU available:", "HPU available:")
_RANK_ZERO_LOGGERS = (
    "lightning.pytorch.utilities.rank_zero",
    "lightning.fabric.utilities.rank_zero",
)


def interactive(stream: TextIO | None = None) -> bool:
    """Whether a progress bar suits ``stream`` (default stdout, where Lightning's bar draws):
    a terminal, in the main process (the workers of a parallel sweep share one console)."""
    stream = sys.stdout if stream is None else stream
    try:
        tty = bool(stream.isatty())
    except (AttributeError, ValueError):  # replaced or closed streams
        tty = False
    return tty and multiprocessing.parent_process() is None


def use_progress_bar(setting: bool | None, stream: TextIO | None = None) -> bool:
    """``trainer.enable_progress_bar``: an explicit true / false wins, None picks the bar only
    where `interactive`."""
    return interactive(stream) if setting is None else bool(setting)


def every_n_epochs(max_epochs: int | None) -> int:
    """Epochs between plain progress lines: about ten lines per fit."""
    if not max_epochs or max_epochs < 0:
        return 10
    return max(1, math.ceil(max_epochs / 10))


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


class _DropLines(logging.Filter):
    """Drops the records whose message starts with one of ``prefixes``."""

    def __init__(self, prefixes: tuple[str, ...]) -> None:
        super().__init__("ssprog.quiet")
        self.prefixes = prefixes

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).startswith(self.prefixes)


def quiet_lightning() -> None:
    """Silence Lightning's tip lines and its GPU / TPU availability lines (idempotent)."""
    for name in _RANK_ZERO_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropLines) for f in logger.filters):
            logger.addFilter(_DropLines(QUIET_PREFIXES))


def progress_callbacks(
    setting: bool | None, max_epochs: int | None, monitor: str
) -> tuple[bool, list[L.Callback]]:
    """Whether the Trainer draws its bar, and the callbacks that replace it when it does not
    (`EpochLines`); quiets Lightning's info lines either way."""
    quiet_lightning()
    bar = use_progress_bar(setting)
    return bar, ([] if bar else [EpochLines(every_n_epochs(max_epochs), monitor)])
