"""How close the promoter's ramp-input trajectories end to steady state (the dt / horizon
choice): for every trajectory of the configured data set, the distance of its last state to
the equilibrium on its own conservation class at its last input.

    python experiments/paper/promoter_settling.py [hydra overrides...]
"""

from __future__ import annotations

import sys

import numpy as np
from common import compose_job
from hydra.utils import instantiate

from ssprog.equilibria import attracting_equilibria


def main() -> None:
    cfg = compose_job(["experiment=promoter", *sys.argv[1:]])
    system = instantiate(cfg.system, _convert_="all")
    data = instantiate(cfg.dataset.generator, system=system, seed=cfg.seed, _convert_="all")
    x_end, u_end = data.X[:, -1], data.U[:, -1]
    dist = []
    for x0, x, u in zip(data.X[:, 0], x_end, u_end, strict=True):
        eq = attracting_equilibria(system, u[None], x0, x[None], tol=1e-9)
        dist.append(np.abs(x - eq.x[0]).max() / np.abs(eq.x[0]).max() if eq.accepted[0] else np.nan)
    dist = np.array(dist)
    span = (data.n_steps) * system.dt
    print(
        f"{data.n_trajectories} trajectories x {data.n_steps + 1} samples, dt={system.dt} "
        f"({span:g} time units); max |x_end - x_e| / max |x_e| at the final input:"
    )
    print(
        f"  median {np.nanmedian(dist):.2e}, 90% {np.nanquantile(dist, 0.9):.2e}, "
        f"max {np.nanmax(dist):.2e}, within 1%: {np.mean(dist < 0.01):.0%}, "
        f"within 5%: {np.mean(dist < 0.05):.0%}, no attracting root: {np.isnan(dist).sum()}"
    )


if __name__ == "__main__":
    main()
