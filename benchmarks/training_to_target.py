"""Training time of the default additive deepDMD until the 99-step test error drops below a
target (default 5%), on the default IFFL data.

    python benchmarks/training_to_target.py [--target 0.05] [--seed 0] [overrides ...]

Hydra overrides (e.g. model.width=32) are applied to the default config. The test error is
evaluated after every epoch (float64 KoopmanModel, all 99 steps) only for this measurement.
"""

from __future__ import annotations

import argparse
import time

import lightning as L
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from ssprog.conf import CONF_DIR
from ssprog.config.validate import estimator_node, validate
from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.evaluation import relative_errors
from ssprog.stages.data import prepare_data
from ssprog.training.lit_module import KoopmanLitModule


class Clock(L.Callback):
    """Test error after each epoch, with the training time spent so far."""

    def __init__(self, test, xs, us, target):
        self.test, self.xs, self.us, self.target = test, xs, us, target
        self.t0, self.hit, self.curve = None, None, []

    def on_train_start(self, trainer, pl_module):
        self.t0 = time.perf_counter()

    def on_train_epoch_end(self, trainer, pl_module):
        elapsed = time.perf_counter() - self.t0
        km = pl_module.net.to_koopman(self.xs, self.us)
        err = relative_errors(km.predict(self.test.X[:, 0], self.test.U), self.test.X).mean()
        self.curve.append((trainer.current_epoch, elapsed, err))
        if err <= self.target and self.hit is None:
            self.hit = (trainer.current_epoch, elapsed, err)
            trainer.should_stop = True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--target", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"seed={args.seed}", *args.overrides])
    v = validate(cfg)
    L.seed_everything(args.seed, verbose=False)
    d = prepare_data(v.data_source, v.system, cfg.dataset.n_val, cfg.dataset.n_test, args.seed)
    train, val, test, xs, us = d.train, d.val, d.test, d.x_scaler, d.u_scaler
    net = instantiate(estimator_node(cfg.model), _convert_="all")
    net.fit_observables(xs.transform(train.X), us.transform(train.U), xs, us)
    dm = TrajectoryDataModule(
        train,
        val,
        test,
        xs,
        us,
        window=net.horizon,
        batch_size=cfg.dataset.batch_size,
        seed=args.seed,
    )
    lit = KoopmanLitModule(
        net,
        instantiate(cfg.optimizer),
        xs,
        scheduler=instantiate(cfg.scheduler) if cfg.scheduler else None,
    )
    clock = Clock(test, xs, us, args.target)
    trainer = L.Trainer(
        max_epochs=cfg.trainer.max_epochs,
        logger=False,
        callbacks=[clock],
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        num_sanity_val_steps=0,
        limit_val_batches=0,
    )
    trainer.fit(lit, datamodule=dm)
    best = min(clock.curve, key=lambda c: c[2])
    print(f"threads={args.threads} seed={args.seed} target={args.target:.3f}")
    if clock.hit:
        print(
            f"reached_target_epoch={clock.hit[0]} train_seconds={clock.hit[1]:.1f} "
            f"test_err={clock.hit[2]:.4f}"
        )
    else:
        print(
            f"target_not_reached epochs={len(clock.curve)} train_seconds={clock.curve[-1][1]:.1f}"
        )
    print(f"best_test_err={best[2]:.4f} at_epoch={best[0]} seconds={best[1]:.1f}")
    per_epoch = np.mean(np.diff([0] + [c[1] for c in clock.curve]))
    print(f"seconds_per_epoch={per_epoch:.2f}")


if __name__ == "__main__":
    main()
