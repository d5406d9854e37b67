"""How training shows its progress: Lightning's bar on a terminal, a plain line every few
epochs elsewhere (a log file, SLURM, a joblib worker), where a bar's redraws flood the log."""

from __future__ import annotations

import logging
import math
import multiprocessing
import sys
from typing import TextIO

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
