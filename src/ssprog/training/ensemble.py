"""Train K `DeepKoopman` members as one batched model (`GroupedDeepKoopman`) in a plain loop.

What `ssprog.training.fit.fit_deepdmd` does per member, for all members at once: member k
draws its batches as the job's datamodule does with seed ``seeds[k]`` (the same windows and
order as its sequential fit; with bootstrap, its own resample), validation per epoch
(``val_multistep_rel_err`` of every member), the best-by-validation weights **per member**,
early stopping **per member** (a member whose patience is spent keeps its best weights and
counts no later epoch; the loop ends when every member has stopped or at ``max_epochs`` /
``max_time``), one optimiser over the grouped weights (Adam is elementwise: K separate Adams),
the epoch scheduler (a plateau scheduler steps on the members' mean validation error),
gradient clipping per member and plain progress lines (never a bar: ``enable_progress_bar``
is not read). The rollout reuses the one-step term's lifts (as ``trainer.reuse_lifts``) and
each distinct row of a batch goes through the nets once (`GroupedDeepKoopman.unique_rows`):
equal up to round-off; ``tensor_batches`` is how batches are drawn here anyway. At the end
the members are ordinary `DeepKoopman` modules holding their best weights.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ssprog.data.batches import train_batches
from ssprog.data.trajectories import Standardizer, TrajectoryData
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.ensemble import GroupedDeepKoopman
from ssprog.training.outcome import MONITOR, TrainingDiverged
from ssprog.training.progress import every_n_epochs

log = logging.getLogger("ssprog")
EpochHook = Callable[[dict[str, float], int], None]  # (metrics, step)


def max_seconds(value: str | None) -> float | None:
    """``trainer.max_time`` (``DD:HH:MM:SS``) in seconds; None: no limit."""
    if not value:
        return None
    d, h, m, s = (int(p) for p in str(value).split(":"))
    return ((d * 24 + h) * 60 + m) * 60 + s


@dataclass
class _Tracker:
    """Per member: the best score (ModelCheckpoint's), early stopping's best and wait, the
    epoch it stopped at and its consecutive epochs whose validation overflowed."""

    k: int
    patience: int | None
    best: torch.Tensor = field(init=False)
    best_epoch: list[int] = field(init=False)
    es_best: torch.Tensor = field(init=False)
    wait: torch.Tensor = field(init=False)
    stopped_at: list[int | None] = field(init=False)
    exploded: list[list[int]] = field(init=False)

    def __post_init__(self) -> None:
        self.best = torch.full((self.k,), float("nan"), dtype=torch.float64)
        self.es_best = torch.full((self.k,), float("inf"), dtype=torch.float64)
        self.best_epoch = [-1] * self.k
        self.wait = torch.zeros(self.k, dtype=torch.int64)
        self.stopped_at = [None] * self.k
        self.exploded = [[] for _ in range(self.k)]

    @property
    def active(self) -> torch.Tensor:
        """Members whose early stopping has not ended their training."""
        return torch.tensor([s is None for s in self.stopped_at])

    def update(self, err: torch.Tensor, epoch: int) -> torch.Tensor:
        """Record the members' validation errors (K,); the mask of members whose best weights
        change: ModelCheckpoint's rule (the first validation, then strictly lower; an overflow
        counts as inf). Early stopping's wait grows unless strictly below its best (from inf);
        a stopped member's later epochs count for nothing."""
        err = torch.where(torch.isfinite(err), err.double(), torch.inf)
        active = self.active
        improved = active & (torch.isnan(self.best) | (err < self.best))
        self.best = torch.where(improved, err, self.best)
        better = active & (err < self.es_best)
        self.es_best = torch.where(better, err, self.es_best)
        self.wait = torch.where(better, 0, torch.where(active, self.wait + 1, self.wait))
        for k in active.nonzero().flatten().tolist():
            if bool(improved[k]):
                self.best_epoch[k] = epoch
            self.exploded[k] = [] if bool(torch.isfinite(err[k])) else [*self.exploded[k], epoch]
            if self.patience and int(self.wait[k]) >= self.patience:
                self.stopped_at[k] = epoch + 1
        return improved


