"""Seed spread of the closed-form baselines' 99-step test error (no programming, no MLflow):
the pipeline's data, split and scalers for each seed, then fit and evaluate.

    python experiments/baselines/seeds.py [--seeds 0 1 2 3 4] [--models dmdc edmdc ...]
"""

from __future__ import annotations

import argparse

import pandas as pd
import torch
from hydra.utils import instantiate

from ssprog.comparison import compose_job
from ssprog.config.validate import validate
from ssprog.data.trajectories import Standardizer, split_trajectories
from ssprog.evaluation import multistep_report


def test_error(model: str, seed: int) -> float:
    """Mean 99-step relative test error of ``model=<model>`` with ``seed``."""
    cfg = compose_job([f"model={model}", f"seed={seed}"])
    system = validate(cfg).system
    data = instantiate(cfg.dataset.generator, system=system, seed=seed, _convert_="all")
    split = split_trajectories(data.n_trajectories, cfg.dataset.n_val, cfg.dataset.n_test,
                               seed=seed)
    train, test = data.subset(split.train), data.subset(split.test)
    xs, us = Standardizer.fit(train.X), Standardizer.fit(train.U)
    est = instantiate(cfg.model, _convert_="all")
    est.fit(train, xs, us)
    metrics, _ = multistep_report(est.to_koopman(xs, us), test, xs.std)
    return metrics["test_multistep_rel_err"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--models", nargs="+",
                    default=["dmdc", "edmdc", "edmdc_rbf", "edmdc_bilinear"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    table = pd.DataFrame({m: [test_error(m, s) for s in args.seeds] for m in args.models},
                         index=pd.Index(args.seeds, name="seed")).T
    table["mean"], table["std"] = table.mean(axis=1), table[args.seeds].std(axis=1)
    print(table.to_markdown(floatfmt=".4f"))
    print(f"\n(mean over {len(args.seeds)} seeds; std is the sample std)")


if __name__ == "__main__":
    main()
