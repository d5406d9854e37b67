"""Fit a `DeepKoopman` network with a Lightning Trainer (early stopping, checkpoints)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint
from lightning.pytorch.utilities.exceptions import SIGTERMException

from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.models.deepdmd import DeepKoopman
from ssprog.training.lightning_progress import progress_callbacks
from ssprog.training.lit_module import KoopmanLitModule
from ssprog.training.outcome import MONITOR, TrainingDiverged


class _SeenException(L.Callback):
    """Keeps the exception that stopped training (Lightning replaces Ctrl-C by sys.exit)."""

    exception: BaseException | None = None

    def on_exception(
        self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException
    ) -> None:
        self.exception = exception


class CheckpointUpload(L.Callback):
    """Hands the last checkpoint to ``upload`` (e.g. a copy into the run's artifacts) every
    ``every`` epochs, so that a process killed outright (SIGKILL, out of memory) leaves a
    checkpoint to resume from. Lightning runs checkpoint callbacks after all others, so the
    file written at the end of epoch k is handed over at the start of epoch k + 1."""

    def __init__(
        self, last: ModelCheckpoint, upload: Callable[[Path], None], every: int = 1
    ) -> None:
        self.last, self.upload, self.every = last, upload, max(int(every), 1)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        path = Path(self.last.best_model_path) if self.last.best_model_path else None
        if trainer.current_epoch % self.every == 0 and path is not None and path.is_file():
            self.upload(path)


def _fit_reraising_interrupts(
    trainer: L.Trainer,
    seen: _SeenException,
    lit: L.LightningModule,
    datamodule: Any,
    resume_from: Path | None,
) -> None:
    """``trainer.fit`` (checkpoints loaded weights-only), except that an interruption comes
    out as the `KeyboardInterrupt` it was: Lightning turns Ctrl-C (and the SIGTERM handler's
    KeyboardInterrupt) into ``sys.exit(1)``, a SIGTERM it caught itself into SIGTERMException,
    and leaves SIGINT ignored; the caller must see an interruption (run KILLED), not an exit."""
    main = threading.current_thread() is threading.main_thread()
    sigint = signal.getsignal(signal.SIGINT) if main else None
    try:
        trainer.fit(lit, datamodule=datamodule, ckpt_path=resume_from, weights_only=True)
    except SystemExit as err:
        if isinstance(seen.exception, KeyboardInterrupt):
            raise seen.exception from None
        if isinstance(err, SIGTERMException):
            # the same words as the job's own SIGTERM handler: which of the two acts first
            # depends on where the signal lands (the job's defers inside store code)
            raise KeyboardInterrupt(f"terminated by signal {int(signal.SIGTERM)}") from None
        raise
    finally:
        if main and sigint is not None:
            signal.signal(signal.SIGINT, sigint)


def fit_deepdmd(
    net: DeepKoopman,
    datamodule: TrajectoryDataModule,
    optimizer: Callable,
    scheduler: Callable | None,
    trainer_cfg: Mapping[str, Any],
    ckpt_dir: Path,
    logger: Any = None,
    resume_from: Path | None = None,
    extra_callbacks: Sequence[L.Callback] = (),
    upload_checkpoint: Callable[[Path], None] | None = None,
    upload_every: int = 1,
) -> dict[str, Any]:
    """Train ``net`` in place; load the best-validation weights at the end.
    ``extra_callbacks`` (e.g. Optuna pruning) are added to the Trainer's;
    ``upload_checkpoint`` receives the last checkpoint every ``upload_every`` epochs
    (`CheckpointUpload`).

    Returns facts about the fit: best score, epochs run, checkpoint paths, stop reason.
    """
    lit = KoopmanLitModule(
        net,
        optimizer,
        datamodule.x_scaler,
        scheduler=scheduler,
        monitor=MONITOR,
        diverge_patience=int(trainer_cfg.get("diverge_patience") or 1),
        reuse_lifts=bool(trainer_cfg.get("reuse_lifts")),
    )
    ckpt = ModelCheckpoint(
        dirpath=ckpt_dir, filename="best", monitor=MONITOR, mode="min", save_top_k=1
    )
    # every epoch (save_last=True would only copy best.ckpt when it improves): what a resume
    # continues from, so an interruption loses at most the epoch in progress
    last = ModelCheckpoint(dirpath=ckpt_dir, filename="last", monitor=None, save_top_k=1)
    seen = _SeenException()
    callbacks: list = [ckpt, last, seen, *extra_callbacks]
    if upload_checkpoint is not None:
        callbacks.append(CheckpointUpload(last, upload_checkpoint, upload_every))
    patience = trainer_cfg.get("early_stopping_patience")
    if patience:
        callbacks.append(
            EarlyStopping(monitor=MONITOR, mode="min", patience=patience, check_finite=False)
        )
    trainer = _trainer(trainer_cfg, logger, callbacks)
    _fit_reraising_interrupts(trainer, seen, lit, datamodule, resume_from)
    best = _load_best(ckpt, lit)
    net.cpu()
    return _fit_facts(ckpt, last, trainer, best, patience)


def _trainer(trainer_cfg: Mapping[str, Any], logger: Any, callbacks: list) -> L.Trainer:
    """The Lightning Trainer, with the options ``trainer_cfg`` sets (None: Lightning's); the
    progress bar where ``enable_progress_bar`` says so (None: on a terminal only, plain
    lines every few epochs elsewhere, `ssprog.training.progress`)."""
    keys = (
        "max_epochs",
        "max_time",
        "accelerator",
        "devices",
        "gradient_clip_val",
        "check_val_every_n_epoch",
        "log_every_n_steps",
        "deterministic",
    )
    kwargs = {k: trainer_cfg[k] for k in keys if trainer_cfg.get(k) is not None}
    bar, lines = progress_callbacks(
        trainer_cfg.get("enable_progress_bar"), kwargs.get("max_epochs"), MONITOR
    )
    return L.Trainer(
        logger=logger if logger is not None else False,
        callbacks=[*callbacks, *lines],
        enable_progress_bar=bar,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        **kwargs,
    )


def _load_best(ckpt: ModelCheckpoint, lit: L.LightningModule) -> str:
    """Load the best checkpoint's weights into ``lit``; its path ("" where there is none)."""
    best = ckpt.best_model_path
    if best and not Path(best).is_file():  # resumed: the path from the old run's directory
        best = ""
    if best:
        state = torch.load(best, map_location="cpu", weights_only=True)["state_dict"]
        lit.load_state_dict(state)
    return best


def _fit_facts(
    ckpt: ModelCheckpoint, last: ModelCheckpoint, trainer: L.Trainer, best: str, patience: Any
) -> dict[str, Any]:
    """`fit_deepdmd`'s facts about the fit; TrainingDiverged if no epoch validated finite."""
    score = ckpt.best_model_score
    if score is not None and not torch.isfinite(score):  # validated, never finite
        raise TrainingDiverged(
            f"no epoch of {trainer.current_epoch} had a finite validation "
            "multi-step error (predictions exploded in every one)"
        )
    return {
        "best_val_multistep_rel_err": float(score) if score is not None else float("nan"),
        "epochs": trainer.current_epoch,
        "best_checkpoint": best,
        "last_checkpoint": last.best_model_path,
        "stopped_early": bool(patience) and trainer.current_epoch < trainer.max_epochs,
    }