def _batches(
    trains: Sequence[TrajectoryData],
    x_scaler: Standardizer,
    u_scaler: Standardizer,
    window: int,
    batch_size: int,
    seeds: Sequence[int],
    windows_per_epoch: int | None,
) -> list:
    """Each member's epoch of batches, as its own datamodule draws them (`TensorBatches`)."""
    return [
        train_batches(
            train,
            x_scaler,
            u_scaler,
            window=window,
            batch_size=batch_size,
            seed=seed,
            windows_per_epoch=windows_per_epoch,
            tensor_batches=True,
        )
        for train, seed in zip(trains, seeds, strict=True)
    ]


def multistep_errors(
    grouped: GroupedDeepKoopman, z: torch.Tensor, v: torch.Tensor, x: torch.Tensor, xs: Standardizer
) -> torch.Tensor:
    """Every member's mean relative multi-step error over whole trajectories (K,), physical
    units (`KoopmanLitModule.multistep_error` per member)."""
    with torch.no_grad():
        psi0 = grouped.psi_x(z[:, :1])[:, :, 0]
        pu = grouped.psi_u(v)
        pred = xs.inverse(grouped.rollout(psi0, grouped.apply_blocks(pu, grouped.Ku), pu))
        pred = torch.cat([x[None, :, :1].expand(len(grouped), -1, -1, -1), pred], 2)
        norm = torch.linalg.vector_norm
        return (norm(pred - x, dim=(2, 3)) / norm(x, dim=(1, 2))).mean(1)


def _clip_per_member(params: Sequence[torch.Tensor], max_norm: float) -> None:
    """Scale each member's gradient to global norm <= ``max_norm`` (as Lightning's clipping
    of one model, member by member)."""
    sq = sum(p.grad.flatten(1).pow(2).sum(1) for p in params if p.grad is not None)
    coef = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
    for p in params:
        if p.grad is not None:
            p.grad.mul_(coef.reshape(-1, *([1] * (p.grad.ndim - 1))))


