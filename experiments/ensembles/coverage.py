"""How well each seed's training inputs cover the region of the true optimum: for the default
job's data of each seed (the split the job trains on), the training inputs nearest the true
optimum and how many lie near the edge where it sits.

    python experiments/ensembles/coverage.py [--seeds 0 1 2 3 4] [--optimum 2.373 10] \\
        [--edge 8] [--window 1.5] [OVERRIDE ...]

``--optimum`` is the true x3 optimum of the default IFFL (the verification's, logged as
``true_optimum_value`` at u = (2.373, 10)); ``--edge``: count the training inputs with
u1 above it, and those of them with u0 within ``--window`` of the optimum's.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from hydra import compose, initialize_config_dir

from ssprog.conf import CONF_DIR
from ssprog.config.validate import validate
from ssprog.stages.data import prepare_data


def coverage(
    seed: int, optimum: np.ndarray, edge: float, window: float, overrides: list[str]
) -> dict:
    """One seed's row: the two nearest training inputs and the counts near the edge."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"seed={seed}", *overrides])
    v = validate(cfg)
    d = prepare_data(v.data_source, v.system, cfg.dataset.n_val, cfg.dataset.n_test, seed)
    u = d.train.U[:, 0]  # one constant input per trajectory
    dist = np.linalg.norm(u - optimum, axis=1)
    near = np.argsort(dist)[:2]
    high = u[:, 1] > edge
    return {
        "seed": seed,
        "n_train": len(u),
        "nearest": ", ".join(f"({u[i, 0]:.2f}, {u[i, 1]:.2f})" for i in near),
        "distance": ", ".join(f"{dist[i]:.2f}" for i in near),
        f"u1 > {edge:g}": int(high.sum()),
        f"u1 > {edge:g}, |u0 - u0*| < {window:g}": int(
            (high & (abs(u[:, 0] - optimum[0]) < window)).sum()
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--optimum", type=float, nargs=2, default=[2.373, 10.0])
    ap.add_argument("--edge", type=float, default=8.0)
    ap.add_argument("--window", type=float, default=1.5)
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    opt = np.array(args.optimum)
    rows = [coverage(s, opt, args.edge, args.window, args.overrides) for s in args.seeds]
    print(pd.DataFrame(rows).to_markdown(index=False))


if __name__ == "__main__":
    main()
