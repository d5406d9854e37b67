"""Independent check of the DMDc baseline on the IFFL: does the pipeline's data match the
issue's description, and what does a DMDc fit written from scratch give on data drawn that way?

    python experiments/baselines/dmdc_check.py [--draws 20] [--n-train 40 50]

1. The pipeline's seed-0 data: x0 range, one constant input per trajectory and its range, dt,
   samples per trajectory, and the largest deviation from scipy's solve_ivp (rtol 1e-10)
   started from the same x0 under the same input.
2. ``--draws`` fresh draws (x0 ~ U[0,10]^5, u ~ U[0,10]^2, 100 samples at dt = 0.2, solve_ivp),
   split into n_train training and 50 test trajectories; [A B] = Xf [Xp; Up]^+ by numpy
   lstsq; 99-step error ||X_pred - X||_F / ||X||_F per test trajectory, mean over the 50.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from hydra.utils import instantiate
from scipy.integrate import solve_ivp

from ssprog.comparison import compose_job
from ssprog.config.validate import validate
from ssprog.systems.iffl import IFFL

N_SAMPLES, DT, N_TEST = 100, 0.2, 50


def simulate(system: IFFL, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Trajectories (N, N_SAMPLES, 5) by solve_ivp under constant inputs u (N, 2)."""
    t = DT * np.arange(N_SAMPLES)
    return np.stack(
        [
            solve_ivp(
                lambda _, x, ui=ui: system.rhs(x, ui),
                (0, t[-1]),
                xi,
                t_eval=t,
                rtol=1e-10,
                atol=1e-12,
            ).y.T
            for xi, ui in zip(x0, u, strict=True)
        ]
    )


def dmdc_error(X: np.ndarray, u: np.ndarray, n_train: int) -> float:
    """Mean 99-step relative test error of a plain least-squares DMDc fit."""
    tr, te = slice(0, n_train), slice(len(X) - N_TEST, len(X))
    U = np.repeat(u[:, None], N_SAMPLES - 1, axis=1)
    G = np.concatenate([X[tr, :-1], U[tr]], axis=-1).reshape(-1, 7)
    W = np.linalg.lstsq(G, X[tr, 1:].reshape(-1, 5), rcond=None)[0]  # (7, 5)
    pred = [X[te, 0]]
    for k in range(N_SAMPLES - 1):
        pred.append(np.concatenate([pred[-1], U[te, k]], axis=-1) @ W)
    pred = np.stack(pred, axis=1)
    err = np.linalg.norm(pred - X[te], axis=(1, 2)) / np.linalg.norm(X[te], axis=(1, 2))
    return float(err.mean())


def check_pipeline_data(system: IFFL) -> None:
    """Print what the pipeline's default seed-0 data look like."""
    cfg = compose_job(["model=dmdc", "seed=0"])
    data = instantiate(cfg.dataset.generator, system=validate(cfg).system, seed=0, _convert_="all")
    x0, u = data.X[:, 0], data.U[:, 0]
    constant = bool(np.all(data.U[:, :1] == data.U))
    ref = simulate(system, x0, u)
    print(
        f"pipeline data: {data.n_trajectories} trajectories x {data.X.shape[1]} samples, "
        f"dt = {data.dt}, x0 in [{x0.min():.3f}, {x0.max():.3f}], "
        f"u in [{u.min():.3f}, {u.max():.3f}], one constant input per trajectory: {constant}, "
        f"max |RK4 - solve_ivp| = {np.abs(data.X - ref).max():.2e}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--n-train", type=int, nargs="+", default=[40, 50])
    args = ap.parse_args()
    system = IFFL(input_low=0, input_high=10, dt=DT, x0=[0] * 5)
    check_pipeline_data(system)
    rows = []
    for draw in range(args.draws):
        rng = np.random.default_rng(1000 + draw)
        x0, u = rng.uniform(0, 10, (100, 5)), rng.uniform(0, 10, (100, 2))
        X = simulate(system, x0, u)
        rows.append({f"n_train={n}": dmdc_error(X, u, n) for n in args.n_train})
    table = pd.DataFrame(rows)
    print(f"\nDMDc 99-step test error over {args.draws} independent draws (50 test trajectories):")
    print(
        table.describe()
        .loc[["mean", "std", "min", "25%", "50%", "75%", "max"]]
        .to_markdown(floatfmt=".4f")
    )


if __name__ == "__main__":
    main()