def fit_grouped(
    members: Sequence[DeepKoopman],
    trains: Sequence[TrajectoryData],
    val: TrajectoryData,
    x_scaler: Standardizer,
    u_scaler: Standardizer,
    optimizer: Callable,
    scheduler: Callable | None,
    trainer_cfg: Mapping[str, Any],
    batch_size: int,
    seeds: Sequence[int],
    ckpt_dirs: Sequence[Path] | None = None,
    on_epoch: EpochHook | None = None,
    stop_when: Callable[[int], bool] | None = None,
) -> list[dict[str, Any]]:
    """Train ``members`` (member k on ``trains[k]``, batches from ``seeds[k]``) in place as one
    grouped model; each ends with its best-validation weights. ``ckpt_dirs[k]`` receives
    member k's ``best.ckpt`` / ``last.ckpt`` (Lightning's layout: ``state_dict`` of ``net.*``);
    ``on_epoch`` gets every epoch's metrics (member 0's as the single fit names them, the
    others as ``member<k>_*``) and the optimiser step; ``stop_when(epochs)``, called after each
    epoch with the members holding the current weights, ends training when true. Returns each
    member's fit facts (those of `fit_deepdmd`)."""
    grouped = GroupedDeepKoopman(members, share_lifts=True)
    device = _device(trainer_cfg)
    grouped.to(device)
    loaders = _batches(
        trains,
        x_scaler,
        u_scaler,
        members[0].horizon,
        batch_size,
        seeds,
        trainer_cfg.get("windows_per_epoch"),
    )
    dtype = grouped.Kx.dtype  # the members' (float32 in a job)
    vz, vv, vx = (
        torch.as_tensor(a, dtype=dtype, device=device)
        for a in (x_scaler.transform(val.X), u_scaler.transform(val.U), val.X)
    )
    params = list(grouped.parameters())
    opt = optimizer(params=params)
    sched = scheduler(optimizer=opt) if scheduler is not None else None
    K, max_epochs = len(members), int(trainer_cfg.get("max_epochs") or 1000)
    tracker = _Tracker(K, trainer_cfg.get("early_stopping_patience") or None)
    patience_div = int(trainer_cfg.get("diverge_patience") or 1)
    every_val = int(trainer_cfg.get("check_val_every_n_epoch") or 1)
    clip = trainer_cfg.get("gradient_clip_val")
    limit, t0 = max_seconds(trainer_cfg.get("max_time")), time.monotonic()
    best_state = [p.detach().clone() for p in params]
    lines, step, epoch = every_n_epochs(max_epochs), 0, 0
    try:
        for epoch in range(max_epochs):
            sums, count = {}, 0
            for parts in zip(*loaders, strict=True):
                z = torch.stack([p[0] for p in parts]).to(device, dtype)
                v = torch.stack([p[1] for p in parts]).to(device, dtype)
                terms = grouped.loss_terms(z, v)
                losses = terms["loss"]
                if not bool(torch.isfinite(losses).all()):
                    bad = (~torch.isfinite(losses)).nonzero().flatten().tolist()
                    raise TrainingDiverged(
                        f"non-finite training loss at epoch {epoch} (step {step}) of "
                        f"ensemble member(s) {bad}"
                    )
                opt.zero_grad(set_to_none=True)
                losses.sum().backward()
                if clip:
                    _clip_per_member(params, float(clip))
                opt.step()
                step += 1
                n = z.shape[1]
                for name, t in terms.items():
                    sums[name] = sums.get(name, 0.0) + t.detach().double().cpu() * n
                count += n
            metrics = _member_metrics({f"train_{k}": s / count for k, s in sums.items()})
            if (epoch + 1) % every_val == 0:
                err = multistep_errors(grouped, vz, vv, vx, x_scaler).cpu()
                improved = tracker.update(err, epoch)
                _keep_best(params, best_state, improved.to(device))
                _check_overflow(tracker, patience_div)
                metrics.update(_member_metrics({MONITOR: err.double()}))
                if sched is not None:
                    _step_scheduler(sched, err, tracker)
            elif sched is not None and not _plateau(sched):
                sched.step()
            if on_epoch is not None:
                on_epoch(metrics, step - 1)
            if epoch == 0 or (epoch + 1) % lines == 0:
                _progress(epoch + 1, max_epochs, metrics, K)
            if not bool(tracker.active.any()):
                break
            if stop_when is not None:
                with torch.no_grad():
                    grouped.write_back()
                if stop_when(epoch + 1):
                    break
            if limit is not None and time.monotonic() - t0 > limit:
                log.info("trainer.max_time reached after %d epochs", epoch + 1)
                break
        epochs = epoch + 1
    finally:  # also when interrupted or diverged: the members hold their best weights
        grouped.write_back()
        if ckpt_dirs is not None:
            _save(members, ckpt_dirs, "last.ckpt")
        _keep_best(params, best_state, torch.isnan(tracker.best).to(device))  # never validated
        _restore(params, best_state)
        grouped.write_back()
        grouped.cpu()
        for m in members:
            m.cpu()
        if ckpt_dirs is not None:
            _save(members, ckpt_dirs, "best.ckpt", tracker.best_epoch)
    return _facts(tracker, epochs, max_epochs, ckpt_dirs)


def _device(trainer_cfg: Mapping[str, Any]) -> torch.device:
    """CUDA where ``trainer.accelerator`` allows it and one is present, else the CPU."""
    acc = str(trainer_cfg.get("accelerator") or "auto")
    if acc in ("auto", "gpu", "cuda") and torch.cuda.is_available():
        return torch.device("cuda")
    return torch.device("cpu")


def _member_metrics(values: Mapping[str, torch.Tensor]) -> dict[str, float]:
    """Per-member tensors (K,) as metrics: member 0 under the plain name, member k as
    ``member<k>_<name>``."""
    out = {}
    for name, t in values.items():
        for k, x in enumerate(t.tolist()):
            out[name if k == 0 else f"member{k}_{name}"] = float(x)
    return out


