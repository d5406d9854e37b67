"""Dictionary and Tikhonov selection for EDMDc on non-test data only (the test split is never
evaluated here): every candidate dictionary x every alpha of a log grid is scored per family,
and the lowest mean error over the seeds wins.

    python experiments/baselines/selection.py [--scheme cv|val] [--seeds 0 1 2 3 4]
        [--families additive ...] [--out DIR]

``cv`` (default): the 50 non-test trajectories of each seed (the pipeline's training and
validation splits) in 5 folds of 10; each fold is predicted by a model fitted on the other 40
(the size of the pipeline's training split), 99-step relative error averaged over all 250
held-out trajectories. ``val``: fitted on the training split, scored on the 10 validation
trajectories of each seed. Also reported: the largest spectral radius of the transition
matrix over an 11 x 11 grid of the input box, over all fits (> 1: unstable somewhere).
For the bilinear families the best dictionary is scanned again over alpha x alpha_mixed
(a separate Tikhonov weight for the Kxu block).

Families: ``additive`` and ``bilinear`` (sep_ux) with generic dictionaries (polynomials,
RBFs), and ``*_hill``, which use saturating Hill functions x/(K + x) on a fixed log grid of K
(the form of the IFFL's own nonlinearities, so not a blind test of a dictionary).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from hydra.utils import instantiate
from seeds import job_data

from ssprog.comparison import compose_job
from ssprog.config.validate import estimator_node, validate
from ssprog.data.trajectories import Standardizer, TrajectoryData
from ssprog.evaluation import relative_errors
from ssprog.programming.steady_state import SteadyStateMap

ALPHAS = (0.0, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
ALPHAS_MIXED = (0.1, 1.0, 10.0, 100.0)  # bilinear: Tikhonov weight of Kxu, second stage
MONO = "{kind:monomials,degree:%d}"
UNI = "{kind:monomials,degree:%d,interactions:false}"
RBF = "{kind:rbf,n_centres:%d,width:%g,seed:0}"
HILL = "{kind:hill,K:[0.1,0.316,1,3.16,10],form:%s}"  # half-decade grid, physical units
BILINEAR = ["model.mixed=sep_ux", "model.mixed_inputs=2"]  # u itself times psi_x


def _dicts(x: str, u: str = MONO % 4) -> list[str]:
    return ["model=edmdc", f"model.x_observables=[{x}]", f"model.u_observables=[{u}]"]


CANDIDATES: dict[str, dict[str, list[str]]] = {
    "additive": {
        "x: mono 2 ; u: mono 4": _dicts(MONO % 2),
        "x: mono 2 + 5 rbf ; u: mono 4": _dicts(f"{MONO % 2},{RBF % (5, 2.0)}"),
        "x: mono 3 ; u: mono 4": _dicts(MONO % 3),
        "x: univariate 2 ; u: mono 4": _dicts(UNI % 2),
        "x: univariate 3 ; u: mono 4": _dicts(UNI % 3),
        "x: univariate 2 + 5 rbf ; u: mono 4": _dicts(f"{UNI % 2},{RBF % (5, 2.0)}"),
        "x: univariate 2 + 10 rbf ; u: mono 4": _dicts(f"{UNI % 2},{RBF % (10, 3.0)}"),
        "x: univariate 2 ; u: mono 5": _dicts(UNI % 2, MONO % 5),
    },
    "bilinear": {
        "x: identity ; u: mono 2, all in product": [
            "model=edmdc",
            "model.mixed=sep_ux",
            "model.x_observables=[{kind:identity}]",
            f"model.u_observables=[{MONO % 2}]",
        ],
        "x: identity ; u: mono 4": [*_dicts("{kind:identity}"), *BILINEAR],
        "x: mono 2 ; u: mono 4": [*_dicts(MONO % 2), *BILINEAR],
        "x: univariate 2 ; u: mono 4": [*_dicts(UNI % 2), *BILINEAR],
        "x: univariate 3 ; u: mono 4": [*_dicts(UNI % 3), *BILINEAR],
        "x: univariate 4 ; u: mono 4": [*_dicts(UNI % 4), *BILINEAR],
        "x: univariate 3 ; u: mono 3": [*_dicts(UNI % 3, MONO % 3), *BILINEAR],
        "x: univariate 3 ; u: mono 5": [*_dicts(UNI % 3, MONO % 5), *BILINEAR],
        "x: univariate 3 + 5 rbf ; u: mono 4": [*_dicts(f"{UNI % 3},{RBF % (5, 2.0)}"), *BILINEAR],
    },
    "additive_hill": {
        "x: hill repressing ; u: mono 4": _dicts(HILL % "repressing"),
        "x: univariate 2 + hill repressing ; u: mono 4": _dicts(f"{UNI % 2},{HILL % 'repressing'}"),
    },
    "bilinear_hill": {
        "x: hill repressing ; u: mono 4": [*_dicts(HILL % "repressing"), *BILINEAR],
        "x: hill activating ; u: mono 4": [*_dicts(HILL % "activating"), *BILINEAR],
        "x: univariate 3 + hill repressing ; u: mono 4": [
            *_dicts(f"{UNI % 3},{HILL % 'repressing'}"),
            *BILINEAR,
        ],
    },
}


def _folds(seed: int, scheme: str, n_folds: int) -> list[tuple[TrajectoryData, TrajectoryData]]:
    """(fit, held-out) pairs of ``seed``'s non-test trajectories for ``scheme``."""
    parts, _, _ = job_data(seed)
    if scheme == "val":
        return [(parts["train"], parts["val"])]
    tr, va = parts["train"], parts["val"]
    pool = TrajectoryData(
        np.concatenate([tr.X, va.X]),
        np.concatenate([tr.U, va.U]),
        tr.dt,
        tr.state_names,
        tr.input_names,
    )
    idx = np.arange(pool.n_trajectories)
    held = np.array_split(np.random.default_rng(seed).permutation(idx), n_folds)
    return [(pool.subset(np.setdiff1d(idx, h)), pool.subset(np.sort(h))) for h in held]


