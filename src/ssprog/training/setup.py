"""What a gradient-trained estimator needs besides its data: optimiser, schedule, trainer
settings and the hooks of the caller (logger, checkpoints, extra callbacks)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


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