def _plateau(sched: Any) -> bool:
    return isinstance(sched, torch.optim.lr_scheduler.ReduceLROnPlateau)


def _step_scheduler(sched: Any, err: torch.Tensor, tracker: _Tracker) -> None:
    """An epoch scheduler's step; a plateau scheduler's on the mean error of the members still
    training."""
    if _plateau(sched):
        active = tracker.active
        sched.step(float(err[active].mean() if bool(active.any()) else err.mean()))
    else:
        sched.step()


@torch.no_grad()
def _keep_best(
    params: Sequence[torch.Tensor], best: list[torch.Tensor], mask: torch.Tensor
) -> None:
    """Copy the improved members' slices into ``best``."""
    if bool(mask.any()):
        for p, b in zip(params, best, strict=True):
            b[mask] = p.detach()[mask]


@torch.no_grad()
def _restore(params: Sequence[torch.Tensor], state: Sequence[torch.Tensor]) -> None:
    for p, b in zip(params, state, strict=True):
        p.copy_(b)


def _check_overflow(tracker: _Tracker, patience: int) -> None:
    """TrainingDiverged after ``patience`` epochs in a row whose validation overflowed (per
    member, as `KoopmanLitModule.on_validation_epoch_end`)."""
    for k, ex in enumerate(tracker.exploded):
        if len(ex) >= patience:
            when = f"at epoch {ex[-1]}" if ex[0] == ex[-1] else f"in epochs {ex[0]}-{ex[-1]}"
            raise TrainingDiverged(
                f"non-finite validation multi-step error {when} of ensemble member {k} "
                f"(predictions exploded; trainer.diverge_patience={patience})"
            )


def _progress(epoch: int, max_epochs: int, metrics: Mapping[str, float], k: int) -> None:
    """One line: the epoch and the members' mean training loss and validation error."""
    parts = [f"epoch {epoch}/{max_epochs} ({k} members)"]
    for name in ("train_loss", MONITOR):
        vals = [
            metrics[n] for n in [name, *(f"member{j}_{name}" for j in range(1, k))] if n in metrics
        ]
        if vals:
            parts.append(f"{name} mean {sum(vals) / len(vals):.4g}")
    log.info("%s", "  ".join(parts))


def _save(
    members: Sequence[DeepKoopman],
    dirs: Sequence[Path],
    name: str,
    epochs: Sequence[int] | None = None,
) -> None:
    """Each member's weights as ``dirs[k]/name`` (Lightning's layout: ``state_dict`` of
    ``net.*``; ``epoch`` where given)."""
    for k, (m, d) in enumerate(zip(members, dirs, strict=True)):
        d.mkdir(parents=True, exist_ok=True)
        state = {f"net.{n}": t.detach().clone() for n, t in m.state_dict().items()}
        extra = {} if epochs is None else {"epoch": epochs[k]}
        torch.save({"state_dict": state, **extra}, d / name)


def _facts(
    tracker: _Tracker, epochs: int, max_epochs: int, dirs: Sequence[Path] | None
) -> list[dict[str, Any]]:
    """Each member's facts, as `fit_deepdmd` returns them; TrainingDiverged where a member
    never validated finite."""
    out = []
    for k in range(tracker.k):
        score = float(tracker.best[k])
        if score == float("inf"):
            raise TrainingDiverged(
                f"no epoch of {epochs} had a finite validation multi-step error for ensemble "
                f"member {k} (predictions exploded in every one)"
            )
        stop = tracker.stopped_at[k]
        out.append(
            {
                "best_val_multistep_rel_err": score,
                "epochs": stop if stop is not None else epochs,
                "best_checkpoint": str(dirs[k] / "best.ckpt") if dirs else "",
                "last_checkpoint": str(dirs[k] / "last.ckpt") if dirs else "",
                "stopped_early": stop is not None and stop < max_epochs,
            }
        )
    return out