def score(
    overrides: list[str], seeds: list[int], scheme: str = "cv", n_folds: int = 5
) -> dict[str, float]:
    """Held-out 99-step errors (mean, max) and the largest box spectral radius."""
    cfg = compose_job(overrides)
    validate(cfg)
    box = np.stack(
        np.meshgrid(
            *(
                np.linspace(lo, hi, 11)
                for lo, hi in zip(cfg.system.input_low, cfg.system.input_high, strict=True)
            )
        ),
        -1,
    ).reshape(-1, len(cfg.system.input_low))
    errs, rhos = [], []
    for seed in seeds:
        for fit, held in _folds(seed, scheme, n_folds):
            xs, us = Standardizer.fit(fit.X), Standardizer.fit(fit.U)
            est = instantiate(estimator_node(cfg.model), _convert_="all")
            est.fit(fit, xs, us)
            model = est.to_koopman(xs, us)
            pred = model.predict(held.X[:, 0], held.U)
            errs.append(
                relative_errors(pred, held.X)
                if np.isfinite(pred).all()
                else np.full(held.n_trajectories, np.inf)
            )
            rhos.append(float(SteadyStateMap(model).spectral_radius(torch.as_tensor(box)).max()))
    e = np.concatenate(errs)
    return {
        "err_mean": float(e.mean()),
        "err_median": float(np.median(e)),
        "err_max": float(e.max()),
        "box_rho_max": max(rhos),
    }


def scan(family: str, seeds: list[int], scheme: str) -> pd.DataFrame:
    """Held-out error of every candidate of ``family`` at every alpha, over ``seeds``; for the
    bilinear families the best dictionary is then scanned over alpha x alpha_mixed."""
    rows = []

    def add(name: str, alpha: float, alpha_mixed: float | None) -> None:
        extra = [] if alpha_mixed is None else [f"model.alpha_mixed={alpha_mixed}"]
        res = score([*CANDIDATES[family][name], f"model.alpha={alpha}", *extra], seeds, scheme)
        rows.append(
            {
                "family": family,
                "dictionary": name,
                "alpha": alpha,
                "alpha_mixed": alpha if alpha_mixed is None else alpha_mixed,
                **res,
            }
        )

    for name in CANDIDATES[family]:
        for alpha in ALPHAS:
            add(name, alpha, None)
    if family.startswith("bilinear"):
        best = pd.DataFrame(rows).sort_values("err_mean").iloc[0]["dictionary"]
        for alpha in ALPHAS:
            for alpha_mixed in ALPHAS_MIXED:
                add(best, alpha, alpha_mixed)
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--scheme", choices=["cv", "val"], default="cv")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--families", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    ap.add_argument("--out", type=Path, default=None, help="also write selection.csv here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    table = pd.concat([scan(f, args.seeds, args.scheme) for f in args.families], ignore_index=True)
    print(table.to_markdown(index=False, floatfmt=".4g"))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        table.to_csv(args.out / "selection.csv", index=False)
    best = table.loc[table.groupby("family", sort=False)["err_mean"].idxmin()]
    print(f"\nselected (lowest mean held-out error, scheme {args.scheme}, seeds {args.seeds}):")
    print(best.to_markdown(index=False, floatfmt=".4g"))


if __name__ == "__main__":
    main()
