"""Where a deepDMD training step's time goes, and the training time to a test-error target of
training variants run side by side (same seed, same data, the job's own `fit_deepdmd`:
validation every epoch, checkpoints, early stopping, the cosine schedule; with
``trainer.loop=plain`` the job's plain loop, `fit_grouped` with one member).

    python benchmarks/training_profile.py profile [OVERRIDE ...]
    python benchmarks/training_profile.py race [--target 0.05] [--rounds 2] \\
        [--variant NAME=OVERRIDE,OVERRIDE ...] [OVERRIDE ...]

``race`` trains every variant, in the order A B ... then reversed for a second round
(``--rounds 2``: cancels a linear drift of the machine's speed), stopping each at the first
epoch whose 99-step test error (float64 `KoopmanModel`, as the job evaluates it) is below
``--target``; the evaluation's own time is left out of the clock. Trailing overrides apply to
every variant (e.g. ``experiment=sep_ux``). One torch thread unless a variant sets
``torch_threads``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

from ssprog.conf import CONF_DIR
from ssprog.config.validate import estimator_node, validate
from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.data.trajectories import Standardizer
from ssprog.evaluation import relative_errors
from ssprog.stages.data import prepare_data
from ssprog.training.ensemble import fit_grouped
from ssprog.training.fit import fit_deepdmd

SPEED = "trainer.tensor_batches=true,trainer.reuse_lifts=true"
VARIANTS = {
    "default": "",
    "speed": SPEED,
    "speed_b512_lr2e-2": f"{SPEED},dataset.batch_size=512,optimizer.lr=2e-2",
    "speed_w640": f"{SPEED},trainer.windows_per_epoch=640",
}


class Clock(L.Callback):
    """Test error after each epoch; the training time so far, without these evaluations."""

    def __init__(self, test: Any, xs: Standardizer, us: Standardizer, target: float) -> None:
        self.test, self.xs, self.us, self.target = test, xs, us, target
        self.t0, self.excluded = 0.0, 0.0
        self.hit: tuple[int, float, float] | None = None
        self.curve: list[tuple[int, float, float]] = []

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.t0 = time.perf_counter()

    def record(self, epochs: int, net: Any) -> bool:
        """The test error of ``net`` after ``epochs``, its time left out; True once on target."""
        t = time.perf_counter()
        km = net.to_koopman(self.xs, self.us)
        err = relative_errors(km.predict(self.test.X[:, 0], self.test.U), self.test.X).mean()
        point = (epochs, t - self.t0 - self.excluded, float(err))
        self.curve.append(point)
        if err <= self.target and self.hit is None:
            self.hit = point
        self.excluded += time.perf_counter() - t
        return self.hit is not None

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.record(trainer.current_epoch + 1, pl_module.net):
            trainer.should_stop = True


def _setup(overrides: Sequence[str], seed: int) -> dict[str, Any]:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"seed={seed}", *overrides])
    v = validate(cfg)
    torch.set_num_threads(cfg.torch_threads or 1)  # a variant may set torch_threads
    L.seed_everything(seed, verbose=False)
    d = prepare_data(v.data_source, v.system, cfg.dataset.n_val, cfg.dataset.n_test, seed)
    train, val, test, xs, us = d.train, d.val, d.test, d.x_scaler, d.u_scaler
    net = instantiate(estimator_node(cfg.model), _convert_="all")
    net.prepare(train, xs, us, v.system)
    trainer = OmegaConf.to_container(cfg.trainer, resolve=True)
    dm = TrajectoryDataModule(
        train,
        val,
        test,
        xs,
        us,
        window=net.horizon,
        batch_size=cfg.dataset.batch_size,
        seed=seed,
        windows_per_epoch=trainer.get("windows_per_epoch"),
        tensor_batches=bool(trainer.get("tensor_batches")),
    )
    return dict(cfg=cfg, v=v, net=net, dm=dm, data=d, test=test, xs=xs, us=us, trainer=trainer)


def race_plain(s: dict[str, Any], seed: int, target: float) -> Clock:
    """One ``trainer.loop=plain`` variant, in the job's plain loop (`fit_grouped`, K = 1)."""
    net, d = s["net"], s["data"]
    clock = Clock(s["test"], s["xs"], s["us"], target)
    clock.t0 = time.perf_counter()
    fit_grouped(
        [net],
        [d.train],
        d.val,
        s["xs"],
        s["us"],
        s["v"].optimizer,
        s["v"].scheduler,
        {**s["trainer"], "accelerator": "cpu"},
        s["cfg"].dataset.batch_size,
        [seed],
        stop_when=lambda epochs: clock.record(epochs, net),
    )
    return clock


def race_one(overrides: Sequence[str], seed: int, target: float) -> Clock:
    """Train one variant with `fit_deepdmd` (or the plain loop, ``trainer.loop=plain``) until
    the test error is below ``target``."""
    s = _setup(overrides, seed)
    if s["trainer"].get("loop") == "plain":
        return race_plain(s, seed, target)
    clock = Clock(s["test"], s["xs"], s["us"], target)
    trainer = {**s["trainer"], "accelerator": "cpu", "enable_progress_bar": False}
    with tempfile.TemporaryDirectory() as tmp:
        fit_deepdmd(
            s["net"],
            s["dm"],
            s["v"].optimizer,
            s["v"].scheduler,
            trainer,
            ckpt_dir=Path(tmp),
            extra_callbacks=[clock],
        )
    return clock


