"""Seed spread of the closed-form baselines' 99-step test error (no programming, no MLflow):
the pipeline's data, split and scalers for each seed, then fit and evaluate.

    python experiments/baselines/seeds.py [--seeds 0 1 2 3 4] [--models dmdc edmdc ...]
        [--split test|val]
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Sequence

import pandas as pd
import torch
from hydra.utils import instantiate

from ssprog.comparison import compose_job
from ssprog.config.validate import estimator_node, validate
from ssprog.data.trajectories import Standardizer, TrajectoryData, split_trajectories
from ssprog.evaluation import multistep_report

CLOSED_FORM = [
    "dmdc",
    "edmdc",
    "edmdc_rbf",
    "edmdc_univariate",
    "edmdc_bilinear",
    "edmdc_bilinear_univariate",
    "edmdc_bilinear_hill",
]


@functools.cache
def job_data(seed: int) -> tuple[dict[str, TrajectoryData], Standardizer, Standardizer]:
    """The default job's train / val / test trajectories for ``seed`` and its scalers."""
    cfg = compose_job(["model=dmdc", f"seed={seed}"])  # the data do not depend on the model
    system = validate(cfg).system
    data = instantiate(cfg.dataset.generator, system=system, seed=seed, _convert_="all")
    split = split_trajectories(
        data.n_trajectories, cfg.dataset.n_val, cfg.dataset.n_test, seed=seed
    )
    parts = {name: data.subset(getattr(split, name)) for name in ("train", "val", "test")}
    return parts, Standardizer.fit(parts["train"].X), Standardizer.fit(parts["train"].U)


def fit_errors(overrides: Sequence[str], seeds: Sequence[int], split: str = "test") -> list[float]:
    """Mean 99-step relative error on ``split`` for each seed of the model composed from
    ``overrides`` (e.g. ``["model=edmdc", "model.alpha=0.1"]``), fitted on that seed's
    training split. The model's config does not depend on the seed, so it is composed once."""
    cfg = compose_job(list(overrides))
    validate(cfg)  # fills n_states / n_inputs and checks the model's arguments
    errors = []
    for seed in seeds:
        parts, xs, us = job_data(seed)
        est = instantiate(estimator_node(cfg.model), _convert_="all")
        est.fit(parts["train"], xs, us)
        metrics, _ = multistep_report(est.to_koopman(xs, us), parts[split], xs.std)
        errors.append(metrics["test_multistep_rel_err"])
    return errors


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--models", nargs="+", default=CLOSED_FORM)
    ap.add_argument("--split", choices=["test", "val"], default="test")
    args = ap.parse_args()
    torch.set_num_threads(1)
    table = pd.DataFrame(
        {m: fit_errors([f"model={m}"], args.seeds, args.split) for m in args.models},
        index=pd.Index(args.seeds, name="seed"),
    ).T
    table["mean"], table["std"] = table.mean(axis=1), table[args.seeds].std(axis=1)
    print(table.to_markdown(floatfmt=".4f"))
    print(f"\n({args.split} split; mean over {len(args.seeds)} seeds; std is the sample std)")


if __name__ == "__main__":
    main()
