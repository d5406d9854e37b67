"""Fit a `DeepKoopman` network with a Lightning Trainer (early stopping, checkpoints)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint

from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.models.deepdmd import DeepKoopman
from ssprog.training.lit_module import KoopmanLitModule

MONITOR = "val_multistep_rel_err"


def fit_deepdmd(net: DeepKoopman, datamodule: TrajectoryDataModule, optimizer: Callable,
                scheduler: Callable | None, trainer_cfg: Mapping[str, Any], ckpt_dir: Path,
                logger: Any = None, resume_from: Path | None = None) -> dict[str, Any]:
    """Train ``net`` in place; load the best-validation weights at the end.

    Returns facts about the fit: best score, epochs run, checkpoint paths, stop reason.
    """
    lit = KoopmanLitModule(net, optimizer, datamodule.x_scaler, scheduler=scheduler,
                           monitor=MONITOR)
    ckpt = ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor=MONITOR, mode="min",
                           save_top_k=1, save_last=True)
    callbacks: list = [ckpt]
    patience = trainer_cfg.get("early_stopping_patience")
    if patience:
        callbacks.append(EarlyStopping(monitor=MONITOR, mode="min", patience=patience,
                                       check_finite=False))
    keys = ("max_epochs", "max_time", "accelerator", "devices", "gradient_clip_val",
            "check_val_every_n_epoch", "log_every_n_steps", "enable_progress_bar",
            "deterministic")
    kwargs = {k: trainer_cfg[k] for k in keys if trainer_cfg.get(k) is not None}
    trainer = L.Trainer(logger=logger if logger is not None else False, callbacks=callbacks,
                        enable_model_summary=False, num_sanity_val_steps=0, **kwargs)
    trainer.fit(lit, datamodule=datamodule, ckpt_path=resume_from)
    best = ckpt.best_model_path
    if best:
        state = torch.load(best, map_location="cpu", weights_only=True)["state_dict"]
        lit.load_state_dict(state)
    net.cpu()
    score = ckpt.best_model_score
    return {"best_val_multistep_rel_err": float(score) if score is not None else float("nan"),
            "epochs": trainer.current_epoch, "best_checkpoint": best,
            "last_checkpoint": ckpt.last_model_path,
            "stopped_early": bool(patience) and trainer.current_epoch < trainer.max_epochs}