def race(args: argparse.Namespace) -> None:
    variants = dict(VARIANTS) if not args.variant else {}
    for spec in args.variant:
        name, _, ov = spec.partition("=")
        variants[name] = ov
    order = list(variants)
    if args.rounds > 1:
        order = order + order[::-1]
    results: dict[str, list[Clock]] = {n: [] for n in variants}
    for name in order:
        ov = [o for o in variants[name].split(",") if o] + args.overrides
        clock = race_one(ov, args.seed, args.target)
        results[name].append(clock)
        c = clock.hit or clock.curve[-1]
        print(
            f"{name}: {'hit' if clock.hit else 'MISSED'} epoch={c[0]} "
            f"train_s={c[1]:.1f} err={c[2]:.4f} per_epoch_s={c[1] / c[0]:.2f}",
            flush=True,
        )
    base = sum(
        (c.hit or c.curve[-1])[1] for c in results[order[0]]
    )  # the first variant is the reference
    print(f"target={args.target} seed={args.seed} overrides={args.overrides}")
    for name, clocks in results.items():
        total = sum((c.hit or c.curve[-1])[1] for c in clocks)
        hits = sum(c.hit is not None for c in clocks)
        curve = " ".join(f"{e:.3f}" for _, _, e in clocks[0].curve[:12])
        print(
            f"  {name:28s} summed_s={total:7.1f}  speedup={base / total:5.2f}x  "
            f"hit {hits}/{len(clocks)}  first errors: {curve}"
        )


def _timed(name: str, fn: Callable, store: dict[str, float]) -> Callable:
    def wrapper(*a: Any, **k: Any) -> Any:
        t = time.perf_counter()
        out = fn(*a, **k)
        store[name] = store.get(name, 0.0) + time.perf_counter() - t
        return out

    return wrapper


def profile(args: argparse.Namespace) -> None:
    """Seconds per epoch: raw loop split into parts, against the same epoch under Lightning."""
    s = _setup(args.overrides, args.seed)
    net, dm = s["net"], s["dm"]
    reuse = bool(s["trainer"].get("reuse_lifts"))
    opt = s["v"].optimizer(params=net.parameters())
    parts: dict[str, float] = {}
    loader = dm.train_dataloader()
    epochs = 3

    def raw_epoch(parts: dict[str, float]) -> None:
        t = time.perf_counter()
        batches = list(loader)
        parts["data (loader)"] = parts.get("data (loader)", 0.0) + time.perf_counter() - t
        for z, v in batches:
            opt.zero_grad()
            t = time.perf_counter()
            loss = net.loss(z, v, reuse_lifts=reuse)["loss"]
            parts["loss forward"] = parts.get("loss forward", 0.0) + time.perf_counter() - t
            t = time.perf_counter()
            loss.backward()
            parts["backward"] = parts.get("backward", 0.0) + time.perf_counter() - t
            t = time.perf_counter()
            opt.step()
            parts["optimizer step"] = parts.get("optimizer step", 0.0) + time.perf_counter() - t

    raw_epoch({})  # warm-up
    for _ in range(epochs):
        raw_epoch(parts)
    # the forward's parts: the same loss with the lifts / rollout / stability timed
    fwd: dict[str, float] = {}
    orig = {k: getattr(net, k) for k in ("psi_x", "psi_u", "rollout", "_lifted_rollout")}
    for k, fn in orig.items():
        setattr(net, k, _timed(k, fn, fwd))
    for _ in range(epochs):
        for z, v in loader:
            net.loss(z, v, reuse_lifts=reuse)
    for k in orig:
        delattr(net, k)
    raw = sum(parts.values()) / epochs
    clock = Clock(s["test"], s["xs"], s["us"], -1.0)
    trainer = {**s["trainer"], "accelerator": "cpu", "enable_progress_bar": False}
    trainer["max_epochs"], trainer["early_stopping_patience"] = epochs + 1, None
    with tempfile.TemporaryDirectory() as tmp:
        fit_deepdmd(
            net, dm, s["v"].optimizer, s["v"].scheduler, trainer, Path(tmp), extra_callbacks=[clock]
        )
    lit = (clock.curve[-1][1] - clock.curve[0][1]) / epochs  # epochs 2..N, warm
    print(f"overrides={args.overrides} batches/epoch={len(loader)} (seconds per epoch)")
    for k, t in parts.items():
        print(f"  {k:34s} {t / epochs:6.3f}  {100 * t / epochs / lit:5.1f}%")
    for k, t in fwd.items():
        print(f"    of the forward: {k:17s} {t / epochs:6.3f}  {100 * t / epochs / lit:5.1f}%")
    print(f"  {'raw loop total':34s} {raw:6.3f}  {100 * raw / lit:5.1f}%")
    print(
        f"  {'Lightning, validation, checkpoints':34s} {lit - raw:6.3f}  "
        f"{100 * (lit - raw) / lit:5.1f}%"
    )
    print(f"  {'fit_deepdmd epoch':34s} {lit:6.3f}  100.0%")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("mode", choices=("profile", "race"))
    ap.add_argument("--target", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--variant", action="append", default=[], help="NAME=OVR,OVR (repeat)")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    torch.set_num_threads(1)
    profile(args) if args.mode == "profile" else race(args)


if __name__ == "__main__":
    main()
